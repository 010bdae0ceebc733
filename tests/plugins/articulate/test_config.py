"""The articulate config group: on by default after the filter, the exports reading its instances;
`articulate=none` restores the filter's; several models gather before it."""

from __future__ import annotations

from omegaconf import OmegaConf

from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.models import expand_models

READERS = ("export", "evaluate", "sim", "report")


def test_default_pipeline_articulates_after_the_filter(compose_config):
    cfg = compose_config()
    pipeline = build_pipeline(cfg)
    assert {"kinematics", "articulate"} <= set(pipeline.nodes)
    assert pipeline.nodes["articulate"].wiring["registrations"] == ("filter", "registrations")
    for name in READERS:
        assert pipeline.nodes[name].wiring["registrations"] in (("articulate", "registrations"),
                                                                 [("articulate", "registrations")])
    assert pipeline.nodes["export"].wiring["articulations"] == ("articulate", "articulations")


def test_articulate_none_restores_the_filters_instances(compose_config):
    cfg = compose_config(["articulate=none"])
    pipeline = build_pipeline(cfg)
    assert "articulate" not in pipeline.nodes and "kinematics" not in pipeline.nodes
    for name in READERS:
        assert pipeline.nodes[name].wiring["registrations"] in (("filter", "registrations"),
                                                                 [("filter", "registrations")])
    assert "articulations" not in pipeline.nodes["export"].wiring


def test_urdf_settings_reach_the_kinematics_node(compose_config):
    cfg = compose_config(["input.model=robot.urdf", "input.scene=scan.ply", "input.urdf.joints={elbow_joint:0.8}",
                          "input.urdf.package_paths=[/opt/share]"])
    assert cfg.kinematics.path == "robot.urdf"
    assert OmegaConf.to_container(cfg.kinematics.joints) == {"elbow_joint": 0.8}
    assert list(cfg.kinematics.package_paths) == ["/opt/share"]


def test_several_models_gather_before_articulate(compose_config):
    cfg = compose_config(["input.model=[a.urdf,b.stl]", "input.scene=scan.ply"])
    expanded = expand_models(OmegaConf.to_container(cfg, resolve=True))
    assert expanded["articulate"]["inputs"]["registrations"] == "instances.registrations"
    assert expanded["articulate"]["inputs"]["scene"] == ["preprocess_a.scene_fine", "preprocess_b.scene_fine"]
    assert expanded["export"]["inputs"]["registrations"] == "articulate.registrations"
    assert expanded["kinematics"]["path"] == ["a.urdf", "b.stl"] and expanded["kinematics"]["model"] == 0


def test_kinematics_key_follows_content_not_location(tmp_path):
    import shutil

    from plugins.articulate.articulate import KinematicsConfig, _content_key

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "scene_00.mcap").write_bytes(b"x")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    key = lambda folder: _content_key(KinematicsConfig(path=str(tmp_path / folder / "scene_00.mcap")))  # noqa: E731
    assert key("a") == key("b")
