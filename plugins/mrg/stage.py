"""The MRG network as pipeline stages.

* ``mrg_weights``: a checkpoint file (``python -m plugins.mrg.train``'s model.pt) -> weights
  (NetworkWeights), keyed by the file's content. ``train_mrg`` (training_stage.py) makes the same
  artefact by training, keyed by its config, the data's code and the samples it trains on.
* ``mrg_matching``: source (the CAD model's coarse cloud, ``preprocess.model_coarse``), target
  (the scan's coarse cloud, ``preprocess.scene_coarse``) and optionally weights -> hypotheses (one
  pose per candidate instance, for ``filter_optimize``) and correspondences (the dense matches
  they came from). Without a wired ``weights`` port it reads ``checkpoint`` itself.

torch is imported when the stage runs, not when the plugins are loaded, so listing stages or
running learning-free pipelines does not pay for it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, NetworkWeights, PointCloud
from mrg_pipeline.geometry import local_to_world
from mrg_pipeline.registry import non_key, stage

from .config import ARCHITECTURE_FIELDS, MRGConfig, check_config

DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "mrg_default.pt")
_DEFAULTS = MRGConfig()


@dataclass
class MRGMatchingConfig:
    # Trained weights (train.py writes them; its config is stored inside), used when the weights
    # port is not wired. Its content hash is part of the cache key, so retraining invalidates
    # cached results. With weights wired (an ``mrg_weights`` or ``train_mrg`` node) leave it "".
    checkpoint: str = DEFAULT_CHECKPOINT
    # Inference-time settings (the checkpoint's values are replaced by these):
    k: int = _DEFAULTS.k                                    # superpoint k-NN of IFT, mask and IHG
    tau: float = _DEFAULTS.tau                              # mask confidence threshold
    use_ihg: bool = _DEFAULTS.use_ihg                       # False: plain top-N_l (paper Table 7)
    num_correspondences: int = _DEFAULTS.num_correspondences  # N_l
    grow_fraction: float = _DEFAULTS.grow_fraction
    expand_k: int = _DEFAULTS.expand_k
    max_candidate_points: int = _DEFAULTS.max_candidate_points
    sinkhorn_iterations: int = _DEFAULTS.sinkhorn_iterations
    correspondence_threshold: float = _DEFAULTS.correspondence_threshold
    inlier_threshold: float = _DEFAULTS.inlier_threshold
    refine_iterations: int = _DEFAULTS.refine_iterations
    # Architecture switches: they must equal the checkpoint's (an ablation trains its own
    # checkpoint); a mismatch is an error naming the field rather than silently wrong weights.
    use_ift: bool = _DEFAULTS.use_ift
    use_ram: bool = _DEFAULTS.use_ram
    use_nmm: bool = _DEFAULTS.use_nmm
    embedding_ram: str = _DEFAULTS.embedding_ram
    embedding_nmm: str = _DEFAULTS.embedding_nmm
    # The best num_hypotheses poses by score go to filter_optimize.
    num_hypotheses: int = 128
    device: str = non_key("cpu")
    # torch threads: on a CPU shared with other jobs one thread is faster than two (OpenMP threads
    # of medium-size ops spin against the other processes); raise it on an idle machine.
    threads: int = non_key(1)
    workers: int = non_key(2)


INFERENCE_FIELDS = ("k", "tau", "use_ihg", "num_correspondences", "grow_fraction", "expand_k", "max_candidate_points",
                    "sinkhorn_iterations", "correspondence_threshold", "inlier_threshold", "refine_iterations")
SWITCH_FIELDS = ("use_ift", "use_ram", "use_nmm", "embedding_ram", "embedding_nmm")
assert set(SWITCH_FIELDS) <= set(ARCHITECTURE_FIELDS)

_MODELS: dict = {}  # weights digest + device -> (model, config): the model is built once per process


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


def model_from_weights(weights: NetworkWeights, field: str, device: str = "cpu"):
    """(MRGNet in eval mode, MRGConfig) rebuilt from NetworkWeights; built once per process and digest."""
    import torch

    from .model import MRGNet, checkpoint_config, check_weights, load_weights

    key = (weights.digest(), device)
    if key not in _MODELS:
        tensors = {name: torch.from_numpy(value.copy(order="C")) for name, value in weights.tensors.items()}
        state = {"model": tensors, "config": weights.config}
        origin = weights.metadata.get("source", "the weights artefact")
        cfg = checkpoint_config(state, origin, field)
        check_weights(cfg, state, origin, field)
        model = MRGNet(cfg).to(device)
        load_weights(model, state, origin, field)
        model.eval()
        _MODELS.clear()  # one model at a time: a sweep over checkpoints must not pile them up
        _MODELS[key] = (model, cfg)
    return _MODELS[key]


_FILE_WEIGHTS: dict = {}  # (path, mtime, size) -> NetworkWeights: a benchmark reads the file once, not per scene


def load_model(path: str, device: str = "cpu"):
    """(MRGNet in eval mode, MRGConfig) from a checkpoint written by ``train.py``; built once per process."""
    field = "mrg_matching.checkpoint"
    file = Path(path)
    stat = file.stat() if file.is_file() else None
    key = (str(file.resolve()), stat.st_mtime_ns, stat.st_size) if stat else None
    if key is None or key not in _FILE_WEIGHTS:
        weights = weights_from_checkpoint(path, field)  # raises for a missing or bad file
        _FILE_WEIGHTS.clear()
        _FILE_WEIGHTS[key] = weights
    return model_from_weights(_FILE_WEIGHTS[key], field, device)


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


def _check(config: MRGMatchingConfig) -> None:
    if config.num_hypotheses < 1:
        raise ValueError(f"mrg_matching.num_hypotheses must be >= 1, got {config.num_hypotheses}")
    if config.threads < 1:
        raise ValueError(f"mrg_matching.threads must be >= 1, got {config.threads}")


@stage(
    "mrg_matching",
    version="1",
    inputs={"source": PointCloud, "target": PointCloud, "weights": NetworkWeights},
    outputs={"hypotheses": InstanceHypotheses, "correspondences": Correspondences},
    config=MRGMatchingConfig,
    source_files=("checkpoint",),
    optional_inputs=("weights",),
)
def mrg_matching(config: MRGMatchingConfig, source: PointCloud, target: PointCloud,
                 weights: NetworkWeights | None = None) -> dict:
    """The MRG network (backbone, instance-focused transformer, IHG, fine matching, weighted SVD).

    hypotheses: (H, 4, 4) world-frame model -> scene poses (x_scene = R x_model + t, origins
        applied), one per candidate instance that had >= min_correspondences dense matches, best
        ``num_hypotheses`` by score; score = summed confidence of the dense correspondences (of all
        candidates) within inlier_threshold of the pose, inlier_counts = their number.
    correspondences: dense matches of all candidates, rows of ``source`` / ``target``; score is
        the optimal-transport assignment probability in [0, 1] (best over candidates).
    """
    import torch

    from .data import build_inputs, to_device

    _check(config)
    if weights is not None:
        model, trained = model_from_weights(weights, "mrg_matching.weights", config.device)
        origin = f"weights '{weights.metadata.get('source', 'input')}'"
    elif config.checkpoint:
        model, trained = load_model(config.checkpoint, config.device)
        origin = f"checkpoint '{config.checkpoint}'"
    else:
        raise ValueError("mrg_matching: no network: wire its weights input (an mrg_weights or train_mrg node) "
                         "or set mrg_matching.checkpoint to a model.pt")
    for name in SWITCH_FIELDS:
        if getattr(config, name) != getattr(trained, name):
            raise ValueError(
                f"mrg_matching.{name}={getattr(config, name)!r} but the {origin} was trained "
                f"with {name}={getattr(trained, name)!r}; set the field to match or use a network trained so"
            )
    cfg = dataclasses.replace(trained, **{name: getattr(config, name) for name in INFERENCE_FIELDS})
    check_config(cfg, "mrg_matching")

    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        batch = to_device(build_inputs(source.points, target.points, cfg, workers=config.workers), config.device)
        with torch.inference_mode():  # no autograd bookkeeping; the modules take their inference paths
            out = model(batch, cfg)
    finally:
        torch.set_num_threads(threads)

    scores = out["scores"].double().cpu().numpy()
    order = np.argsort(-scores, kind="stable")[: config.num_hypotheses]
    transforms = local_to_world(out["transforms"].double().cpu().numpy()[order], source.origin, target.origin)
    hypotheses = InstanceHypotheses(transforms.reshape(-1, 4, 4), scores[order],
                                    out["inlier_counts"].cpu().numpy()[order])

    corr = out["correspondences"]
    src_rows = batch["src"]["input_index"].cpu().numpy()[corr["src"].cpu().numpy()]
    tgt_rows = batch["tgt"]["input_index"].cpu().numpy()[corr["tgt"].cpu().numpy()]
    score = corr["score"].cpu().numpy().astype(np.float32)
    # Two dense points can share their nearest input row: keep one pair per row pair, best score first.
    key = src_rows * (len(target) + 1) + tgt_rows
    order = np.lexsort((-score, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]] if len(key) else np.zeros(0, bool)
    pick = order[first]
    correspondences = Correspondences(src_rows[pick], tgt_rows[pick], np.clip(score[pick], 0.0, 1.0))
    return {"hypotheses": hypotheses, "correspondences": correspondences}
