"""The network's checkpoint files: the shipped ones, reading a checkpoint into NetworkWeights, and
NetworkWeights into an MRGNet (built once per process and weights digest)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mrg_pipeline.artefacts import NetworkWeights

SHIPPED_DIR = str(Path(__file__).resolve().parent / "checkpoints")
DEFAULT_CHECKPOINT = str(Path(SHIPPED_DIR) / "mrg_default.pt")
# The second shipped network, run beside the first by default (conf/estimator/mrg_ensemble.yaml):
# the first fine-tuned further on the whole arm catalogue (docs/training/mrg_generality/README.md, run 8).
CATALOGUE_CHECKPOINT = str(Path(SHIPPED_DIR) / "mrg_catalogue.pt")


def weights_from_checkpoint(path: str, field: str = "mrg_weights.checkpoint") -> NetworkWeights:
    """NetworkWeights of a checkpoint written by ``train.py`` (checked: a readable MRG checkpoint
    whose weights fit its stored config; CheckpointError naming ``field`` otherwise)."""
    from .model import check_weights, checkpoint_config, read_checkpoint

    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(
            f"{field}: no file '{path}'; train one with `python -m plugins.mrg.train` "
            "(see plugins/mrg/README.md) or point the field at an existing checkpoint"
        )
    state = read_checkpoint(path, field)
    cfg = checkpoint_config(state, path, field)
    check_weights(cfg, state, path, field)
    return weights_from_state(state["model"], dataclasses.asdict(cfg),
                              {"source": file.name, "step": int(state.get("step", 0))})


def weights_from_state(state_dict: dict, config: dict, metadata: dict) -> NetworkWeights:
    """NetworkWeights of a torch state_dict (tensors -> numpy, order kept)."""
    return NetworkWeights({name: tensor.detach().cpu().numpy().copy() for name, tensor in state_dict.items()},
                          dict(config), dict(metadata))


_MODELS: dict = {}  # weights digest + device + precision -> (model, config): built once per process


def model_from_weights(weights: NetworkWeights, field: str, device: str = "cpu", precision: str = "float32"):
    """(MRGNet in eval mode, MRGConfig) rebuilt from NetworkWeights; built once per process and digest.
    ``precision`` bfloat16: the transformer blocks hold bfloat16 copies of the weights (inference only)."""
    import torch

    from .ift import blocks_in_dtype
    from .model import MRGNet, checkpoint_config, check_weights, load_weights

    key = (weights.digest(), device, precision)
    if key not in _MODELS:
        tensors = {name: torch.from_numpy(value.copy(order="C")) for name, value in weights.tensors.items()}
        state = {"model": tensors, "config": weights.config}
        origin = weights.metadata.get("source", "the weights artefact")
        cfg = checkpoint_config(state, origin, field)
        check_weights(cfg, state, origin, field)
        model = MRGNet(cfg).to(device)
        load_weights(model, state, origin, field)
        model.eval()
        if precision == "bfloat16":
            model.transformer = blocks_in_dtype(model.transformer, torch.bfloat16)
        _MODELS.clear()  # one model at a time: a sweep over checkpoints must not pile them up
        _MODELS[key] = (model, cfg)
    return _MODELS[key]


def load_model(path: str, device: str = "cpu", precision: str = "float32", field: str = "mrg_weights.checkpoint"):
    """(MRGNet in eval mode, MRGConfig) from a checkpoint written by ``train.py``, for scripts and
    tests that run the network outside the pipeline; errors name ``field``."""
    return model_from_weights(weights_from_checkpoint(path, field), field, device, precision)
