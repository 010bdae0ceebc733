"""Adapt the shipped network to one robot: ``python -m mrg_pipeline +experiment=adapt input.model=M``.

Two stages (conf/experiment/adapt.yaml wires them):

* ``adapt_mrg``: the robot's model file -> weights (NetworkWeights) and a report (adapt.json,
  adapt.md). It generates synthetic cells of that robot (plugins.dataset's generator with the
  generality protocol's layouts and scanners: pedestals, rails, clutter, 1-4 stations; a URDF
  also in varied joint configurations), fine-tunes the shipped network on them mixed with cells of
  the robots it was trained on (so it does not forget them), at a low learning rate, and validates
  every epoch on cells of the robot it did not train on. The epoch with the best validation
  recall wins, the shipped network (epoch 0) included: an adaptation that does not help keeps the
  shipped weights, and the report says so. A wall-clock budget (``budget_minutes``) bounds the
  whole run; a killed run started again resumes (cells, samples, the training checkpoint and the
  time already spent are kept under ``work_dir``).
* ``store_adapted``: writes the weights to ``<store_dir>/<sha256 of the model file>/model.pt``,
  where the ``mrg_weights`` node finds them for a later run of the same model content
  (``adapted_checkpoint`` in plugins/mrg/weights.py; ``mrg_weights.checkpoint=`` still overrides).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, List, Optional

import numpy as np

from mrg_pipeline.artefacts import FileBundle, NetworkWeights
from mrg_pipeline.cache import file_content_hash, write_bytes_atomic
from mrg_pipeline.registry import non_key, resolved_key, stage
from plugins.dataset.synthetic.generate import DatasetConfig, ScannerVariation, TierConfig
from plugins.io.urdf import UrdfConfig
from plugins.synth.cell import CellConfig
from plugins.synth.scanner import ScannerConfig

from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, weights_from_checkpoint
from plugins.mrg.weights import adapted_path, ADAPTED_STORE

log = logging.getLogger(__name__)

# Files the synthetic cell generator reads as a robot (plugins.synth.robots.load_robot).
_SYNTH_SUFFIXES = (".urdf", ".stl", ".obj", ".ply", ".glb", ".gltf", ".off")


def _cells() -> DatasetConfig:
    """The target robot's cells: the generality protocol's layouts and training scanners
    (conf/dataset/_generality.yaml), without wall and ceiling mounts: the network learns the
    robot upright, and the pipeline turns the model for the others (estimator.orientations)."""
    return DatasetConfig(
        seed=31,
        distractors=["ur5", "ur10", "panda", "xarm7", "kuka_iiwa", "kuka_kr6_r900", "unitree_z1"],
        tiers={
            "easy": TierConfig(1, 3, 0, 1, 3, 4, 0.5, 0.3),
            "medium": TierConfig(3, 6, 1, 2, 2, 3, 1.0, 0.4),
            "hard": TierConfig(4, 6, 2, 3, 1, 2, 1.6, 0.5),
        },
        tier_cycle=["easy", "medium", "hard"],
        cell=CellConfig(rail_probability=0.1, ceiling_mount_probability=0.0, wall_mount_probability=0.0,
                        pedestal_height_min_m=0.2, pedestal_height_max_m=1.2, floor_robot_area_factor=4.0),
        scanner=ScannerConfig(angular_step_deg=0.2, visibility_samples=10000),
        # the training scanners' ranges, but no step finer than 0.2 deg: the network sees the scan on
        # a 6 cm grid, and a 0.1 deg scan costs four times the rays of a 0.2 deg one
        scanner_variation=ScannerVariation(angular_step_deg=[0.2, 0.3], range_noise_sigma_m=[0.001, 0.005],
                                           registration_sigma_m=[0.0, 0.003], registration_sigma_deg=[0.0, 0.05],
                                           mixed_pixel_probability=[0.1, 0.5], export_voxel_m=[0.0, 0.01]),
        workers=2, progress=True,
    )


def _store_state(config: "StoreAdaptedConfig") -> str:
    """The stored file's content hash (or "missing"): a removed or replaced file makes the key new,
    so the store stage writes it again instead of answering from the cache."""
    path = adapted_path(config.model, config.store_dir) if config.model else None
    return file_content_hash(path) if path is not None and path.is_file() else "missing"


@dataclass
class AdaptConfig:
    model: Optional[str] = None            # the robot: a mesh file (STL, OBJ, PLY, GLB, OFF) or a URDF
    model_units: str = "m"                 # units of a mesh file
    urdf: UrdfConfig = field(default_factory=UrdfConfig)
    init_weights: str = DEFAULT_CHECKPOINT  # the network adapted (the shipped one)
    # CPU minutes of the whole run (cells, samples, training, validation; this process and its
    # workers; resumed runs included): at most this many minutes on an idle 2-core machine. An
    # epoch starts only while the budget left covers the longest epoch so far; a budget spent on
    # the cells and samples keeps the starting network.
    budget_minutes: float = 30.0
    cells: DatasetConfig = field(default_factory=_cells)
    train_scenes: int = 10                 # cells of the robot to train on ...
    val_scenes: int = 4                    # ... and others to validate on (whole cells)
    augmentations: int = 3                 # crops per training cell
    # URDF robots: each cell's joint spread drawn from these (rad about the nominal configuration)
    joint_spreads: List[float] = field(default_factory=lambda: [0.0, 0.0, 0.15, 0.35])
    # Replay: cells of the robots the shipped network was trained on, mixed into every epoch.
    replay_robots: List[str] = field(default_factory=lambda: ["ur10", "ur5", "panda"])
    replay_scenes: int = 6
    replay_augmentations: int = 2
    replay_surface_fraction: float = 0.3
    replay_angular_step_deg: float = 0.3   # the demo cells' scanner (as the shipped network's training)
    lr: float = 3e-5
    lr_decay: float = 0.9
    max_epochs: int = 12
    seed: int = 0
    work_dir: str = non_key(ADAPTED_STORE)  # cells, samples and the resumable training, per model
    workers: int = non_key(2)
    progress: bool = non_key(True)


def _check(config: AdaptConfig) -> Path:
    if not config.model:
        raise ValueError("adapt: input.model is not set; give the robot's model file: "
                         "python -m mrg_pipeline +experiment=adapt input.model=robot.stl (or robot.urdf)")
    model = Path(config.model)
    if not model.is_file():
        raise ValueError(f"adapt: input.model '{config.model}' is not a file; give the robot's mesh or URDF")
    if config.budget_minutes <= 0:
        raise ValueError(f"adapt.budget_minutes must be > 0, got {config.budget_minutes}")
    for name in ("train_scenes", "val_scenes", "augmentations", "max_epochs"):
        if getattr(config, name) < 1:
            raise ValueError(f"adapt.{name} must be >= 1, got {getattr(config, name)}")
    if config.replay_scenes < 0 or config.replay_augmentations < 1:
        raise ValueError(f"adapt.replay_scenes must be >= 0 and adapt.replay_augmentations >= 1, got "
                         f"{config.replay_scenes} and {config.replay_augmentations}")
    if not (config.lr > 0 and 0 < config.lr_decay <= 1):
        raise ValueError(f"adapt.lr must be > 0 and adapt.lr_decay in (0, 1], got {config.lr}, {config.lr_decay}")
    return model


def cpu_seconds() -> float:
    """CPU seconds of this process and of every process it started (the dataset's workers), alive or
    finished: what the run costs whatever else the machine runs."""
    import psutil

    own = psutil.Process()
    total = sum(own.cpu_times()[:4])             # user, system, and the finished children's
    for child in own.children(recursive=True):
        try:
            times = child.cpu_times()
            total += times.user + times.system
        except psutil.Error:                      # ended meanwhile: counted in the children's times
            pass
    return float(total)


class _Clock:
    """CPU seconds spent on one adaptation (``cpu_seconds``), kept in ``state.json`` so a resumed
    run goes on with what is left. CPU time, not wall time: on a machine shared with other jobs the
    adaptation gets the same computation, it only takes longer."""

    def __init__(self, path: Path, budget_s: float) -> None:
        self.path, self.budget_s = path, budget_s
        self.state = json.loads(path.read_text()) if path.is_file() else {"seconds": 0.0}
        self.state.setdefault("wall_seconds", 0.0)
        self._since, self._wall = cpu_seconds(), time.monotonic()

    def spent(self) -> float:
        return self.state["seconds"] + cpu_seconds() - self._since

    def left(self) -> float:
        return self.budget_s - self.spent()

    def save(self, **values: Any) -> None:
        wall = self.state["wall_seconds"] + time.monotonic() - self._wall
        self.state.update(values, seconds=self.spent(), wall_seconds=wall)
        self._since, self._wall = cpu_seconds(), time.monotonic()
        write_bytes_atomic(self.path, json.dumps(self.state, indent=2).encode())


def _synth_model(config: AdaptConfig, model: Path, work: Path) -> tuple[str, bool]:
    """(the robot as the cell generator reads it, whether it is articulated): a URDF as it is, a
    mesh in metres as it is, anything else (millimetres, a point format) as an STL in metres."""
    suffix = model.suffix.lower()
    if suffix == ".urdf":
        return str(model.resolve()), True
    if suffix in _SYNTH_SUFFIXES and suffix != ".ply" and config.model_units == "m":
        return str(model.resolve()), False
    import trimesh

    from plugins.io.readers import UNIT_SCALE, read_model

    raw = read_model(str(model), config.urdf)
    if len(raw.faces) == 0:
        raise ValueError(f"adapt: input.model '{model}' has no faces; the cells are ray-cast, so give a mesh")
    out = work / "model_m.stl"
    if not out.is_file():
        mesh = trimesh.Trimesh(np.asarray(raw.vertices) * UNIT_SCALE[config.model_units], raw.faces, process=False)
        temporary = out.with_suffix(".tmp.stl")
        mesh.export(temporary)
        os.replace(temporary, out)
    return str(out), False


def _model_config(init_weights: str):
    import torch

    from plugins.mrg.model import checkpoint_config

    return checkpoint_config(torch.load(init_weights, map_location="cpu", weights_only=False), init_weights,
                             "adapt.init_weights")


def _sample_configs(config: AdaptConfig, root: Path, model_cfg, data_dir: Path, radius: float):
    """TrainConfigs of the target's training crops, its whole validation cells, and the replay cells."""
    from plugins.mrg.config import TrainConfig

    base = TrainConfig(model=model_cfg, data_dir=str(data_dir), seed=config.seed, workers=config.workers,
                       progress=config.progress)
    target = replace(base, source="dataset", dataset_root=str(root), scenes=config.train_scenes,
                     augmentations=config.augmentations, val_scenes=config.val_scenes,
                     crop_radius=max(3.0, 3.0 * radius))
    whole = replace(target, crop_radius=0.0)
    replay = replace(base, source="demo", robots=list(config.replay_robots), scenes=config.replay_scenes,
                     augmentations=config.replay_augmentations, surface_fraction=config.replay_surface_fraction,
                     demo_angular_step_deg=config.replay_angular_step_deg, val_scenes=0)
    return target, whole, replay


def _mix(target: list[Path], replay: list[Path]) -> list[Path]:
    """One list, replay samples spread evenly among the target's (the norms' statistics are measured
    over the first samples of the list)."""
    if not replay:
        return list(target)
    order = sorted([(i / len(target), 0, p) for i, p in enumerate(target)] +
                   [((i + 0.5) / len(replay), 1, p) for i, p in enumerate(replay)], key=lambda x: (x[0], x[1]))
    return [p for _, _, p in order]


def _validate(weights_file: str, samples: list[Path], train_cfg) -> dict:
    import torch

    from plugins.mrg.model import MRGNet, load_weights
    from plugins.mrg.train import evaluate_samples

    state = torch.load(weights_file, map_location="cpu", weights_only=False)
    net = MRGNet(train_cfg.model)
    load_weights(net, state, weights_file, "adapt")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return evaluate_samples(net, samples, train_cfg, torch.device("cpu"))
    finally:
        torch.set_num_threads(threads)


def _better(row: dict, best: dict | None) -> bool:
    """Validation recall first; the coarse inlier ratio breaks ties (rounded: noise is no gain)."""
    if best is None:
        return True
    mine = (round(row["recall"], 3), round(row["coarse_inlier_ratio"], 3))
    theirs = (round(best["recall"], 3), round(best["coarse_inlier_ratio"], 3))
    return mine > theirs


def adapt(config: AdaptConfig) -> dict:
    """Run (or resume) one adaptation; returns the report dict (``weights`` is the chosen file)."""
    from plugins.mrg.train import prepare_samples, train

    model = _check(config)
    model_hash = file_content_hash(model)
    recipe = {k: v for k, v in dataclasses.asdict(config).items() if k not in ("work_dir", "workers", "progress",
                                                                                "model")}
    recipe["init_weights"] = file_content_hash(config.init_weights)
    recipe_key = hashlib.sha256(json.dumps(recipe, sort_keys=True, default=str).encode()).hexdigest()[:12]
    work = Path(config.work_dir) / model_hash / f"work-{recipe_key}"
    work.mkdir(parents=True, exist_ok=True)
    clock = _Clock(work / "state.json", 60.0 * config.budget_minutes)
    log.info("adapt: %s (sha256 %s...), work dir %s, %.1f of %.1f CPU min left", model, model_hash[:12], work,
             clock.left() / 60, config.budget_minutes)

    # 1. cells of the robot (train + val) and samples of them and of the replay robots
    from plugins.dataset.synthetic.generate import generate_dataset
    from plugins.synth.robots import load_robot

    robot, articulated = _synth_model(config, model, work)
    total = config.train_scenes + config.val_scenes
    cells = replace(config.cells, robot=robot, robots=[robot], n_scenes=total,
                    train_fraction=config.train_scenes / total, val_fraction=config.val_scenes / total,
                    test_fraction=0.0, splits=["train", "val"], workers=config.workers, progress=config.progress,
                    joint_spreads=list(config.joint_spreads) if articulated else [])
    root = generate_dataset(cells, cache_dir=work)
    vertices = np.asarray(load_robot(robot)[0])
    radius = float(np.linalg.norm(vertices[:, :2], axis=1).max())
    model_cfg = _model_config(config.init_weights)
    target_cfg, whole_cfg, replay_cfg = _sample_configs(config, root, model_cfg, work / "samples", radius)
    target = prepare_samples(target_cfg, "train")
    val = prepare_samples(whole_cfg, "val")
    replay = prepare_samples(replace(replay_cfg, data_dir=str(Path(config.work_dir) / "replay_samples")), "train") \
        if config.replay_scenes else []
    samples = _mix(target, replay)
    clock.save(phase="samples", samples=len(samples), validation_cells=len(val))

    # 2. epochs: fine-tune one epoch, validate, keep every epoch's weights; epoch 0 is the start
    train_cfg = replace(target_cfg, out_dir=str(work / "train"), init_weights=config.init_weights, lr=config.lr,
                        lr_decay=config.lr_decay, val_scenes=0, checkpoint_every=25, threads=1)
    history_path = work / "validation.json"
    history = json.loads(history_path.read_text()) if history_path.is_file() else []
    if not history:
        tick = cpu_seconds()
        history.append({"epoch": 0, "weights": config.init_weights,
                        **_validate(config.init_weights, val, train_cfg), "seconds": 0.0})
        history[0]["validation_seconds"] = round(cpu_seconds() - tick, 1)
        write_bytes_atomic(history_path, json.dumps(history, indent=2).encode())
        clock.save(phase="epoch 0")
    log.info("adapt: epoch 0 (the starting network): validation recall %.3f", history[0]["recall"])
    while len(history) <= config.max_epochs:
        epoch = len(history)
        durations = [row["seconds"] + row["validation_seconds"] for row in history[1:]]
        expected = max(durations) if durations else 0.0
        if clock.left() < expected:
            log.info("adapt: %.1f CPU min left, an epoch takes %.1f: stopping after epoch %d", clock.left() / 60,
                     expected / 60, epoch - 1)
            break
        tick = cpu_seconds()
        train(replace(train_cfg, epochs=epoch), samples=samples)
        seconds = cpu_seconds() - tick
        kept = work / f"epoch_{epoch:02d}.pt"
        shutil.copyfile(work / "train" / "model.pt", kept)
        tick = cpu_seconds()
        row = {"epoch": epoch, "weights": str(kept), **_validate(str(kept), val, train_cfg),
               "seconds": round(seconds, 1), "validation_seconds": round(cpu_seconds() - tick, 1)}
        history.append(row)
        write_bytes_atomic(history_path, json.dumps(history, indent=2).encode())
        clock.save(phase=f"epoch {epoch}")
        log.info("adapt: epoch %d: validation recall %.3f, coarse inlier ratio %.3f (%.0f s)", epoch, row["recall"],
                 row["coarse_inlier_ratio"], seconds)
        if clock.left() <= 0:
            break
    best = None
    for row in history:
        if _better(row, best):
            best = row
    report = {"model": str(model), "model_sha256": model_hash, "work_dir": str(work),
              "chosen_epoch": best["epoch"], "weights": best["weights"],
              "kept_starting_network": best["epoch"] == 0, "cpu_minutes": round(clock.spent() / 60, 1),
              "wall_minutes": round(clock.state["wall_seconds"] / 60, 1),
              "budget_minutes": config.budget_minutes, "training_samples": len(target),
              "replay_samples": len(replay), "validation_cells": len(val), "articulated": articulated,
              "validation": [{k: row[k] for k in ("epoch", "recall", "coarse_inlier_ratio", "mask_precision",
                                                  "mask_recall", "seconds")} for row in history]}
    clock.save(phase="done", chosen_epoch=best["epoch"])
    return report


def _markdown(report: dict) -> str:
    lines = [f"# Adapted network for `{report['model']}`", "",
             f"sha256 of the model file: `{report['model_sha256']}`; {report['cpu_minutes']} CPU min of "
             f"{report['budget_minutes']} ({report['wall_minutes']} min wall); {report['training_samples']} "
             f"training crops of the robot, {report['replay_samples']} of the shipped network's robots, "
             f"{report['validation_cells']} validation cells.",
             "", "| epoch | val recall | coarse inlier ratio | mask precision | mask recall | train CPU s |",
             "|---|---|---|---|---|---|"]
    for row in report["validation"]:
        mark = " **(chosen)**" if row["epoch"] == report["chosen_epoch"] else ""
        lines.append(f"| {row['epoch']}{mark} | {row['recall']:.3f} | {row['coarse_inlier_ratio']:.3f} | "
                     f"{row['mask_precision']:.3f} | {row['mask_recall']:.3f} | {row['seconds']:.0f} |")
    if report["kept_starting_network"]:
        lines += ["", "No epoch validated better than the starting network: it is kept."]
    return "\n".join(lines) + "\n"


@stage(
    "adapt_mrg",
    version="1",
    inputs={},
    outputs={"weights": NetworkWeights, "report": FileBundle},
    config=AdaptConfig,
    source_files=("model", "init_weights"),
)
def adapt_mrg(config: AdaptConfig) -> dict:
    """weights: the shipped network fine-tuned on synthetic cells of ``model`` (the epoch that
    validated best, possibly the shipped one); report: adapt.json and adapt.md."""
    report = adapt(config)
    weights = weights_from_checkpoint(report["weights"], "adapt_mrg")
    weights.metadata.update({"source": f"adapted to {Path(report['model']).name}",
                             "model_sha256": report["model_sha256"], "epoch": report["chosen_epoch"]})
    files = {"adapt.json": json.dumps(report, indent=2).encode(), "adapt.md": _markdown(report).encode()}
    return {"weights": weights, "report": FileBundle(files)}


@dataclass
class StoreAdaptedConfig:
    model: Optional[str] = None              # the model file whose content hash names the stored network
    store_dir: str = non_key(ADAPTED_STORE)
    stored: str = resolved_key("", _store_state)


@stage(
    "store_adapted",
    version="1",
    inputs={"weights": NetworkWeights},
    outputs={"stored": FileBundle},
    config=StoreAdaptedConfig,
    source_files=("model",),
)
def store_adapted(config: StoreAdaptedConfig, weights: NetworkWeights) -> dict:
    """Write ``weights`` as ``<store_dir>/<sha256 of model>/model.pt`` (atomically), where a later
    run of that model finds them; stored: adapted.json naming the file."""
    import io

    import torch

    if not config.model:
        raise ValueError("store_adapted: model is not set (input.model)")
    path = adapted_path(config.model, config.store_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"model": {name: torch.from_numpy(np.array(value)) for name, value in weights.tensors.items()},
             "config": dict(weights.config), "step": int(weights.metadata.get("step", 0)),
             "adapted": {k: v for k, v in weights.metadata.items() if isinstance(v, (str, int, float))}}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_bytes_atomic(path, buffer.getvalue())
    print(f"adapted network stored as {path}: runs of {config.model} (the same content) from this directory use it")
    record = {"model": config.model, "model_sha256": path.parent.name, "checkpoint": str(path)}
    return {"stored": FileBundle({"adapted.json": json.dumps(record, indent=2).encode()})}

