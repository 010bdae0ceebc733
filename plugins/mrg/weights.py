"""The network's weights: the shipped checkpoint and the one adapted to a model file, reading a
checkpoint into NetworkWeights and those into an MRGNet (each once per process), and the
``mrg_weights`` stage (a checkpoint file as a cached artefact)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from mrg_pipeline.artefacts import NetworkWeights
from mrg_pipeline.registry import stage

DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "mrg_default.pt")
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
    `+experiment=adapt` stored one under ``store``, else the shipped network. conf/estimator/mrg.yaml
    resolves ``checkpoint`` through it (``${mrg_checkpoint:...}``); ``estimator.checkpoint=`` overrides."""
    if not Path(store).is_dir():  # no adaptation here: no file to hash
        return DEFAULT_CHECKPOINT
    path = adapted_path(model, store)
    return str(path) if path is not None and path.is_file() else DEFAULT_CHECKPOINT


def _register_resolver() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("mrg_checkpoint"):
        OmegaConf.register_new_resolver("mrg_checkpoint", adapted_checkpoint)


_register_resolver()


_MODELS: dict = {}  # weights digest + device + precision -> (model, config): built once per process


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


_FILE_WEIGHTS: dict = {}  # (path, mtime, size) -> NetworkWeights: a benchmark reads the file once, not per scene


def load_model(path: str, device: str = "cpu", precision: str = "float32"):
    """(MRGNet in eval mode, MRGConfig) from a checkpoint written by ``train.py``; built once per process."""
    field = "mrg_matching.checkpoint"
    file = Path(path)
    stat = file.stat() if file.is_file() else None
    key = (str(file.resolve()), stat.st_mtime_ns, stat.st_size) if stat else None
    if key is None or key not in _FILE_WEIGHTS:
        weights = weights_from_checkpoint(path, field)  # raises for a missing or bad file
        _FILE_WEIGHTS.clear()
        _FILE_WEIGHTS[key] = weights
    return model_from_weights(_FILE_WEIGHTS[key], field, device, precision)


@dataclass
class MRGWeightsConfig:
    checkpoint: str = DEFAULT_CHECKPOINT  # a model.pt or checkpoint.pt written by plugins.mrg.train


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
