"""Checkpoint files of the learned baselines (CONSAC's sampler, PointCLM's embedding): one format,
one atomic save, one validated load, one per-process cache of the loaded network."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Callable

_LOADED: dict = {}  # (kind, path, mtime) -> network: each checkpoint is loaded once per process


def save(path, kind: str, net, extra: dict) -> None:
    """Writes ``net`` (a module with a dataclass ``config``) atomically as a ``kind`` checkpoint."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"kind": kind, "architecture": asdict(net.config), "state_dict": net.state_dict(), **extra}, tmp)
    os.replace(tmp, path)


def load(path: str, field: str, kind: str, build: Callable, what: str, trainer: str):
    """(network in eval mode, the checkpoint dict). ``build(architecture dict)`` makes the network;
    a missing or foreign file fails in one line that names ``field`` and the ``trainer`` module."""
    import torch

    if not Path(path).is_file():
        raise ValueError(f"{field}: no checkpoint at '{path}'; train one with "
                         f"`python -m {trainer}` or point the field at the shipped file")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("kind") != kind:
        raise ValueError(f"{field}: '{path}' is not a {what} checkpoint ({trainer.rsplit('.', 1)[-1]} writes them)")
    net = build(state["architecture"])
    net.load_state_dict(state["state_dict"])
    return net.eval(), state


def cached(kind: str, path: str, loader: Callable):
    """``loader(path)``'s network, loaded again only when the file changes."""
    stamp = (kind, str(path), Path(path).stat().st_mtime_ns if Path(path).is_file() else None)
    if stamp not in _LOADED:
        for key in [key for key in _LOADED if key[0] == kind]:
            del _LOADED[key]
        _LOADED[stamp] = loader(path)
    return _LOADED[stamp]
