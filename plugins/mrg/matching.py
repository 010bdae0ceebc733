"""``mrg_matching``: the MRG network as a pipeline stage.

model (the CAD model's coarse cloud, ``preprocess.model_coarse``), scene (the scan's coarse
cloud, ``preprocess.scene_coarse``) and weights (one network or several: each an ``mrg_weights``
node, weights.py, reads a checkpoint file; a ``train_mrg`` node trains one) -> hypotheses (one pose
per candidate instance and network, for ``filter_optimize``) and correspondences (the dense
matches they came from).
runtime.py picks its threads and precision, orientations.py the model's mountings it tries.

torch is imported when the stage runs, not when the plugins are loaded, so listing stages or
running learning-free pipelines does not pay for it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, NetworkWeights, PointCloud
from mrg_pipeline.geometry import local_to_world
from mrg_pipeline.registry import non_key, resolved_key, stage

from . import runtime
from .checkpoint_io import model_from_weights
from .config import ARCHITECTURE_FIELDS, MRGConfig, check_config
from .orientations import model_orientations


def _inference(default=None):
    """A network setting applied at inference (INFERENCE_FIELDS): None takes the network's own (what
    the checkpoint was trained with), a value replaces it at inference only."""
    return dataclasses.field(default=default, metadata={"network": "inference"})


def _switch():
    """An architecture switch (SWITCH_FIELDS): None takes the network's own value, a value must
    match what the network was trained with."""
    return dataclasses.field(default=None, metadata={"network": "switch"})


def _precision_in_key(config: "MRGMatchingConfig") -> str:
    return runtime.resolve_precision(config.precision, config.device)


@dataclass
class MRGMatchingConfig:
    # Inference-time settings: null takes the network's own (the value its checkpoint was trained
    # and stored with, MRGConfig); a value replaces it at inference only, an ablation of the
    # trained network (the network is not retrained: to train at another k, set it in the
    # training config, mrg_weights.model.k, and leave this null).
    k: Optional[int] = _inference()                   # superpoint k-NN of IFT, mask and IHG
    tau: Optional[float] = _inference()               # mask confidence threshold
    use_ihg: Optional[bool] = _inference()            # False: plain top-N_l (paper Table 7)
    # N_l seeds of IHG. The network trains with 128; at inference more seeds reach the robots the
    # network is less sure of (unseen arms, single-station scans) for little more fine matching,
    # and the filter drops the extra hypotheses that are wrong (chosen on the val splits).
    num_correspondences: Optional[int] = _inference(256)
    grow_fraction: Optional[float] = _inference()
    expand_k: Optional[int] = _inference()
    max_candidate_points: Optional[int] = _inference()
    sinkhorn_iterations: Optional[int] = _inference()
    correspondence_threshold: Optional[float] = _inference()
    inlier_threshold: Optional[float] = _inference()
    refine_iterations: Optional[int] = _inference()
    # Architecture switches: null takes the network's own (what the checkpoint was trained with);
    # a value states what the network must be (an ablation row trains its own), and a network
    # trained otherwise is an error naming the field rather than silently other weights.
    use_ift: Optional[bool] = _switch()
    use_ram: Optional[bool] = _switch()
    use_nmm: Optional[bool] = _switch()
    embedding_ram: Optional[str] = _switch()
    embedding_nmm: Optional[str] = _switch()
    # The best num_hypotheses poses by score go to filter_optimize (one per IHG seed at most).
    num_hypotheses: int = 256
    # The network learnt robots that stand upright as their CAD model does in its base frame (z up,
    # the URDF convention), turned only about the vertical. A model file whose up is another axis,
    # or a robot hung from a wall or ceiling, is not found (a small tilt is tolerated, a quarter
    # turn is not). "inverted" also runs the network with the model upside down (robots hung
    # from a ceiling or gantry: two network runs per scene); "axes" with each of the model's other
    # five axes (-z, +y, -y, +x, -x) turned up (walls too: six runs). Every orientation's
    # hypotheses and correspondences go on to the filter, less those of orientation_min_score_ratio.
    # upright is the paper's method (estimator=mrg, the ablations); the default estimator
    # (conf/estimator/mrg_ensemble.yaml) sets inverted.
    orientations: str = "upright"
    # An orientation whose best hypothesis scores under this fraction of the best orientation's
    # is dropped; 0 (the default) keeps every one: a cell of many upright robots and one hung
    # from the ceiling scores the ceiling's orientation lowest, and the filter tells real fits
    # from fits on clutter better than the score does (docs/BENCHMARKS.md, generality val).
    orientation_min_score_ratio: float = 0.0
    # Arithmetic of the transformer blocks (most of the network's time): float32, bfloat16, or
    # auto = bfloat16 where the CPU computes it natively (AVX512-BF16 or AMX: faster there, and
    # the benchmark's robots are found as with float32), float32 elsewhere (emulated bfloat16
    # would be slower) and on a GPU. The key holds the resolved precision (the two give slightly
    # different numbers), so machines sharing a cache with and without bfloat16 keep both apart.
    precision: str = resolved_key("auto", _precision_in_key)
    device: str = non_key("cpu")
    # torch threads; 0 = auto: one per CPU that other processes leave idle (measured while the stage
    # builds the network's inputs, IdleCpuProbe). Two OpenMP threads on a CPU shared with another
    # busy job are slower than one (they spin against it), so a fixed 2 is for an idle machine.
    threads: int = non_key(0)
    workers: int = non_key(2)


# Derived from the fields' declarations, so a new setting is one line in the dataclass.
INFERENCE_FIELDS = tuple(f.name for f in dataclasses.fields(MRGMatchingConfig) if f.metadata.get("network") == "inference")
SWITCH_FIELDS = tuple(f.name for f in dataclasses.fields(MRGMatchingConfig) if f.metadata.get("network") == "switch")
assert set(SWITCH_FIELDS) <= set(ARCHITECTURE_FIELDS)


def inference_config(trained: MRGConfig, config: MRGMatchingConfig) -> MRGConfig:
    """The network's config ``trained`` with the inference settings of ``config`` that are set (not None)."""
    return dataclasses.replace(trained, **{name: getattr(config, name) for name in INFERENCE_FIELDS
                                           if getattr(config, name) is not None})


def _check(config: MRGMatchingConfig) -> None:
    model_orientations(config.orientations)
    if not 0 <= config.orientation_min_score_ratio <= 1:
        raise ValueError(f"mrg_matching.orientation_min_score_ratio must be in [0, 1] (0 keeps every orientation), "
                         f"got {config.orientation_min_score_ratio}")
    if config.num_hypotheses < 1:
        raise ValueError(f"mrg_matching.num_hypotheses must be >= 1, got {config.num_hypotheses}")
    if config.threads < 0:
        raise ValueError(f"mrg_matching.threads must be >= 1, or 0 for auto, got {config.threads}")


@stage(
    "mrg_matching",
    version="1",
    inputs={"model": PointCloud, "scene": PointCloud, "weights": NetworkWeights},
    outputs={"hypotheses": InstanceHypotheses, "correspondences": Correspondences},
    config=MRGMatchingConfig,
    # several networks: each proposes, the filter verifies every proposal (conf/estimator/mrg_ensemble.yaml)
    fan_in=("weights",),
    # the network's file is the weights node's setting (conf/mrg_weights/default.yaml)
    moved_fields={"checkpoint": "mrg_weights.checkpoint"},
)
def mrg_matching(config: MRGMatchingConfig, model: PointCloud, scene: PointCloud,
                 weights: list[NetworkWeights]) -> dict:
    """The MRG network (backbone, instance-focused transformer, IHG, fine matching, weighted SVD),
    once per network on ``weights`` (in wiring order) and model orientation.

    hypotheses: (H, 4, 4) world-frame model -> scene poses (x_scene = R x_model + t, origins
        applied), one per candidate instance that had >= min_correspondences dense matches: each
        network's best ``num_hypotheses`` by score, network after network (as union_hypotheses
        joins estimators: scores are not compared across networks); score = summed confidence of
        that network's dense correspondences within inlier_threshold of the pose, inlier_counts =
        their number.
    correspondences: dense matches of all candidates and networks, rows of ``model`` / ``scene``;
        score is the optimal-transport assignment probability in [0, 1] (best over candidates).
    """
    import torch

    networks = list(weights) if isinstance(weights, (list, tuple)) else [weights]
    _check(config)
    threads = torch.get_num_threads()
    probe = runtime.IdleCpuProbe() if config.threads == 0 else None
    chosen: list[int] = []

    def network_threads() -> None:
        """Before each network run; the count is chosen before the first, once the first inputs
        have been built (the probe's sample window)."""
        if not chosen:
            chosen.append(config.threads or probe.threads())
            torch.set_num_threads(chosen[0])

    proposals, matches, inputs = [], [], {}
    try:
        for index, one in enumerate(networks):
            field = "mrg_matching.weights" + (f"[{index}]" if len(networks) > 1 else "")
            runs = _network_runs(config, model, scene, one, field, network_threads, inputs)
            proposals.append(_hypotheses(runs, config.num_hypotheses))
            matches.extend(runs)
    finally:
        torch.set_num_threads(threads)

    local = np.concatenate([p[0] for p in proposals]).reshape(-1, 4, 4)
    transforms = local_to_world(local, model.origin, scene.origin)
    hypotheses = InstanceHypotheses(transforms, np.concatenate([p[1] for p in proposals]),
                                    np.concatenate([p[2] for p in proposals]))

    model_rows = np.concatenate([run["model_rows"] for run in matches])
    scene_rows = np.concatenate([run["scene_rows"] for run in matches])
    score = np.concatenate([run["corr_scores"] for run in matches])
    # Two dense points can share their nearest input row (and orientations and networks can
    # repeat a match): keep one pair per row pair, best score first.
    key = model_rows * (len(scene) + 1) + scene_rows
    order = np.lexsort((-score, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]] if len(key) else np.zeros(0, bool)
    pick = order[first]
    correspondences = Correspondences(model_rows[pick], scene_rows[pick], np.clip(score[pick], 0.0, 1.0))
    return {"hypotheses": hypotheses, "correspondences": correspondences}


def _network_runs(config: MRGMatchingConfig, model: PointCloud, scene: PointCloud, weights: NetworkWeights,
                  field: str, network_threads, inputs: dict) -> list[dict]:
    """One network's runs (``_run_outputs``), one per model orientation, less the orientations whose
    best score is under ``orientation_min_score_ratio`` x the best (they found nothing comparable).
    ``inputs`` holds the clouds' network inputs by the settings they were built with, so networks
    of one architecture build them once; ``network_threads()`` is called before each run."""
    import torch

    from .data import cloud_inputs, pair_batch, to_device

    precision = runtime.resolve_precision(config.precision, config.device)
    network, trained = model_from_weights(weights, field, config.device, precision)
    origin = f"network '{weights.metadata.get('source', 'input')}'"
    for name in SWITCH_FIELDS:
        if getattr(config, name) is not None and getattr(config, name) != getattr(trained, name):
            raise ValueError(
                f"mrg_matching.{name}={getattr(config, name)!r} but the {origin} was trained "
                f"with {name}={getattr(trained, name)!r}; set the field to match or use a network trained so"
            )
    cfg = inference_config(trained, config)
    check_config(cfg, "mrg_matching")

    runs = []
    # The scan's inputs are built once and paired with the model in each orientation.
    settings = repr(cfg)
    scene_inputs = _inputs(inputs, ("scene", settings), lambda: cloud_inputs(scene.points, cfg, None, config.workers))
    for turn, rotation in enumerate(model_orientations(config.orientations)):
        model_inputs = _inputs(inputs, ("model", turn, settings), lambda: cloud_inputs(
            model.points.astype(np.float64) @ rotation.T, cfg, None, config.workers))
        batch = to_device(pair_batch(model_inputs, scene_inputs), config.device)
        network_threads()
        with torch.inference_mode():  # no autograd bookkeeping; the modules take their inference paths
            out = network(batch, cfg)
        runs.append(_run_outputs(out, batch, rotation))
    kept = kept_orientations(np.array([run["scores"].max(initial=0.0) for run in runs]),
                             config.orientation_min_score_ratio)
    return [runs[turn] for turn in kept]


def kept_orientations(best_scores: np.ndarray, ratio: float) -> np.ndarray:
    """Rows of the orientations (best hypothesis score of each, (R,)) whose best reaches ``ratio``
    x the best of all, in their order; ratio 0 keeps every one."""
    return np.flatnonzero(best_scores >= ratio * best_scores.max(initial=0.0))


def _inputs(memo: dict, key: tuple, build):
    """``build()`` once per ``key`` (the settings' repr: equal settings share the inputs)."""
    if key not in memo:
        memo[key] = build()
    return memo[key]


def _hypotheses(runs: list[dict], count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One network's hypotheses: transforms (H, 4, 4) local, scores (H,), inlier_counts (H,), each
    orientation's best ``count`` (best_of_each_run), by descending score."""
    order = best_of_each_run([run["scores"] for run in runs], count)
    return (np.concatenate([run["transforms"] for run in runs])[order],
            np.concatenate([run["scores"] for run in runs])[order],
            np.concatenate([run["inlier_counts"] for run in runs])[order])


def best_of_each_run(run_scores: list[np.ndarray], count: int) -> np.ndarray:
    """Rows into the concatenated scores of the runs (one (H_r,) array per orientation) of each
    run's best ``count``, all of them by descending score (stable). Each orientation keeps its own
    best: ranked together, the other orientations' runs (whose fits on clutter score like real
    ones) would push the upright robots' hypotheses out."""
    scores = np.concatenate(run_scores) if run_scores else np.zeros(0)
    run_of = np.repeat(np.arange(len(run_scores)), [len(r) for r in run_scores])
    order = np.argsort(-scores, kind="stable")
    rank = np.empty(len(order), np.int64)
    for run in range(len(run_scores)):  # at most six orientations
        rows = order[run_of[order] == run]
        rank[rows] = np.arange(len(rows))
    return order[rank[order] < count]


def _run_outputs(out: dict, batch: dict, rotation: np.ndarray) -> dict:
    """One network run as numpy: transforms (H, 4, 4) local model -> local scene with the model's
    ``rotation`` folded in (so they apply to the unrotated model), scores (H,), inlier_counts (H,),
    and the dense matches as input rows model_rows / scene_rows (C,) with corr_scores (C,) float32."""
    turn = np.eye(4)
    turn[:3, :3] = rotation
    corr = out["correspondences"]
    return {
        "transforms": out["transforms"].double().cpu().numpy().reshape(-1, 4, 4) @ turn,
        "scores": out["scores"].double().cpu().numpy(),
        "inlier_counts": out["inlier_counts"].cpu().numpy(),
        "model_rows": batch["model"]["input_index"].cpu().numpy()[corr["model"].cpu().numpy()],
        "scene_rows": batch["scene"]["input_index"].cpu().numpy()[corr["scene"].cpu().numpy()],
        "corr_scores": corr["score"].cpu().numpy().astype(np.float32),
    }
