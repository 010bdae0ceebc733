"""The dataset key reuses load_dataset_scene's code hash, which names the generator: editing the
generator or the scene synthesis it calls regenerates a dataset, editing a loader does not."""

from pathlib import Path

import pytest

from mrg_pipeline import registry as engine
from mrg_pipeline.registry import REGISTRY, load_plugins

PLUGINS = Path(__file__).resolve().parents[3] / "plugins"


def _hash_with_edited(monkeypatch, edited: Path | None) -> str:
    read_bytes = Path.read_bytes

    def patched(path: Path) -> bytes:
        text = read_bytes(path)
        return text + b"\n# edited\n" if edited is not None and path.resolve() == edited else text

    with monkeypatch.context() as patch:
        patch.setattr(Path, "read_bytes", patched)
        engine._CODE_HASHES.clear()
        engine._imports_of.cache_clear()
        code_hash = REGISTRY.get("load_dataset_scene").code_hash
    engine._CODE_HASHES.clear()
    engine._imports_of.cache_clear()
    return code_hash


@pytest.mark.parametrize("module, changes", [("dataset/synthetic/generate.py", True),
                                            ("synth/scanner.py", True), ("synth/demo.py", True),
                                            ("dataset/synthetic/format.py", True),
                                            ("dataset/loader.py", False)])
def test_the_dataset_code_hash_covers_the_generator(monkeypatch, module, changes):
    load_plugins()
    base = _hash_with_edited(monkeypatch, None)
    assert (_hash_with_edited(monkeypatch, PLUGINS / module) != base) is changes
