"""Checkpoints that do not fit: other widths or depths than their config says, bare weights, a
resumed run with another network, and files that are no checkpoint at all. Each error must name
the file and the MRGConfig field, and say what to do, instead of a raw state_dict traceback."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from plugins.mrg import checkpoint_io
from plugins.mrg.config import config_to_dict
from plugins.mrg.model import CheckpointError, MRGNet
from plugins.mrg import train as train_module
from plugins.mrg.train import TrainConfig, train

from .conftest import tiny_config


def _save(path, weights_cfg, config: dict | None = None, **extra):
    torch.manual_seed(0)
    state = {"model": MRGNet(weights_cfg).state_dict(),
             "config": config if config is not None else config_to_dict(weights_cfg), **extra}
    torch.save(state, path)
    return path


def _load_error(path) -> str:
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(CheckpointError) as error:
        checkpoint_io.load_model(str(path))
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before  # a checkpoint is never rewritten
    message = str(error.value)
    assert str(path) in message and "mrg_weights.checkpoint" in message
    assert "Error(s) in loading state_dict" not in message
    return message


@pytest.mark.parametrize("trained, field", [
    (dict(init_dim=16), "init_dim=16"),              # feature width of the backbone
    (dict(hidden_dim=32), "hidden_dim=32"),          # feature width of the transformer
    (dict(num_blocks=1), "num_blocks=1"),            # transformer depth (layers missing)
    (dict(num_levels=4), "num_levels=4"),            # backbone depth (layers left over)
])
def test_weights_that_do_not_fit_their_stored_config(tmp_path, trained, field):
    path = _save(tmp_path / "model.pt", tiny_config(**trained), config_to_dict(tiny_config()))
    message = _load_error(path)
    name = field.split("=")[0]
    assert f"trained with {field}" in message and f"says {name}={getattr(tiny_config(), name)!r}" in message
    assert f"state['config'].update({field})" in message


def test_two_fields_off_are_both_named(tmp_path):
    path = _save(tmp_path / "model.pt", tiny_config(hidden_dim=32, num_blocks=3), config_to_dict(tiny_config()))
    assert "trained with hidden_dim=32, num_blocks=3" in _load_error(path)


def test_field_missing_from_an_older_config_reads_as_the_default(tmp_path):
    stored = config_to_dict(tiny_config())
    del stored["init_dim"]  # an older checkpoint: the current default (32) fills it in
    message = _load_error(_save(tmp_path / "old.pt", tiny_config(), stored))
    assert "trained with init_dim=8" in message and "init_dim=32 (absent: the default)" in message


def test_bare_state_dict_gets_the_config_that_fits(tmp_path):
    path = tmp_path / "weights.pt"
    torch.save(MRGNet(tiny_config()).state_dict(), path)
    message = _load_error(path)
    assert "bare network weights" in message
    assert "MRGConfig(init_dim=8, hidden_dim=16, embedding_dim=8)" in message


def test_weights_of_another_network(tmp_path):
    other = {"encoder.weight": torch.zeros(4, 3), "encoder.bias": torch.zeros(4)}
    torch.save({"model": other, "config": config_to_dict(tiny_config())}, tmp_path / "other.pt")
    message = _load_error(tmp_path / "other.pt")
    assert "do not fit the network its stored config describes" in message
    assert "it lacks 'backbone.stem.conv.weight'" in message and "init_dim, use_ift" in message
    torch.save(other, tmp_path / "bare.pt")
    assert "fit no MRG network" in _load_error(tmp_path / "bare.pt")


@pytest.mark.parametrize("content, found", [
    (np.random.default_rng(0).bytes(4096), "not a readable PyTorch checkpoint"),
    (b"epoch 12: loss 0.31\n" * 20, "not a readable PyTorch checkpoint"),
    (b"", "not a readable PyTorch checkpoint"),
])
def test_files_that_are_no_checkpoint(tmp_path, content, found):
    path = tmp_path / "model.pt"
    path.write_bytes(content)
    message = _load_error(path)
    assert found in message and "python -m plugins.mrg.train" in message


def test_truncated_checkpoint(tmp_path):
    whole = _save(tmp_path / "whole.pt", tiny_config()).read_bytes()
    (tmp_path / "cut.pt").write_bytes(whole[: len(whole) // 2])
    assert "not a readable PyTorch checkpoint" in _load_error(tmp_path / "cut.pt")


@pytest.mark.parametrize("value, found", [
    (torch.zeros(3), "found Tensor"),
    ({"weights": {}}, "found ['weights']"),
    ({"model": {"w": torch.zeros(1)}, "config": "tiny"}, "found ['config', 'model']"),
])
def test_pickles_that_are_no_mrg_checkpoint(tmp_path, value, found):
    path = tmp_path / "model.pt"
    torch.save(value, path)
    message = _load_error(path)
    assert "is not an MRG checkpoint" in message and found in message


@pytest.mark.parametrize("change, found", [
    (dict(bogus=1), "unknown MRG fields ['bogus']"),
    (dict(init_dim=0), "config.init_dim must be >= 1"),
])
def test_unusable_stored_config(tmp_path, change, found):
    stored = {**config_to_dict(tiny_config()), **change}
    assert found in _load_error(_save(tmp_path / "model.pt", tiny_config(), stored))


def test_the_weights_stage_raises_it_before_any_matching(tmp_path):
    from plugins.mrg.weights import mrg_weights, MRGWeightsConfig

    path = _save(tmp_path / "model.pt", tiny_config(init_dim=16), config_to_dict(tiny_config()))
    with pytest.raises(CheckpointError, match="mrg_weights.checkpoint.*trained with init_dim=16"):
        mrg_weights(MRGWeightsConfig(checkpoint=str(path)))


# ---- resuming a training run ------------------------------------------------------------------

def _resumable(path, cfg):
    optimizer = torch.optim.Adam(MRGNet(cfg).parameters())
    return _save(path, cfg, optimizer=optimizer.state_dict(), scheduler={}, step=3, rng={})


def _train_config(out_dir, **model):
    return TrainConfig(model=tiny_config(**model), out_dir=str(out_dir), epochs=1, progress=False)


def test_resume_with_another_network_names_the_fields(tmp_path, monkeypatch):
    _resumable(tmp_path / "checkpoint.pt", tiny_config(init_dim=16, num_blocks=1))
    # The check must come before the samples are built: that takes minutes on a real run.
    monkeypatch.setattr(train_module, "prepare_samples", lambda *a, **k: pytest.fail("samples built first"))
    with pytest.raises(CheckpointError) as error:
        train(_train_config(tmp_path))
    message = str(error.value)
    assert str(tmp_path / "checkpoint.pt") in message
    assert "model.init_dim=16, model.num_blocks=1" in message and "model.init_dim=8, model.num_blocks=2" in message
    assert "train.out_dir" in message


def test_resume_from_a_checkpoint_whose_weights_do_not_fit(tmp_path):
    checkpoint = _resumable(tmp_path / "checkpoint.pt", tiny_config(hidden_dim=32))
    state = torch.load(checkpoint, weights_only=False)
    state["config"] = config_to_dict(tiny_config())
    torch.save(state, checkpoint)
    with pytest.raises(CheckpointError, match=r"trained with hidden_dim=32.*move it out of train.out_dir"):
        train(_train_config(tmp_path), samples=[])


def test_resume_from_a_file_that_is_no_training_checkpoint(tmp_path):
    (tmp_path / "checkpoint.pt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable PyTorch checkpoint"):
        train(_train_config(tmp_path), samples=[])
    _save(tmp_path / "checkpoint.pt", tiny_config())  # a model.pt copied in: no optimiser state
    with pytest.raises(CheckpointError, match=r"lacks \['optimizer', 'scheduler', 'step', 'rng'\]"):
        train(_train_config(tmp_path), samples=[])
