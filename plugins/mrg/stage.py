"""The ``mrg_matching`` stage: the trained MRG network from a checkpoint, as a pipeline stage.

Ports: source (the CAD model's coarse cloud, ``preprocess.model_coarse``) and target (the scan's
coarse cloud, ``preprocess.scene_coarse``) -> hypotheses (one pose per candidate instance, for
``filter_optimize``) and correspondences (the dense matches they came from).

torch is imported when the stage runs, not when the plugins are loaded, so listing stages or
running learning-free pipelines does not pay for it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import local_to_world
from mrg_pipeline.registry import non_key, stage

from .config import ARCHITECTURE_FIELDS, MRGConfig, check_config

DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "mrg_default.pt")
_DEFAULTS = MRGConfig()


@dataclass
class MRGMatchingConfig:
    # Trained weights (train.py writes them; its config is stored inside). Its content hash is
    # part of the cache key, so retraining invalidates cached results.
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

_MODELS: dict = {}  # (path, mtime, size, device) -> (model, config): the model is loaded once per process


def load_model(path: str, device: str = "cpu"):
    """(MRGNet in eval mode, MRGConfig) from a checkpoint written by ``train.py``; cached per process."""
    from .model import MRGNet, checkpoint_config, load_weights, read_checkpoint

    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(
            f"mrg_matching.checkpoint: no file '{path}'; train one with `python -m plugins.mrg.train` "
            "(see plugins/mrg/README.md) or point the field at an existing checkpoint"
        )
    stat = file.stat()
    key = (str(file.resolve()), stat.st_mtime_ns, stat.st_size, device)
    if key not in _MODELS:
        state = read_checkpoint(path, "mrg_matching.checkpoint", device)
        cfg = checkpoint_config(state, path, "mrg_matching.checkpoint")
        model = MRGNet(cfg).to(device)
        load_weights(model, state, path, "mrg_matching.checkpoint")
        model.eval()
        _MODELS.clear()  # one model at a time: a sweep over checkpoints must not pile them up
        _MODELS[key] = (model, cfg)
    return _MODELS[key]


def _check(config: MRGMatchingConfig) -> None:
    if config.num_hypotheses < 1:
        raise ValueError(f"mrg_matching.num_hypotheses must be >= 1, got {config.num_hypotheses}")
    if config.threads < 1:
        raise ValueError(f"mrg_matching.threads must be >= 1, got {config.threads}")


@stage(
    "mrg_matching",
    version="1",
    inputs={"source": PointCloud, "target": PointCloud},
    outputs={"hypotheses": InstanceHypotheses, "correspondences": Correspondences},
    config=MRGMatchingConfig,
    source_files=("checkpoint",),
)
def mrg_matching(config: MRGMatchingConfig, source: PointCloud, target: PointCloud) -> dict:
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
    model, trained = load_model(config.checkpoint, config.device)
    for name in SWITCH_FIELDS:
        if getattr(config, name) != getattr(trained, name):
            raise ValueError(
                f"mrg_matching.{name}={getattr(config, name)!r} but checkpoint '{config.checkpoint}' was trained "
                f"with {name}={getattr(trained, name)!r}; set the field to match or use a checkpoint trained so"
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
