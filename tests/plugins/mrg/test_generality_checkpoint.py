"""The generality candidate checkpoint loads as the stage loads a checkpoint, with the shipped
network's architecture (so estimator.checkpoint= needs no other override)."""

from __future__ import annotations

from pathlib import Path

import torch

from plugins.mrg.config import ARCHITECTURE_FIELDS
from plugins.mrg.model import MRGNet, checkpoint_config, load_weights, read_checkpoint

CHECKPOINTS = Path(__file__).resolve().parents[3] / "plugins" / "mrg" / "checkpoints"


def _load(name: str):
    path = CHECKPOINTS / name
    state = read_checkpoint(path, "test", torch.device("cpu"), "")
    return path, state, checkpoint_config(state, path, "test", "")


def test_generality_checkpoint_has_the_shipped_architecture_and_other_weights():
    path, state, config = _load("mrg_generality.pt")
    _, shipped_state, shipped = _load("mrg_default.pt")
    assert {f: getattr(config, f) for f in ARCHITECTURE_FIELDS} == {f: getattr(shipped, f) for f in ARCHITECTURE_FIELDS}
    net = MRGNet(config)
    load_weights(net, state, path, "test")
    differ = [name for name, tensor in state["model"].items()
              if tensor.is_floating_point() and not torch.equal(tensor, shipped_state["model"][name])]
    assert differ, "mrg_generality.pt holds the shipped weights"
