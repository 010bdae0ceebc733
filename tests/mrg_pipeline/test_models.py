"""Runs with several models: the config expansion (pure, on plain dicts) and the DAG it builds."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mrg_pipeline.dag import PipelineError, build_pipeline
from mrg_pipeline.models import ModelsError, expand_models, run_models
from mrg_pipeline.registry import load_plugins


def _config(model="a.stl", **input_fields) -> dict:
    return {
        "input": {"stage": "load_inputs", "scene": "scan.ply", "model": model, **input_fields},
        "preprocess": {"stage": "preprocess", "inputs": {"scene": "input.scene", "model": "input.model"}},
        "correspondences": {"stage": "fpfh_matching",
                            "inputs": {"model": "preprocess.model_coarse", "scene": "preprocess.scene_coarse"}},
        "estimator": {"stage": "sequential_ransac",
                      "inputs": {"correspondences": "correspondences.correspondences",
                                 "model": "preprocess.model_coarse", "scene": "preprocess.scene_coarse"}},
        "filter": {"stage": "filter_optimize",
                   "inputs": {"hypotheses": "estimator.hypotheses", "model": "preprocess.model_coarse",
                              "scene": "preprocess.scene_coarse", "model_fine": "preprocess.model_fine",
                              "scene_fine": "preprocess.scene_fine"}},
        "export": {"stage": "export_scene", "model_path": model,
                   "inputs": {"registrations": "filter.registrations", "scene": "input.scene",
                              "model": "input.model"}},
        "sim": {"stage": "export_sim",
                "inputs": {"registrations": "filter.registrations", "scene": "input.scene", "model": "input.model",
                           "correspondences": "correspondences.correspondences",
                           "correspondence_model": "preprocess.model_coarse",
                           "correspondence_scene": "preprocess.scene_coarse"}},
        "multi_model": {
            "per_model": ["preprocess", "correspondences", "estimator", "filter"],
            "gather": {"name": "instances", "replaces": "filter.registrations",
                       "node": {"stage": "resolve_models",
                                "inputs": {"registrations": "filter.registrations", "model": "preprocess.model_fine",
                                           "scene": "preprocess.scene_fine"}}},
        },
        "cache": {"dir": "runs/cache"},
    }


def test_one_model_is_left_exactly_as_written():
    config = _config()
    assert run_models(config) == []
    assert expand_models(config) is config
    single_list = _config(model=["a.stl"])
    assert expand_models(single_list) is single_list  # a list of one is one model


def test_two_models_repeat_the_chain_and_fan_in_the_exports():
    config = _config(model=["models/ur10.stl", "models/ur5.obj"], model_units="mm")
    before = copy.deepcopy(config)
    expanded = expand_models(config)
    assert config == before  # the caller's config is not modified
    assert expanded["input"]["model"] == "models/ur10.stl"
    assert expanded["model_ur10"] == {"stage": "load_model", "path": "models/ur10.stl", "robot": None,
                                      "units": "mm", "name": "ur10"}
    assert "preprocess" not in expanded and "filter" not in expanded
    assert expanded["preprocess_ur5"]["inputs"] == {"scene": "input.scene", "model": "model_ur5.model"}
    assert expanded["filter_ur5"]["inputs"]["hypotheses"] == "estimator_ur5.hypotheses"
    # the exports read the gathered instances, and every model
    assert expanded["export"]["inputs"] == {
        "registrations": "instances.registrations",
        "scene": "input.scene", "model": ["model_ur10.model", "model_ur5.model"]}
    assert expanded["instances"]["inputs"] == {
        "registrations": ["filter_ur10.registrations", "filter_ur5.registrations"],
        "model": ["preprocess_ur10.model_fine", "preprocess_ur5.model_fine"],
        "scene": ["preprocess_ur10.scene_fine", "preprocess_ur5.scene_fine"]}
    # model after model, every port in the same order
    assert expanded["sim"]["inputs"]["correspondences"] == ["correspondences_ur10.correspondences",
                                                          "correspondences_ur5.correspondences"]
    assert expanded["sim"]["inputs"]["correspondence_model"] == ["preprocess_ur10.model_coarse",
                                                                "preprocess_ur5.model_coarse"]


def test_the_expanded_config_is_a_valid_dag():
    load_plugins()
    pipeline = build_pipeline(_config(model=["ur10.stl", "ur5.stl"]))
    assert {"model_ur10", "model_ur5", "filter_ur10", "filter_ur5", "instances", "export"} <= set(pipeline.nodes)
    assert set(pipeline.nodes["export"].upstream()) == {"instances", "input", "model_ur10", "model_ur5"}
    assert pipeline.nodes["instances"].spec.name == "resolve_models"
    assert pipeline.nodes["export"].config.model_path == ["ur10.stl", "ur5.stl"]


def test_model_names_and_units_may_be_lists():
    models = run_models(_config(model=["x/robot.stl", "y/robot.stl"], model_name=["left", "right"],
                                model_units=["mm", "m"]))
    assert [(m["name"], m["units"]) for m in models] == [("left", "mm"), ("right", "m")]


def test_name_clashes_and_bad_lists_say_what_to_set():
    with pytest.raises(ModelsError, match=r"several models are named \['robot'\].*input.model_name"):
        run_models(_config(model=["x/robot.stl", "y/robot.stl"]))
    with pytest.raises(ModelsError, match=r"input.model_name has 1 entries for 2 models"):
        run_models(_config(model=["a.stl", "b.stl"], model_name=["only"]))
    with pytest.raises(ModelsError, match=r"input.model is an empty list"):
        run_models(_config(model=[]))
    with pytest.raises(PipelineError, match=r"several models are named"):
        build_pipeline(_config(model=["x/robot.stl", "y/robot.stl"]))


def test_a_node_that_cannot_take_every_model_is_named():
    load_plugins()
    config = _config(model=["a.stl", "b.stl"])
    config["lone"] = {"stage": "preprocess", "inputs": {"scene": "input.scene", "model": "input.model"}}
    with pytest.raises(PipelineError, match=r"node 'lone': input port 'model' takes one source, got a list"):
        build_pipeline(config)


def test_demo_extra_robots_become_built_in_models():
    config = _config(model=None)
    config["input"].update(scene=None, demo={"robot": "ur10", "extra_robots": ["ur5"]})
    expanded = expand_models(config)
    assert expanded["model_ur10"]["robot"] == "ur10" and expanded["model_ur5"]["robot"] == "ur5"
    assert expanded["model_ur5"]["path"] is None


def test_no_per_model_nodes_is_an_error():
    config = _config(model=["a.stl", "b.stl"])
    config["multi_model"]["per_model"] = []
    with pytest.raises(ModelsError, match=r"multi_model.per_model names no node"):
        expand_models(config)


def test_without_a_gather_node_the_exports_take_every_models_registrations():
    config = _config(model=["ur10.stl", "ur5.stl"])
    del config["multi_model"]["gather"]
    expanded = expand_models(config)
    assert "instances" not in expanded
    assert expanded["export"]["inputs"]["registrations"] == ["filter_ur10.registrations", "filter_ur5.registrations"]


@pytest.mark.slow
def test_two_robot_types_in_one_scan_end_to_end(tmp_path):
    """input.model=[ur5.stl, panda.stl] on a scan of two of each: every output holds both models."""
    import json

    import trimesh
    from hydra import compose, initialize_config_dir

    from mrg_pipeline.cli import execute
    from mrg_pipeline.config import conf_dir, register_schemas
    from mrg_pipeline.geometry import make_transform, yaw_rotation
    from plugins.synth.robots import load_robot

    rng = np.random.default_rng(3)
    layout = {"ur5": [(0.3, 1.0, 1.0), (2.0, 4.0, 1.5)], "panda": [(1.0, 1.5, 4.0), (-0.7, 4.5, 4.2)]}
    parts, truth = [], []
    for name, places in layout.items():
        mesh = trimesh.Trimesh(*load_robot(name), process=False)
        mesh.export(tmp_path / f"{name}.stl")
        for yaw, x, y in places:
            pose = make_transform(yaw_rotation(yaw), [x, y, 0.0])
            truth.append({"T": pose.tolist(), "score": 1.0, "model": name})
            points, _ = trimesh.sample.sample_surface(mesh, 20000, seed=int(rng.integers(1 << 30)))
            parts.append(points @ pose[:3, :3].T + pose[:3, 3])
    parts.append(np.c_[rng.uniform(-1, 6, (30000, 2)), np.zeros(30000)])
    scan = np.concatenate(parts)
    trimesh.PointCloud(scan + rng.normal(0, 0.002, scan.shape)).export(tmp_path / "scan.ply")
    (tmp_path / "truth.json").write_text(json.dumps({"units": "m", "instances": truth}))

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=[
            f"input.scene={tmp_path / 'scan.ply'}", f"input.model=[{tmp_path / 'ur5.stl'},{tmp_path / 'panda.stl'}]",
            f"input.ground_truth={tmp_path / 'truth.json'}", f"cache.dir={tmp_path / 'cache'}", "progress=false"])
    out = tmp_path / "out"
    result = execute(cfg, out)
    assert {"preprocess_ur5", "filter_panda", "instances"} <= set(result.records)
    document = json.loads((out / "instances.json").read_text())
    assert [m["name"] for m in document["models"]] == ["ur5", "panda"]
    assert sorted(i["name"] for i in document["instances"]) == ["panda_01", "panda_02", "ur5_01", "ur5_02"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_gt"] == 4 and metrics["recall_o2o_strict"] == 1.0 and metrics["precision_o2o"] == 1.0
    assert {"model_ur5.stl", "model_panda.stl"} <= {p.name for p in out.iterdir()}
    import mujoco

    world = mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    assert sorted(world.body(i).name for i in range(1, world.nbody)) == ["panda_01", "panda_02", "ur5_01", "ur5_02"]
    csv_models = [line.split(",")[1] for line in (out / "instances.csv").read_text().splitlines()[1:]]
    assert sorted(csv_models) == ["panda", "panda", "ur5", "ur5"]
    assert "| model | panda:" in (out / "report.md").read_text()


def test_nodes_between_the_model_and_a_listed_node_are_per_model_too():
    config = _config(model=["ur10.stl", "ur5.stl"])
    config["estimator_ppf"] = {"stage": "ppf", "inputs": {"correspondences": None, "model": "preprocess.model_coarse",
                                                          "scene": "preprocess.scene_coarse"}}
    config["estimator"] = {"stage": "union_hypotheses",
                           "inputs": {"hypotheses": ["estimator_sac.hypotheses", "estimator_ppf.hypotheses"]}}
    config["estimator_sac"] = {"stage": "sequential_ransac",
                               "inputs": {"correspondences": "correspondences.correspondences",
                                          "model": "preprocess.model_coarse", "scene": "preprocess.scene_coarse"}}
    config["unrelated"] = {"stage": "preprocess", "inputs": {"scene": "input.scene", "model": "input.model"}}
    expanded = expand_models(config)
    assert {"estimator_ppf_ur5", "estimator_sac_ur10", "estimator_ur5"} <= set(expanded)
    assert expanded["estimator_ur5"]["inputs"]["hypotheses"] == ["estimator_sac_ur5.hypotheses",
                                                               "estimator_ppf_ur5.hypotheses"]
    # a node no per-model node reads stays one node (and reads every model)
    assert "unrelated_ur5" not in expanded and expanded["unrelated"]["inputs"]["model"] == ["model_ur10.model",
                                                                                           "model_ur5.model"]
