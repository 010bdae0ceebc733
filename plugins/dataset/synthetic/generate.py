"""Generate a split of synthetic robot-cell scans with difficulty tiers, cached by content.

Every scene is a pure function of ``(DatasetConfig key fields, split, index)``: its tier is
``tier_cycle[index % len(tier_cycle)]`` and its seed is a hash of ``(seed, split, index, tier)``.
So the scenes do not depend on how many are generated: growing ``n_scenes`` (or generating the
test split first and the training split later) adds files to the same root and reuses the old ones.

The root is ``<cache dir>/dataset/<key>/`` where ``key`` is the engine's ``stage_key`` over the
result-affecting config, the format version and the code hash of this module and what it imports
(``plugins.synth`` included): a config or code change generates a new root, re-running reuses the
old one.
A killed generation resumes (scene files are written atomically and carry their own index record).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from mrg_pipeline.artefacts import GroundTruth, PointCloud, TriangleMesh
from mrg_pipeline.cache import file_content_hash, stage_key
from mrg_pipeline.codecs import CorruptEntryError, read_metadata
from mrg_pipeline.registry import module_code_hash
from plugins.synth.cell import CellConfig
from plugins.synth.demo import DemoConfig, make_demo_scene
from plugins.synth.scanner import ScannerConfig

from .format import (
    FORMAT_NAME, FORMAT_VERSION, SPLITS, read_index, root_lock, scene_file_complete, scene_id, scene_path,
    write_index, write_scene_file,
)

log = logging.getLogger(__name__)

# CellConfig counts that a tier's clutter_scale multiplies.
CLUTTER_FIELDS = ("n_welding_tables", "n_fixtures", "n_car_bodies", "n_cabinets", "n_cable_trays", "n_pallets")


@dataclass
class TierConfig:
    """One difficulty tier; each scene draws its counts uniformly from the inclusive ranges."""

    min_instances: int = 1
    max_instances: int = 3
    min_distractors: int = 0      # other robot models, labelled -2, never counted
    max_distractors: int = 0
    min_stations: int = 5         # scanner stations (fewer: more occlusion, sparser far side)
    max_stations: int = 6
    # Multiplies the CellConfig clutter counts (tables, fixtures, car bodies, cabinets, trays,
    # pallets); each count is then drawn in [0.5, 1.5] x that.
    clutter_scale: float = 0.5
    pedestal_probability: float = 0.2
    # Welding screens next to the robots (cell.n_screens = round(this x instances)): heavy occlusion.
    screens_per_robot: float = 0.0
    # Screens between robots and stations (scanner.view_screen_probability); 0 keeps the scanner's.
    view_screen_probability: float = 0.0


@dataclass
class ScannerVariation:
    """Per-scene scanner settings, drawn from the scene's seed (uniform in [low, high], or one of
    ``export_voxel_m``'s values). An empty list keeps the base ``scanner``'s value; all empty
    draws nothing, so scenes stay those of a config without this field."""

    angular_step_deg: List[float] = field(default_factory=list)        # [low, high]
    range_noise_sigma_m: List[float] = field(default_factory=list)     # [low, high]
    registration_sigma_m: List[float] = field(default_factory=list)    # [low, high] per-station pose error
    registration_sigma_deg: List[float] = field(default_factory=list)  # [low, high]
    mixed_pixel_probability: List[float] = field(default_factory=list)  # [low, high]
    export_voxel_m: List[float] = field(default_factory=list)          # choices: 0 raw, 0.01 a 1 cm export
    stations: List[int] = field(default_factory=list)                  # [low, high], replaces the tier's


def _default_tiers() -> dict[str, TierConfig]:
    return {
        "easy": TierConfig(1, 3, 0, 0, 5, 6, 0.5, 0.2),
        "medium": TierConfig(4, 7, 1, 2, 3, 4, 1.0, 0.4),
        "hard": TierConfig(8, 12, 2, 4, 2, 3, 1.6, 0.5),
    }


def _dataset_scanner() -> ScannerConfig:
    # 0.25 deg (4.4 mm/m, ~1.7 cm point spacing on a robot 4 m away) instead of the demo's
    # 0.15 deg: 2.8x fewer rays and points per station, still finer than the pipeline's 4 cm
    # coarse voxels and close to its 1 cm fine ones; ~1 M points and a few seconds per scene.
    return ScannerConfig(angular_step_deg=0.25, visibility_samples=10000)


@dataclass
class DatasetConfig:
    """What to generate. Fields up to ``floor_growth_attempts`` define the scenes (the dataset
    key); the rest only say how many to materialise and how (not in the key)."""

    seed: int = 0
    robot: str = "ur10"                                         # builtin name or URDF path
    distractors: List[str] = field(default_factory=list)        # empty: ur5/ur10/panda/xarm7 minus the robot
    tiers: Dict[str, TierConfig] = field(default_factory=_default_tiers)
    # Tier of scene `index` is tier_cycle[index % len]: every split and every prefix of a split
    # is stratified; repeat a name to weight it (e.g. [easy, medium, hard, hard]).
    tier_cycle: List[str] = field(default_factory=lambda: ["easy", "medium", "hard"])
    cell: CellConfig = field(default_factory=CellConfig)        # base layout; tiers override counts
    scanner: ScannerConfig = field(default_factory=_dataset_scanner)  # base survey; tiers set n_stations
    # A layout that does not fit (many instances, heavy clutter) is retried on a floor this much
    # larger per side, at most this many times, before the scene fails.
    floor_growth: float = 1.25
    floor_growth_attempts: int = 3
    # Several target robots: each scene's robot is drawn from this list (builtin, catalogue or
    # URDF names; plugins/dataset/SPLITS.md names the family splits). Empty: every scene `robot`.
    robots: List[str] = field(default_factory=list)
    # Posed arms (plugins.synth.demo.DemoConfig.joint_spread_rad): 0 rigid copies of the model.
    joint_spread_rad: float = 0.0
    wrist_spread_factor: float = 2.0
    # Each scene's spread drawn from these (rad; e.g. [0, 0.15, 0.35, 0.8]); empty: joint_spread_rad.
    joint_spreads: List[float] = field(default_factory=list)
    scanner_variation: ScannerVariation = field(default_factory=ScannerVariation)
    # --- not in the key ---
    n_scenes: int = 100                 # total over train/val/test, split by the fractions below
    train_fraction: float = 0.7         # the paper's 70/10/20 (Section 4.1)
    val_fraction: float = 0.1
    test_fraction: float = 0.2
    splits: List[str] = field(default_factory=lambda: list(SPLITS))  # which splits to materialise now
    workers: int = 2                    # processes (joblib); 1 generates in this process
    progress: bool = True


NOT_IN_KEY = ("n_scenes", "train_fraction", "val_fraction", "test_fraction", "splits", "workers", "progress")


@dataclass(frozen=True)
class ScenePlan:
    split: str
    index: int
    scene_id: str
    tier: str
    seed: int


def as_dataset_config(value: Any = None) -> DatasetConfig:
    """A DatasetConfig from a DatasetConfig, a dict or an OmegaConf node (validated by OmegaConf:
    an unknown or mistyped field fails here with its name)."""
    if isinstance(value, DatasetConfig):
        return value
    base = OmegaConf.structured(DatasetConfig)
    if value is None:
        return OmegaConf.to_object(base)
    given = value if isinstance(value, DictConfig) else OmegaConf.create(value)
    return OmegaConf.to_object(OmegaConf.merge(base, given))


def _check(cfg: DatasetConfig) -> None:
    problems = []
    if not cfg.tier_cycle:
        problems.append("tier_cycle is empty; list tier names, e.g. [easy, medium, hard]")
    for name in cfg.tier_cycle:
        if name not in cfg.tiers:
            problems.append(f"tier_cycle names tier '{name}', which is not in tiers ({', '.join(cfg.tiers)})")
    for name, tier in cfg.tiers.items():
        for what in ("instances", "distractors", "stations"):
            low, high = getattr(tier, f"min_{what}"), getattr(tier, f"max_{what}")
            floor = 1 if what != "distractors" else 0
            if not floor <= low <= high:
                problems.append(f"tiers.{name}: need {floor} <= min_{what} ({low}) <= max_{what} ({high})")
        if tier.clutter_scale < 0:
            problems.append(f"tiers.{name}.clutter_scale must be >= 0, got {tier.clutter_scale}")
    for split in cfg.splits:
        if split not in SPLITS:
            problems.append(f"splits names '{split}'; splits are {', '.join(SPLITS)}")
    fractions = (cfg.train_fraction, cfg.val_fraction, cfg.test_fraction)
    if min(fractions) < 0 or sum(fractions) <= 0:
        problems.append(f"train/val/test fractions must be >= 0 with a positive sum, got {fractions}")
    if cfg.floor_growth < 1 or cfg.floor_growth_attempts < 0:
        problems.append(f"floor_growth must be >= 1 and floor_growth_attempts >= 0, got {cfg.floor_growth} "
                        f"and {cfg.floor_growth_attempts}")
    if cfg.n_scenes < 0:
        problems.append(f"n_scenes must be >= 0, got {cfg.n_scenes}")
    from plugins.synth.robots import is_builtin

    for name in [*cfg.robots, *cfg.distractors]:
        if not is_builtin(name) and not Path(name).expanduser().is_file():
            problems.append(f"robot '{name}' is neither a builtin or catalogue arm (python -m plugins.synth.catalogue "
                            "lists them) nor an existing URDF / mesh file")
    if cfg.joint_spread_rad < 0 or cfg.wrist_spread_factor < 0 or any(x < 0 for x in cfg.joint_spreads):
        problems.append(f"joint_spread_rad and wrist_spread_factor must be >= 0, got {cfg.joint_spread_rad} and "
                        f"{cfg.wrist_spread_factor}")
    variation = cfg.scanner_variation
    for name in ("angular_step_deg", "range_noise_sigma_m", "registration_sigma_m", "registration_sigma_deg",
                 "mixed_pixel_probability", "stations"):
        bounds = getattr(variation, name)
        if bounds and (len(bounds) != 2 or bounds[0] > bounds[1] or bounds[0] < 0):
            problems.append(f"scanner_variation.{name} must be [low, high] with 0 <= low <= high, got {list(bounds)}")
    if variation.stations and variation.stations[0] < 1:
        problems.append(f"scanner_variation.stations must start at >= 1, got {list(variation.stations)}")
    if problems:
        raise ValueError("dataset config: " + "; ".join(problems))


def split_sizes(cfg: DatasetConfig) -> dict[str, int]:
    """Scenes per split: n_scenes times the fractions, rounded by largest remainder (sums to n_scenes)."""
    fractions = np.array([cfg.train_fraction, cfg.val_fraction, cfg.test_fraction], dtype=np.float64)
    exact = cfg.n_scenes * fractions / fractions.sum()
    sizes = np.floor(exact).astype(int)
    # ties go to the earlier split, so 100 -> 70/10/20 exactly and the result is reproducible
    for i in np.argsort(-(exact - sizes), kind="stable")[: cfg.n_scenes - sizes.sum()]:
        sizes[i] += 1
    return dict(zip(SPLITS, sizes.tolist()))


def scene_seed(base_seed: int, split: str, index: int, tier: str) -> int:
    """48-bit seed (exact in JSON for any reader) from a hash, so neighbouring indices are unrelated."""
    digest = hashlib.sha256(f"{base_seed}|{split}|{index}|{tier}".encode()).digest()
    return int.from_bytes(digest[:6], "big")


def scene_plan(cfg: DatasetConfig, splits: list[str] | None = None) -> list[ScenePlan]:
    sizes = split_sizes(cfg)
    plans = []
    for split in splits if splits is not None else cfg.splits:
        for index in range(sizes[split]):
            tier = cfg.tier_cycle[index % len(cfg.tier_cycle)]
            plans.append(ScenePlan(split, index, scene_id(split, index), tier, scene_seed(cfg.seed, split, index, tier)))
    return plans


def key_config(cfg: DatasetConfig) -> dict:
    full = dataclasses.asdict(cfg)
    return {name: full[name] for name in full if name not in NOT_IN_KEY}


def dataset_key(cfg: DatasetConfig) -> str:
    """sha256 of what defines the scenes: the key config, the format version, the code hash of
    this module and what it imports (plugins.synth's scene synthesis, the format), and the
    content of user URDFs."""
    files = {}
    for path in [cfg.robot, *cfg.robots, *cfg.distractors]:
        if path.endswith(".urdf") or os.sep in path:
            files[path] = file_content_hash(path)  # meshes the URDF references are not hashed
    return stage_key("dataset", f"{FORMAT_NAME}/{FORMAT_VERSION}", module_code_hash(__name__), key_config(cfg), {},
                     files)


def dataset_root(cfg: DatasetConfig, cache_dir: str | os.PathLike) -> Path:
    return Path(cache_dir) / "dataset" / dataset_key(cfg)


# --- one scene --------------------------------------------------------------------------------

def _demo_config(cfg: DatasetConfig, plan: ScenePlan) -> DemoConfig:
    """The synth generator's config of one scene: the tier's counts drawn from the scene's seed."""
    tier = cfg.tiers[plan.tier]
    # An rng of its own (not the one make_demo_scene seeds from plan.seed), so drawing the
    # counts does not shift the layout's random stream.
    rng = np.random.default_rng([plan.seed, 0x7137])
    n_instances = int(rng.integers(tier.min_instances, tier.max_instances + 1))
    n_distractors = int(rng.integers(tier.min_distractors, tier.max_distractors + 1))
    n_stations = int(rng.integers(tier.min_stations, tier.max_stations + 1))
    clutter = {}
    for name in CLUTTER_FIELDS:
        mean = getattr(cfg.cell, name) * tier.clutter_scale
        clutter[name] = int(rng.integers(int(round(0.5 * mean)), int(round(1.5 * mean)) + 1))
    if tier.screens_per_robot > 0:
        clutter["n_screens"] = int(round(tier.screens_per_robot * n_instances))
    cell = replace(cfg.cell, n_instances=n_instances, n_distractors=n_distractors,
                   pedestal_probability=tier.pedestal_probability, **clutter)
    scanner = replace(cfg.scanner, **{"n_stations": n_stations, **_scanner_draw(cfg.scanner_variation, plan.seed)})
    if tier.view_screen_probability > 0:
        scanner = replace(scanner, view_screen_probability=tier.view_screen_probability)
    robot, spread = cfg.robot, cfg.joint_spread_rad
    if cfg.robots or cfg.joint_spreads:
        draw = np.random.default_rng([plan.seed, 0x20B0])
        if cfg.robots:
            robot = cfg.robots[int(draw.integers(len(cfg.robots)))]
        if cfg.joint_spreads:
            spread = float(cfg.joint_spreads[int(draw.integers(len(cfg.joint_spreads)))])
    return DemoConfig(
        robot=robot, n_instances=n_instances, seed=plan.seed, distractors=[d for d in cfg.distractors if d != robot],
        n_distractors=n_distractors, cell=cell, scanner=scanner,
        joint_spread_rad=spread, wrist_spread_factor=cfg.wrist_spread_factor, grow_floor_to_fit=False,
    )


def _scanner_draw(variation: ScannerVariation, seed: int) -> dict:
    """ScannerConfig overrides of one scene (see ScannerVariation), from a stream of their own."""
    rng = np.random.default_rng([seed, 0x5CA7])
    out: dict = {}
    for name in ("angular_step_deg", "range_noise_sigma_m", "registration_sigma_m", "registration_sigma_deg",
                 "mixed_pixel_probability"):
        bounds = getattr(variation, name)
        if bounds:
            out[name] = float(rng.uniform(bounds[0], bounds[-1]))
    if variation.export_voxel_m:
        out["export_voxel_m"] = float(variation.export_voxel_m[int(rng.integers(len(variation.export_voxel_m)))])
    if variation.stations:
        out["n_stations"] = int(rng.integers(variation.stations[0], variation.stations[-1] + 1))
    return out


def _does_not_fit(error: ValueError) -> bool:
    message = str(error)
    return "could not place" in message or "free spots" in message


def make_scene(cfg: DatasetConfig, plan: ScenePlan):
    """Generate one scene. Returns (artefacts for the scene file, its index record)."""
    demo = _demo_config(cfg, plan)
    last_error: ValueError | None = None
    for attempt in range(cfg.floor_growth_attempts + 1):
        grow = cfg.floor_growth ** attempt
        attempt_cfg = replace(demo, cell=replace(demo.cell, floor_x_m=demo.cell.floor_x_m * grow,
                                                 floor_y_m=demo.cell.floor_y_m * grow))
        try:
            scene = make_demo_scene(attempt_cfg)
            break
        except ValueError as error:
            if not _does_not_fit(error):
                raise ValueError(f"scene {plan.scene_id} (tier {plan.tier}): {error}") from error
            last_error = error
    else:
        raise ValueError(
            f"scene {plan.scene_id} (tier {plan.tier}) does not fit even on a floor grown "
            f"{cfg.floor_growth}^{cfg.floor_growth_attempts}: {last_error}; lower tiers.{plan.tier}.max_instances "
            f"or clutter_scale, or raise cell.floor_x_m / cell.floor_y_m / floor_growth_attempts")
    artefacts = {
        "scene": PointCloud(scene.scene_points, labels=scene.scene_labels),
        "model": TriangleMesh(scene.model_vertices, scene.model_faces, name=scene.robot_name),
        "ground_truth": GroundTruth(scene.gt_poses, scene.visible_fraction),
        "stations": PointCloud(scene.stations),
    }
    labels = scene.scene_labels
    record = {
        "scene_id": plan.scene_id,
        "split": plan.split,
        "index": plan.index,
        "tier": plan.tier,
        "seed": plan.seed,
        "file": f"{plan.split}/{plan.scene_id}.mcap",
        "n_instances": int(len(scene.gt_poses)),
        "n_distractors": int(attempt_cfg.n_distractors),
        "n_stations": int(len(scene.stations)),
        "n_points": int(len(labels)),
        "n_instance_points": int((labels >= 0).sum()),
        "visible_fraction": [round(float(v), 4) for v in scene.visible_fraction],
        "floor_m": [round(float(scene.floor_m[0]), 3), round(float(scene.floor_m[1]), 3)],
        "clutter": {name: getattr(attempt_cfg.cell, name) for name in CLUTTER_FIELDS},
        "robot": scene.robot_name,
    }
    if attempt_cfg.cell.n_screens:
        record["clutter"]["n_screens"] = attempt_cfg.cell.n_screens
    if cfg.robots:
        record["family"] = _family(scene.robot_name)
    if scene.joint_names:
        record["joint_spread_rad"] = attempt_cfg.joint_spread_rad
        record["joint_names"] = list(scene.joint_names)
        record["joints"] = [[round(float(x), 6) for x in row] for row in scene.gt_joints]
    if any(getattr(cfg.scanner_variation, f.name) for f in dataclasses.fields(ScannerVariation)):
        drawn = _scanner_draw(cfg.scanner_variation, plan.seed)
        record["scanner"] = {name: getattr(attempt_cfg.scanner, name) for name in drawn}
    record["mounts"] = mount_kinds(scene.gt_poses)
    record["point_spacing_m"] = instance_point_spacing(scene.scene_points, labels)
    return artefacts, record, attempt_cfg


def _family(robot: str) -> str:
    from plugins.synth.catalogue import CATALOGUE

    return CATALOGUE[robot].family if robot in CATALOGUE else robot


def mount_kinds(poses: np.ndarray) -> list[str]:
    """Per instance (J, 4, 4) model-to-world pose: ``floor`` (base on the floor), ``raised``
    (pedestal or rail), ``ceiling`` (base z axis down) or ``wall`` (base z axis horizontal)."""
    z_axis = poses[:, 2, 2]
    return ["ceiling" if z < -0.5 else "wall" if z < 0.5 else "raised" if t > 0.02 else "floor"
            for z, t in zip(z_axis, poses[:, 2, 3])]


def instance_point_spacing(points: np.ndarray, labels: np.ndarray) -> float | None:
    """Median distance (metres) from a target-instance point to its nearest neighbour on the same
    instance: the point spacing the scan has on the robots. None without instance points."""
    from scipy.spatial import cKDTree

    spacings = []
    for j in np.unique(labels[labels >= 0]):
        own = points[labels == j]
        if len(own) > 1:
            d, _ = cKDTree(own).query(own, k=2)
            spacings.append(d[:, 1])
    return round(float(np.median(np.concatenate(spacings))), 5) if spacings else None


def _generate_one(cfg: DatasetConfig, plan: ScenePlan, root: str, key: str) -> dict:
    """Worker: generate one scene and write its file; returns its index record."""
    tick = time.perf_counter()
    artefacts, record, demo = make_scene(cfg, plan)
    record["seconds"] = round(time.perf_counter() - tick, 3)
    # The record and the exact synth config travel in the file, so an index can be rebuilt from
    # the files alone (resume after a kill) and a scene can be regenerated by make_demo_scene.
    metadata = {"stage": "dataset_scene", "version": str(FORMAT_VERSION), "key": key,
                "config": dataclasses.asdict(demo), "record": record}
    write_scene_file(scene_path(root, plan.split, plan.scene_id), artefacts, metadata)
    return record


def _record_from_file(path: Path, key: str) -> dict | None:
    """The index record a complete scene file carries, or None (incomplete, corrupt, other key)."""
    if not scene_file_complete(path):
        return None
    try:
        metadata = read_metadata(path)
    except CorruptEntryError:
        return None
    return metadata.get("record") if metadata.get("key") == key else None


# --- a whole dataset --------------------------------------------------------------------------

def generate_dataset(cfg: Any = None, cache_dir: str | os.PathLike | None = None,
                     root: str | os.PathLike | None = None) -> Path:
    """Generate (or reuse) the scenes of ``cfg.splits`` and return the dataset root.

    cfg: DatasetConfig, dict or OmegaConf node. The root is ``<cache_dir>/dataset/<key>`` unless
    ``root`` is given. Scenes already in the root are reused; the others are generated with
    ``cfg.workers`` processes; ``index.json`` is rewritten last (atomically) with every scene
    the root holds.
    """
    cfg = as_dataset_config(cfg)
    _check(cfg)
    if root is None and cache_dir is None:
        raise ValueError("generate_dataset: give cache_dir (the root goes under <cache_dir>/dataset/<key>) or root")
    key = dataset_key(cfg)
    root = Path(root) if root is not None else Path(cache_dir) / "dataset" / key
    plans = scene_plan(cfg)
    with root_lock(root):
        records: dict[str, dict] = {}
        if (root / "index.json").is_file():
            index = read_index(root)
            if index.get("key") != key:
                raise ValueError(f"{root} holds dataset {index.get('key')}, not {key}; give another root "
                                 "(or none, to use the cache's keyed root)")
            records = {r["scene_id"]: r for r in index["scenes"]}
        todo = []
        for plan in plans:
            path = scene_path(root, plan.split, plan.scene_id)
            if plan.scene_id in records and scene_file_complete(path):
                continue
            found = _record_from_file(path, key)  # a killed run's finished scene
            if found is not None:
                records[plan.scene_id] = found
            else:
                todo.append(plan)
        if todo:
            log.info("generating %d scene(s) into %s", len(todo), root)
            for record in _run(cfg, todo, root, key):
                records[record["scene_id"]] = record
        write_index(root, _index(cfg, key, records))
    return root


def _run(cfg: DatasetConfig, todo: list[ScenePlan], root: Path, key: str):
    bar = tqdm(total=len(todo), desc="dataset", unit="scene", disable=not cfg.progress)
    try:
        if cfg.workers <= 1 or len(todo) == 1:
            for plan in todo:
                yield _generate_one(cfg, plan, str(root), key)
                bar.update(1)
            return
        from joblib import Parallel, delayed

        # Separate processes: ray casting and KD-trees hold the GIL for long stretches.
        parallel = Parallel(n_jobs=cfg.workers, return_as="generator_unordered")
        for record in parallel(delayed(_generate_one)(cfg, plan, str(root), key) for plan in todo):
            yield record
            bar.update(1)
    finally:
        bar.close()


def _index(cfg: DatasetConfig, key: str, records: dict[str, dict]) -> dict:
    order = {split: i for i, split in enumerate(SPLITS)}
    scenes = sorted(records.values(), key=lambda r: (order[r["split"]], r["index"]))
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "key": key,
        "config": key_config(cfg),
        "splits": {split: [r["scene_id"] for r in scenes if r["split"] == split] for split in SPLITS},
        "tiers": {tier: [r["scene_id"] for r in scenes if r["tier"] == tier] for tier in cfg.tiers},
        "scenes": scenes,
    }


def tiny_dataset_config(**overrides) -> DatasetConfig:
    """A dataset that generates in about a second per scene, for tests and smoke runs: a small
    cell, a 1-degree scanner, 1/2/3 instances in the easy/medium/hard tiers, only a test split
    (``n_scenes`` test scenes). Keyword arguments override DatasetConfig fields."""
    base = DatasetConfig(
        robot="ur5",
        distractors=["xarm7"],   # the lightest URDF to load
        tiers={
            "easy": TierConfig(1, 1, 0, 0, 2, 2, 0.3, 0.0),
            "medium": TierConfig(2, 2, 0, 0, 2, 2, 0.3, 0.0),
            "hard": TierConfig(3, 3, 1, 1, 1, 1, 0.5, 0.5),
        },
        cell=CellConfig(floor_x_m=8.0, floor_y_m=6.0, n_welding_tables=2, n_fixtures=1, n_car_bodies=0,
                        n_cabinets=1, n_cable_trays=1, n_pallets=1),
        scanner=ScannerConfig(angular_step_deg=1.0, visibility_samples=3000),
        n_scenes=3, train_fraction=0.0, val_fraction=0.0, test_fraction=1.0, splits=["test"],
        workers=1, progress=False,
    )
    return replace(base, **overrides)
