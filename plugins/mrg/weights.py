"""The ``mrg_weights`` stage: a checkpoint file as the network's weights (NetworkWeights), the
artefact ``mrg_matching`` reads on its ``weights`` port; and which checkpoint a run takes by
default: the one adapted to the run's model file, else the shipped one."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mrg_pipeline.artefacts import NetworkWeights
from mrg_pipeline.registry import non_key, stage

from .checkpoint_io import DEFAULT_CHECKPOINT, SHIPPED_DIR, weights_from_checkpoint

# Networks adapted to one robot (`+experiment=adapt`, plugins/adapt), relative to the directory
# runs start from: <store>/<sha256 of the model file>/model.pt.
ADAPTED_STORE = "runs/adapted"


def adapted_path(model, store: str = ADAPTED_STORE) -> Path | None:
    """Where the network adapted to the model file ``model`` is stored (it may not exist yet);
    None for no single model file (the demo, a list of models)."""
    from mrg_pipeline.cache import file_content_hash

    if not isinstance(model, (str, Path)) or not Path(model).is_file():
        return None
    return Path(store) / file_content_hash(model) / "model.pt"


def adapted_checkpoint(model=None, store: str = ADAPTED_STORE) -> str:
    """The checkpoint a run of ``model`` uses: the network adapted to that model's content when
    `+experiment=adapt` stored one under ``store``, else the shipped network. conf/mrg_weights/default.yaml
    resolves ``checkpoint`` through it (``${mrg_checkpoint:...}``); ``mrg_weights.checkpoint=`` overrides."""
    if not Path(store).is_dir():  # no adaptation here: no file to hash
        return DEFAULT_CHECKPOINT
    path = adapted_path(model, store)
    return str(path) if path is not None and path.is_file() else DEFAULT_CHECKPOINT


def shipped_checkpoint(name: str) -> str:
    """The path of the shipped checkpoint file ``name`` (plugins/mrg/checkpoints/), wherever the
    package is installed; conf/mrg_weights/catalogue.yaml resolves through it."""
    path = Path(SHIPPED_DIR) / name
    if not path.is_file():
        known = ", ".join(sorted(p.name for p in Path(SHIPPED_DIR).glob("*.pt")))
        raise FileNotFoundError(f"mrg_shipped_checkpoint: no shipped checkpoint '{name}' in {SHIPPED_DIR}; shipped: {known}")
    return str(path)


def _register_resolver() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("mrg_checkpoint"):
        OmegaConf.register_new_resolver("mrg_checkpoint", adapted_checkpoint)
    if not OmegaConf.has_resolver("mrg_shipped_checkpoint"):
        OmegaConf.register_new_resolver("mrg_shipped_checkpoint", shipped_checkpoint)


_register_resolver()


@dataclass
class MRGWeightsConfig:
    # A model.pt or checkpoint.pt written by plugins.mrg.train. The key holds the file's content
    # hash (source_files), not its path (the default path is absolute): two clones, or a copied
    # checkpoint, share cache entries; retraining invalidates them, moving the file does not.
    checkpoint: str = non_key(DEFAULT_CHECKPOINT)


@stage(
    "mrg_weights",
    version="1",
    inputs={},
    outputs={"weights": NetworkWeights},
    config=MRGWeightsConfig,
    source_files=("checkpoint",),
)
def mrg_weights(config: MRGWeightsConfig) -> dict:
    """weights: the checkpoint's tensors and MRGConfig (NetworkWeights), checked to fit each other."""
    return {"weights": weights_from_checkpoint(config.checkpoint)}
