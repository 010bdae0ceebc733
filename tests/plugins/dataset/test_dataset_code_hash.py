"""The dataset key reuses load_dataset_scene's code hash, which names the generator: editing the
generator or the scene synthesis it calls regenerates a dataset, editing a loader does not."""

from pathlib import Path

import pytest

from mrg_pipeline.registry import load_plugins

from ..conftest import code_hash_with_edited

PLUGINS = Path(__file__).resolve().parents[3] / "plugins"


@pytest.mark.parametrize("module, changes", [("dataset/synthetic/generate.py", True),
                                            ("synth/scanner.py", True), ("synth/demo.py", True),
                                            ("dataset/synthetic/format.py", True),
                                            ("dataset/loader.py", False)])
def test_the_dataset_code_hash_covers_the_generator(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "load_dataset_scene", None)
    assert (code_hash_with_edited(monkeypatch, "load_dataset_scene", PLUGINS / module) != base) is changes
