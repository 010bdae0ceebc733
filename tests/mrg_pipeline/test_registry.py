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


def _write_family(root, helper_body: str) -> None:
    """A throwaway top-level package: a stage family importing a library lazily, and a bystander."""
    files = {
        "toyfamilies/__init__.py": "",
        "toyfamilies/lib/__init__.py": "",
        "toyfamilies/lib/helpers.py": helper_body,
        "toyfamilies/lib/unused.py": "X = 1\n",
        "toyfamilies/smooth/__init__.py": "from . import stage  # noqa: F401\n",
        "toyfamilies/smooth/train.py": "from toyfamilies.lib import unused  # noqa: F401\n",
        "toyfamilies/smooth/stage.py": (
            "from dataclasses import dataclass\n"
            "from mrg_pipeline.artefacts import PointCloud\n"
            "from mrg_pipeline.registry import Registry, stage\n"
            "REGISTRY = Registry()\n"
            "@dataclass\n"
            "class Config:\n"
            "    width: float = 1.0\n"
            "@stage('smooth', version='1', inputs={}, outputs={'cloud': PointCloud}, config=Config, registry=REGISTRY)\n"
            "def smooth(config):\n"
            "    from toyfamilies.lib.helpers import blur  # a lazy import counts too\n"
            "    return {'cloud': blur()}\n"),
    }
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_code_hash_covers_the_library_modules_a_stage_imports(tmp_path, monkeypatch):
    """No code_dependencies list: editing a library module the stage's module imports (even
    inside a function) changes its code hash; editing a module it does not import (a library
    module, or a training script beside it in its package) does not, and hashing itself
    imports nothing new."""
    import importlib
    import sys

    from mrg_pipeline import registry as engine

    def fresh_hash() -> str:
        engine._CODE_HASHES.clear()
        engine._imports_of.cache_clear()
        engine._module_path.cache_clear()
        for name in [m for m in sys.modules if m.split(".")[0] == "toyfamilies"]:
            del sys.modules[name]
        importlib.invalidate_caches()
        module = importlib.import_module("toyfamilies.smooth.stage")
        return module.REGISTRY.get("smooth").code_hash

    _write_family(tmp_path, "def blur():\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    first = fresh_hash()
    assert "toyfamilies.lib.helpers" not in sys.modules  # found on disk, not imported
    spec = sys.modules["toyfamilies.smooth.stage"].REGISTRY.get("smooth")
    assert {p.relative_to(tmp_path).as_posix() for p in spec.code_files if tmp_path in p.parents} == {
        "toyfamilies/smooth/__init__.py", "toyfamilies/smooth/stage.py",
        "toyfamilies/lib/__init__.py", "toyfamilies/lib/helpers.py"}
    (tmp_path / "toyfamilies/lib/unused.py").write_text("X = 2\n")
    assert fresh_hash() == first
    (tmp_path / "toyfamilies/smooth/train.py").write_text("EPOCHS = 3\n")
    assert fresh_hash() == first
    (tmp_path / "toyfamilies/lib/helpers.py").write_text("def blur():\n    return 0\n")
    assert fresh_hash() != first
