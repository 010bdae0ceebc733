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
    config["match"] = {"stage": "toy_match", "inputs": {"model": "make.cloud", "scene": "make.cloud"}}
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
        "a": {"stage": "toy_match", "inputs": {"model": "make.cloud", "scene": "c.cloud"}},
        "b": {"stage": "toy_shift", "inputs": {"cloud": "c.cloud"}},
        "c": {"stage": "toy_shift", "inputs": {"cloud": "b.cloud"}},
    }
    with pytest.raises(PipelineError, match=r"cycle: .*b -> c\.cloud.*c -> b\.cloud|cycle: .*c -> b\.cloud.*b -> c\.cloud"):
        build_pipeline(config, toy.registry)


def test_no_nodes_is_an_error(toy):
    with pytest.raises(PipelineError, match="no pipeline nodes"):
        build_pipeline({"cache": {"dir": "x"}}, toy.registry)


def _fan_in(toy, sources):
    config = toy.chain()
    config["pose2"] = {"stage": "toy_pose", "inputs": {"cloud": "make.cloud"}, "scale": 2.0}
    config["gather"] = {"stage": "toy_gather", "inputs": {"registrations": sources}}
    return config


def test_fan_in_port_takes_a_list_in_wiring_order(toy):
    pipeline = build_pipeline(_fan_in(toy, ["pose2.registrations", "pose.registrations"]), toy.registry)
    assert pipeline.nodes["gather"].wiring == {"registrations": [("pose2", "registrations"), ("pose", "registrations")]}
    assert pipeline.nodes["gather"].upstream() == ["pose2", "pose"]
    assert list(pipeline.nodes)[-1] == "gather"
    assert set(pipeline.consumers("pose")) == {"gather"}


def test_fan_in_port_takes_a_single_source_as_a_list_of_one(toy):
    pipeline = build_pipeline(_fan_in(toy, "pose.registrations"), toy.registry)
    assert pipeline.nodes["gather"].wiring == {"registrations": [("pose", "registrations")]}


def test_fan_in_errors_name_the_bad_entry(toy):
    with pytest.raises(PipelineError, match=r"node 'gather': input 'registrations' wants port 'regs' of node 'pose2'"):
        build_pipeline(_fan_in(toy, ["pose.registrations", "pose2.regs"]), toy.registry)
    with pytest.raises(PipelineError, match=r"fan-in input 'registrations' is an empty list"):
        build_pipeline(_fan_in(toy, []), toy.registry)


def test_a_list_on_an_ordinary_port_is_refused(toy):
    config = toy.chain()
    config["pose"]["inputs"]["cloud"] = ["shift.cloud", "make.cloud"]
    with pytest.raises(PipelineError, match=r"node 'pose': input port 'cloud' takes one source, got a list"):
        build_pipeline(config, toy.registry)


def test_cycle_through_a_fan_in_port_is_named(toy):
    config = _fan_in(toy, ["pose.registrations"])
    config["make"]["inputs"] = {}
    config["shift"]["inputs"] = {"cloud": "make.cloud"}
    config["loop"] = {"stage": "toy_gather", "inputs": {"registrations": ["loop2.registrations"]}}
    config["loop2"] = {"stage": "toy_gather", "inputs": {"registrations": ["pose.registrations", "loop.registrations"]}}
    with pytest.raises(PipelineError, match=r"cycle: .*loop"):
        build_pipeline(config, toy.registry)
