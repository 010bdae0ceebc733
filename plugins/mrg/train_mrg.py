"""The ``train_mrg`` stage: training of the MRG network as a cached pipeline node.

    python -m mrg_pipeline +experiment=mrg_train                         # train, then run the scene with it
    python -m mrg_pipeline +experiment=mrg_train mrg_weights.epochs=40    # another run, its own cache entry

Its output is the same ``weights`` artefact (NetworkWeights) as the ``mrg_weights`` stage, so
``mrg_matching`` takes either. The cache key is the stage's config (``TrainConfig`` without its
non-key fields: where files go, threads, the progress bar) and the code it imports, train.py's
included, so everything that makes the training samples (the synthetic scenes, the dataset
loader, preprocess): change any of them and the network is trained again; change nothing and a sweep over
tau, theta or k reuses the trained weights. A dataset root is named by its path: roots written by
``plugins.dataset`` live under ``<cache dir>/dataset/<key of their settings and code>``, so the
path names the content.

The training run itself (checkpoints, loss.csv, loss.png, val.csv) goes to
``<out_dir>/<run digest>/``, the digest taken over the same key fields and code, so a killed
pipeline run started again resumes the training where its last checkpoint left it; its samples go
to ``<data_dir>/code-<code hash>/<data key>/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from mrg_pipeline.artefacts import NetworkWeights
from mrg_pipeline.registry import key_fields, stage

from .config import TrainConfig

def run_digest(config: TrainConfig, code_hash: str) -> str:
    """16 hex digits over the key fields of ``config`` and ``code_hash``: the training run's folder name."""
    plain = dataclasses.asdict(config)
    keyed = {name: plain[name] for name in key_fields(TrainConfig)}
    text = json.dumps({"config": keyed, "code": code_hash}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@stage(
    "train_mrg",
    version="1",
    inputs={},
    outputs={"weights": NetworkWeights},
    config=TrainConfig,
)
def train_mrg(config: TrainConfig) -> dict:
    """weights: the network after ``epochs`` epochs (or ``max_steps`` steps) of plugins.mrg.train on
    the configured data; metadata names the run folder and the number of steps."""
    import torch

    from .checkpoint_io import weights_from_state
    from .train import train

    code_hash = train_mrg.stage_spec.code_hash
    run_dir = Path(config.out_dir) / run_digest(config, code_hash)
    # train.py keys its sample folders by the data settings only; under a folder named by the code
    # hash, samples made by older generator or preprocess code are never reused
    data_dir = Path(config.data_dir) / f"code-{code_hash[:16]}"
    result = train(dataclasses.replace(config, out_dir=str(run_dir), data_dir=str(data_dir)))
    state = torch.load(run_dir / "model.pt", map_location="cpu", weights_only=False)
    return {"weights": weights_from_state(state["model"], state["config"],
                                          {"source": f"train_mrg run {run_dir.as_posix()}", "step": result["step"]})}
