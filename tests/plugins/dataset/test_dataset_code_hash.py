"""The dataset key holds the code hash of the generator and what it imports: editing the
generator or the scene synthesis it calls regenerates a dataset, editing a loader does not; the
stage that reads a generated scene is keyed by the file's content, not by the generator."""

from pathlib import Path

import pytest

from mrg_pipeline.registry import load_plugins

from ..conftest import code_hash_with_edited, module_code_hash_with_edited

PLUGINS = Path(__file__).resolve().parents[3] / "plugins"
GENERATOR = "plugins.dataset.synthetic.generate"


@pytest.mark.parametrize("module, changes", [("dataset/synthetic/generate.py", True),
                                            ("synth/scanner.py", True), ("synth/demo.py", True),
                                            ("dataset/synthetic/format.py", True),
                                            ("dataset/loader.py", False)])
def test_the_dataset_code_hash_covers_the_generator(monkeypatch, module, changes):
    load_plugins()
    base = module_code_hash_with_edited(monkeypatch, GENERATOR, None)
    assert (module_code_hash_with_edited(monkeypatch, GENERATOR, PLUGINS / module) != base) is changes


@pytest.mark.parametrize("module, changes", [("dataset/synthetic/load_scene.py", True),
                                            ("dataset/synthetic/format.py", True),
                                            ("dataset/synthetic/generate.py", False)])
def test_load_dataset_scene_is_keyed_by_its_reader(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "load_dataset_scene", None)
    assert (code_hash_with_edited(monkeypatch, "load_dataset_scene", PLUGINS / module) != base) is changes
