from dataclasses import dataclass

import pytest

from mrg_pipeline.artefacts import PointCloud
from mrg_pipeline.registry import Registry, RegistryError, key_fields, key_values, non_key, resolved_key, stage


@dataclass
class Config:
    value: int = 1


def test_versions_and_latest():
    registry = Registry()

    @stage("thing", version="1", inputs={}, outputs={"cloud": PointCloud}, config=Config, registry=registry)
    def thing_v1(config):
        return {}

    @stage("thing", version="2", inputs={}, outputs={"cloud": PointCloud}, config=Config, registry=registry)
    def thing_v2(config):
        return {}

    assert registry.get("thing").func is thing_v2
    assert registry.get("thing@1").func is thing_v1
    with pytest.raises(RegistryError, match="no version '3'"):
        registry.get("thing@3")


def test_duplicate_registration_from_other_code_is_refused():
    registry = Registry()
    stage("dup", version="1", inputs={}, outputs={}, config=Config, registry=registry)(lambda config: {})
    with pytest.raises(RegistryError, match="registered twice"):
        def other(config):
            return {}
        stage("dup", version="1", inputs={}, outputs={}, config=Config, registry=registry)(other)


def test_declarations_are_checked():
    registry = Registry()
    with pytest.raises(RegistryError, match="Artefact class"):
        stage("bad", version="1", inputs={"x": int}, outputs={}, config=Config, registry=registry)
    with pytest.raises(RegistryError, match="lacks parameters"):
        stage("bad", version="1", inputs={"cloud": PointCloud}, outputs={}, config=Config,
              registry=registry)(lambda config: {})

    @dataclass
    class NoDefault:
        value: int

    with pytest.raises(RegistryError, match="need defaults"):
        stage("bad", version="1", inputs={}, outputs={}, config=NoDefault, registry=registry)


def test_non_key_fields_stay_out_of_the_key(toy):
    from mrg_pipeline.registry import non_key  # noqa: F401 (used by the toy stage)

    assert key_fields(toy.registry.get("toy_make").config) == ["count"]


def test_builtin_plugins_register_every_stage_family():
    from mrg_pipeline.registry import load_plugins

    registry = load_plugins()
    for name in ("load_inputs", "preprocess", "fpfh_matching", "sequential_ransac", "filter_optimize",
                 "export_scene", "evaluate"):
        assert name in registry, name


def test_resolved_key_fields_enter_the_key_as_their_resolution():
    @dataclass
    class Config:
        mode: str = resolved_key("auto", lambda config: "fast" if config.mode == "auto" else config.mode)
        size: int = 3
        workers: int = non_key(2)

    assert key_fields(Config) == ["mode", "size"]
    assert key_values(Config(), {"mode": "auto", "size": 3, "workers": 2}) == {"mode": "fast", "size": 3}
    assert key_values(Config(mode="slow"), {"mode": "slow", "size": 3, "workers": 2}) == {"mode": "slow", "size": 3}
