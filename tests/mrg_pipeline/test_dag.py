import pytest

from mrg_pipeline.dag import PipelineError, build_pipeline


def test_chain_is_sorted_topologically(toy):
    config = toy.chain()
    reordered = {"pose": config["pose"], "shift": config["shift"], "make": config["make"]}
    pipeline = build_pipeline(reordered, toy.registry)
    assert list(pipeline.nodes) == ["make", "shift", "pose"]
    assert pipeline.leaves() == ["pose"]
    assert pipeline.nodes["shift"].wiring == {"cloud": ("make", "cloud")}


def test_unknown_stage_names_node_and_lists_known(toy):
    config = toy.chain()
    config["shift"]["stage"] = "toy_shfit"
    with pytest.raises(PipelineError, match=r"node 'shift': unknown stage 'toy_shfit'.*toy_shift"):
        build_pipeline(config, toy.registry)


def test_missing_port_is_named(toy):
    config = toy.chain()
    del config["pose"]["inputs"]["cloud"]
    with pytest.raises(PipelineError, match=r"node 'pose'.*input port 'cloud' \(PointCloud\) is not wired"):
        build_pipeline(config, toy.registry)


def test_unknown_source_port_is_named(toy):
    config = toy.chain()
    config["pose"]["inputs"]["cloud"] = "shift.points"
    with pytest.raises(PipelineError, match=r"node 'pose'.*port 'points' of node 'shift'.*outputs: cloud"):
        build_pipeline(config, toy.registry)


def test_mistyped_port_is_named(toy):
    config = toy.chain()
    config["match"] = {"stage": "toy_match", "inputs": {"source": "make.cloud", "target": "make.cloud"}}
    config["bad"] = {"stage": "toy_shift", "inputs": {"cloud": "match.correspondences"}}
    with pytest.raises(PipelineError, match=r"node 'bad': input 'cloud' expects PointCloud but "
                                            r"'match.correspondences' produces Correspondences"):
        build_pipeline(config, toy.registry)


def test_unknown_input_port_and_config_key_are_both_reported(toy):
    config = toy.chain()
    config["shift"]["inputs"]["clouds"] = "make.cloud"
    config["pose"]["scael"] = 2.0
    with pytest.raises(PipelineError) as error:
        build_pipeline(config, toy.registry)
    message = str(error.value)
    assert "node 'shift' (stage toy_shift@1) has no input port 'clouds'" in message
    assert "node 'pose'" in message and "scael" in message


def test_wrongly_typed_config_value(toy):
    config = toy.chain()
    config["shift"]["offset"] = "far"
    with pytest.raises(PipelineError, match=r"node 'shift'.*bad config"):
        build_pipeline(config, toy.registry)


def test_cycle_is_reported_with_its_path(toy):
    config = {
        "make": {"stage": "toy_make"},
        "a": {"stage": "toy_match", "inputs": {"source": "make.cloud", "target": "c.cloud"}},
        "b": {"stage": "toy_shift", "inputs": {"cloud": "c.cloud"}},
        "c": {"stage": "toy_shift", "inputs": {"cloud": "b.cloud"}},
    }
    with pytest.raises(PipelineError, match=r"cycle: .*b -> c\.cloud.*c -> b\.cloud|cycle: .*c -> b\.cloud.*b -> c\.cloud"):
        build_pipeline(config, toy.registry)


def test_no_nodes_is_an_error(toy):
    with pytest.raises(PipelineError, match="no pipeline nodes"):
        build_pipeline({"cache": {"dir": "x"}}, toy.registry)
