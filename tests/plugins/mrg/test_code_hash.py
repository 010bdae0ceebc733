"""The estimator's cache key follows the code its stage module imports, not its whole package:
editing the training code beside it keeps every cached matching result valid."""

from pathlib import Path

import pytest

from mrg_pipeline.registry import load_plugins

from ..conftest import code_hash_with_edited

MRG = Path(__file__).resolve().parents[3] / "plugins" / "mrg"


@pytest.mark.parametrize("module, changes", [("train.py", False), ("loss.py", False),
                                            ("train_mrg.py", False), ("model.py", True),
                                            ("matching.py", True), ("weights.py", True)])
def test_mrg_matching_is_keyed_by_the_modules_it_imports(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "mrg_matching", None)
    assert (code_hash_with_edited(monkeypatch, "mrg_matching", MRG / module) != base) is changes


def test_train_mrg_is_keyed_by_the_training_code(monkeypatch):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "train_mrg", None)
    assert code_hash_with_edited(monkeypatch, "train_mrg", MRG / "train.py") != base
