"""The estimator's cache key follows the code its stage module imports, not its whole package:
editing the training code beside it keeps every cached matching result valid."""

from pathlib import Path

import pytest

from mrg_pipeline.registry import load_plugins

from ..conftest import code_hash_with_edited

PLUGINS = Path(__file__).resolve().parents[3] / "plugins"
MRG = PLUGINS / "mrg"


# weights.py (the mrg_weights stage) reads the checkpoint file: the matcher gets its network on its
# weights port, so its key follows the weights node's key, not that module's code.
@pytest.mark.parametrize("module, changes", [("train.py", False), ("loss.py", False),
                                            ("train_mrg.py", False), ("weights.py", False),
                                            ("model.py", True), ("matching.py", True),
                                            ("checkpoint_io.py", True)])
def test_mrg_matching_is_keyed_by_the_modules_it_imports(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "mrg_matching", None)
    assert (code_hash_with_edited(monkeypatch, "mrg_matching", MRG / module) != base) is changes


@pytest.mark.parametrize("module, changes", [("mrg/train.py", True), ("mrg/loss.py", True),
                                            # what makes the samples, imported inside train.py's functions
                                            ("synth/demo.py", True), ("synth/scanner.py", True),
                                            ("synth/cell.py", True), ("dataset/loader.py", True),
                                            ("preprocess/preprocess.py", True), ("lib/clouds.py", True),
                                            ("mrg/matching.py", False), ("export/sim.py", False)])
def test_train_mrg_is_keyed_by_the_training_code_and_what_makes_its_samples(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "train_mrg", None)
    assert (code_hash_with_edited(monkeypatch, "train_mrg", PLUGINS / module) != base) is changes


@pytest.mark.parametrize("module, changes", [("mrg/train.py", True), ("mrg/model.py", True),
                                            ("dataset/synthetic/generate.py", True), ("synth/cell.py", True),
                                            ("preprocess/preprocess.py", True), ("io/readers.py", True),
                                            ("mrg/matching.py", False), ("export/sim.py", False)])
def test_adapt_mrg_is_keyed_by_the_training_the_generator_and_preprocess(monkeypatch, module, changes):
    load_plugins()
    base = code_hash_with_edited(monkeypatch, "adapt_mrg", None)
    assert (code_hash_with_edited(monkeypatch, "adapt_mrg", PLUGINS / module) != base) is changes
