"""The estimator's cache key follows the code its stage module imports, not its whole package:
editing the training code beside it keeps every cached matching result valid."""

from pathlib import Path

import pytest

from mrg_pipeline import registry as engine
from mrg_pipeline.registry import REGISTRY, load_plugins

MRG = Path(__file__).resolve().parents[3] / "plugins" / "mrg"


def _hash_with_edited(monkeypatch, stage_name: str, edited: Path | None) -> str:
    """``stage_name``'s code hash as if ``edited`` (a source file) had one more line."""
    read_bytes = Path.read_bytes

    def patched(path: Path) -> bytes:
        text = read_bytes(path)
        return text + b"\n# edited\n" if edited is not None and path.resolve() == edited else text

    with monkeypatch.context() as patch:
        patch.setattr(Path, "read_bytes", patched)
        engine._CODE_HASHES.clear()
        engine._imports_of.cache_clear()
        code_hash = REGISTRY.get(stage_name).code_hash
    engine._CODE_HASHES.clear()
    engine._imports_of.cache_clear()
    return code_hash


@pytest.mark.parametrize("module, changes", [("train.py", False), ("loss.py", False),
                                            ("train_mrg.py", False), ("model.py", True),
                                            ("matching.py", True), ("weights.py", True)])
def test_mrg_matching_is_keyed_by_the_modules_it_imports(monkeypatch, module, changes):
    load_plugins()
    base = _hash_with_edited(monkeypatch, "mrg_matching", None)
    assert (_hash_with_edited(monkeypatch, "mrg_matching", MRG / module) != base) is changes


def test_train_mrg_is_keyed_by_the_training_code(monkeypatch):
    load_plugins()
    base = _hash_with_edited(monkeypatch, "train_mrg", None)
    assert _hash_with_edited(monkeypatch, "train_mrg", MRG / "train.py") != base
