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
from typing import Optional

import numpy as np

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, NetworkWeights, PointCloud
from mrg_pipeline.geometry import local_to_world
from mrg_pipeline.registry import non_key, resolved_key, stage

from .config import ARCHITECTURE_FIELDS, MRGConfig, check_config

DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "mrg_default.pt")
_DEFAULTS = MRGConfig()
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


def _precision_in_key(config: "MRGMatchingConfig") -> str:
    return resolve_precision(config.precision, config.device)


@dataclass
class MRGMatchingConfig:
    # Trained weights (train.py writes them; its config is stored inside), used when the weights
    # port is not wired. The key holds the file's content hash, not its path (the default path is
    # absolute: two clones, or a copied checkpoint, share cache entries), so retraining
    # invalidates cached results and moving the file does not. With weights wired (an
    # ``mrg_weights`` or ``train_mrg`` node) leave it "".
    checkpoint: str = non_key(DEFAULT_CHECKPOINT)
    # Inference-time settings (the checkpoint's values are replaced by these):
    k: int = _DEFAULTS.k                                    # superpoint k-NN of IFT, mask and IHG
    tau: float = _DEFAULTS.tau                              # mask confidence threshold
    use_ihg: bool = _DEFAULTS.use_ihg                       # False: plain top-N_l (paper Table 7)
    # N_l seeds of IHG. The network trains with 128; at inference more seeds reach the robots the
    # network is less sure of (unseen arms, single-station scans) for little more fine matching,
    # and the filter drops the extra hypotheses that are wrong (chosen on the val splits).
    num_correspondences: int = 256
    grow_fraction: float = _DEFAULTS.grow_fraction
    expand_k: int = _DEFAULTS.expand_k
    max_candidate_points: int = _DEFAULTS.max_candidate_points
    sinkhorn_iterations: int = _DEFAULTS.sinkhorn_iterations
    correspondence_threshold: float = _DEFAULTS.correspondence_threshold
    inlier_threshold: float = _DEFAULTS.inlier_threshold
    refine_iterations: int = _DEFAULTS.refine_iterations
    # Architecture switches: null takes the network's own (what the checkpoint was trained with);
    # a value states what the network must be (an ablation row trains its own), and a network
    # trained otherwise is an error naming the field rather than silently other weights.
    use_ift: Optional[bool] = None
    use_ram: Optional[bool] = None
    use_nmm: Optional[bool] = None
    embedding_ram: Optional[str] = None
    embedding_nmm: Optional[str] = None
    # The best num_hypotheses poses by score go to filter_optimize (one per IHG seed at most).
    num_hypotheses: int = 256
    # The network learnt robots that stand upright as their CAD model does in its base frame (z up,
    # the URDF convention), turned only about the vertical. A model file whose up is another axis,
    # or a robot hung from a wall or ceiling, is not found: on the demo cell the model tilted by 20°
    # still finds 4/4, by 45° or 90° none. "axes" also runs the network with the model's other five
    # axes (-z, +y, -y, +x, -x) turned up, and keeps the hypotheses and correspondences of every
    # orientation whose best score reaches half the best of all: six network runs per scene.
    orientations: str = "upright"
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


INFERENCE_FIELDS = ("k", "tau", "use_ihg", "num_correspondences", "grow_fraction", "expand_k", "max_candidate_points",
                    "sinkhorn_iterations", "correspondence_threshold", "inlier_threshold", "refine_iterations")
SWITCH_FIELDS = ("use_ift", "use_ram", "use_nmm", "embedding_ram", "embedding_nmm")
assert set(SWITCH_FIELDS) <= set(ARCHITECTURE_FIELDS)

_MODELS: dict = {}  # weights digest + device + precision -> (model, config): built once per process
PRECISIONS = ("auto", "float32", "bfloat16")


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """float32 or bfloat16: ``auto`` is bfloat16 on a CPU with native bfloat16 arithmetic."""
    if precision not in PRECISIONS:
        raise ValueError(f"mrg_matching.precision must be one of {PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision
    if not str(device).startswith("cpu"):
        return "float32"
    import torch

    native = getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)() or \
        getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)()
    return "bfloat16" if native else "float32"


def resolve_threads(threads: int, sample_seconds: float = 0.1) -> int:
    """``threads`` when > 0; for 0, the CPUs of this process's affinity that the other processes
    left idle over ``sample_seconds`` (``threads_for_idle``), or 1 where that cannot be measured."""
    if threads > 0:
        return threads
    return IdleCpuProbe().threads(sample_seconds)


class IdleCpuProbe:
    """Measures, from its creation to ``threads()``, how much CPU the other processes use.

    The stage creates one before it builds the network's inputs (numpy and scipy work whose own
    threads are ``workers``) and asks it for torch's thread count after: the input building is the
    sample window, so auto threads cost no waiting (a 0.1 s sleep before). This process's own CPU
    time is subtracted, so its busy input threads do not count as someone else's.
    """

    def __init__(self) -> None:
        import os
        import time

        self.cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        try:
            self._start = (_cpu_ticks(), time.monotonic())
        except (OSError, ValueError, IndexError):  # no /proc (not Linux)
            self._start = None

    def threads(self, min_seconds: float = 0.1) -> int:
        """One thread per CPU left idle by other processes since creation (waits until at least
        ``min_seconds`` have passed: a shorter window holds too few clock ticks); 1 where the
        machine has one CPU or no /proc."""
        import os
        import time

        if self.cpus <= 1 or self._start is None:
            return 1
        before, started = self._start
        elapsed = time.monotonic() - started
        if elapsed < min_seconds:
            time.sleep(min_seconds - elapsed)
            elapsed = time.monotonic() - started
        try:
            after = _cpu_ticks()
        except (OSError, ValueError, IndexError):
            return 1
        other_ticks = (after[0] - before[0]) - (after[1] - before[1])
        busy_elsewhere = max(0.0, other_ticks) / os.sysconf("SC_CLK_TCK") / max(elapsed, 1e-6)
        return threads_for_idle(busy_elsewhere, self.cpus, os.cpu_count() or self.cpus)


def threads_for_idle(busy_elsewhere: float, cpus: int, machine_cpus: int) -> int:
    """Threads for ``cpus`` usable CPUs when other processes keep ``busy_elsewhere`` CPUs of the
    machine's ``machine_cpus`` busy (their busy CPUs may lie inside our affinity): at least 1; a
    CPU counts as idle when at least 0.7 of it is."""
    idle = min(float(cpus), machine_cpus - busy_elsewhere)
    return max(1, int(idle + 0.3))


def _cpu_ticks() -> tuple[float, float]:
    """(busy ticks of all CPUs since boot, ticks this process has run) from /proc."""
    with open("/proc/stat") as stat:
        fields = [float(value) for value in stat.readline().split()[1:9]]
    busy = sum(fields) - fields[3] - fields[4]                         # all but idle and iowait
    with open("/proc/self/stat") as own:
        parts = own.read().rsplit(")", 1)[1].split()
    return busy, float(parts[11]) + float(parts[12])                  # utime + stime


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


ORIENTATIONS = ("upright", "axes")


def model_orientations(orientations: str) -> np.ndarray:
    """(R, 3, 3) rotations applied to the model before matching: the identity for "upright"; for
    "axes" the six rotations that turn the model's +z, -z, +y, -y, +x, -x axis up (onto +z),
    identity first. The turn about the vertical is left to the network (it learnt every yaw)."""
    if orientations not in ORIENTATIONS:
        raise ValueError(f"mrg_matching.orientations must be one of {ORIENTATIONS}, got {orientations!r}")
    upright = np.eye(3)[None]
    if orientations == "upright":
        return upright
    turns = [
        [[1, 0, 0], [0, -1, 0], [0, 0, -1]],   # -z up (upside down)
        [[1, 0, 0], [0, 0, -1], [0, 1, 0]],    # +y up
        [[1, 0, 0], [0, 0, 1], [0, -1, 0]],    # -y up
        [[0, 0, -1], [0, 1, 0], [1, 0, 0]],    # +x up
        [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],    # -x up
    ]
    return np.concatenate([upright, np.asarray(turns, np.float64)])


def _check(config: MRGMatchingConfig) -> None:
    model_orientations(config.orientations)
    if config.num_hypotheses < 1:
        raise ValueError(f"mrg_matching.num_hypotheses must be >= 1, got {config.num_hypotheses}")
    if config.threads < 0:
        raise ValueError(f"mrg_matching.threads must be >= 1, or 0 for auto, got {config.threads}")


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

    from .data import cloud_inputs, pair_batch, to_device

    _check(config)
    precision = resolve_precision(config.precision, config.device)
    if weights is not None:
        model, trained = model_from_weights(weights, "mrg_matching.weights", config.device, precision)
        origin = f"weights '{weights.metadata.get('source', 'input')}'"
    elif config.checkpoint:
        model, trained = load_model(config.checkpoint, config.device, precision)
        origin = f"checkpoint '{config.checkpoint}'"
    else:
        raise ValueError("mrg_matching: no network: wire its weights input (an mrg_weights or train_mrg node) "
                         "or set mrg_matching.checkpoint to a model.pt")
    for name in SWITCH_FIELDS:
        if getattr(config, name) is not None and getattr(config, name) != getattr(trained, name):
            raise ValueError(
                f"mrg_matching.{name}={getattr(config, name)!r} but the {origin} was trained "
                f"with {name}={getattr(trained, name)!r}; set the field to match or use a network trained so"
            )
    cfg = dataclasses.replace(trained, **{name: getattr(config, name) for name in INFERENCE_FIELDS})
    check_config(cfg, "mrg_matching")

    threads = torch.get_num_threads()
    probe = IdleCpuProbe() if config.threads == 0 else None
    runs = []
    try:
        # The scan's inputs are built once and paired with the model in each orientation.
        target_inputs = cloud_inputs(target.points, cfg, None, config.workers)
        for rotation in model_orientations(config.orientations):
            source_inputs = cloud_inputs(source.points.astype(np.float64) @ rotation.T, cfg, None, config.workers)
            batch = to_device(pair_batch(source_inputs, target_inputs), config.device)
            if not runs:  # the first network run: the inputs have been built, the probe has sampled
                torch.set_num_threads(config.threads or probe.threads())
            with torch.inference_mode():  # no autograd bookkeeping; the modules take their inference paths
                out = model(batch, cfg)
            runs.append(_run_outputs(out, batch, rotation))
    finally:
        torch.set_num_threads(threads)

    # Orientations that found nothing comparable to the best one add only false matches.
    best = max(run["scores"].max(initial=0.0) for run in runs)
    kept = [run for run in runs if run["scores"].max(initial=0.0) >= 0.5 * best]
    scores = np.concatenate([run["scores"] for run in kept])
    order = np.argsort(-scores, kind="stable")[: config.num_hypotheses]
    local = np.concatenate([run["transforms"] for run in kept])[order]
    transforms = local_to_world(local, source.origin, target.origin)
    inlier_counts = np.concatenate([run["inlier_counts"] for run in kept])[order]
    hypotheses = InstanceHypotheses(transforms.reshape(-1, 4, 4), scores[order], inlier_counts)

    src_rows = np.concatenate([run["src_rows"] for run in kept])
    tgt_rows = np.concatenate([run["tgt_rows"] for run in kept])
    score = np.concatenate([run["corr_scores"] for run in kept])
    # Two dense points can share their nearest input row (and orientations can repeat a match):
    # keep one pair per row pair, best score first.
    key = src_rows * (len(target) + 1) + tgt_rows
    order = np.lexsort((-score, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]] if len(key) else np.zeros(0, bool)
    pick = order[first]
    correspondences = Correspondences(src_rows[pick], tgt_rows[pick], np.clip(score[pick], 0.0, 1.0))
    return {"hypotheses": hypotheses, "correspondences": correspondences}


def _run_outputs(out: dict, batch: dict, rotation: np.ndarray) -> dict:
    """One network run as numpy: transforms (H, 4, 4) local model -> local scene with the model's
    ``rotation`` folded in (so they apply to the unrotated model), scores (H,), inlier_counts (H,),
    and the dense matches as input rows src_rows / tgt_rows (C,) with corr_scores (C,) float32."""
    turn = np.eye(4)
    turn[:3, :3] = rotation
    corr = out["correspondences"]
    return {
        "transforms": out["transforms"].double().cpu().numpy().reshape(-1, 4, 4) @ turn,
        "scores": out["scores"].double().cpu().numpy(),
        "inlier_counts": out["inlier_counts"].cpu().numpy(),
        "src_rows": batch["src"]["input_index"].cpu().numpy()[corr["src"].cpu().numpy()],
        "tgt_rows": batch["tgt"]["input_index"].cpu().numpy()[corr["tgt"].cpu().numpy()],
        "corr_scores": corr["score"].cpu().numpy().astype(np.float32),
    }
