"""One-call synthetic demo: a scanned robot cell with ground truth."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .cell import CellConfig, build_cell
from .robots import is_builtin, load_robot
from .scanner import ScannerConfig, scan_cell

__all__ = ["DemoConfig", "DemoScene", "make_demo_scene"]

_DISTRACTOR_POOL = ("ur5", "ur10", "panda", "xarm7")


@dataclass
class DemoConfig:
    """Demo scene parameters (a Hydra / OmegaConf structured config).

    Attributes:
        robot: builtin robot name (``ur10``, ``ur5``, ``xarm7``, ``panda``,
            ``kuka_iiwa``) or a URDF / mesh path.
        n_instances: target robot instances; overrides ``cell.n_instances``.
        seed: the whole scene is a pure function of the config and this seed.
        distractors: builtin names (or URDF paths) the distractor robots are
            drawn from; empty means ur5/ur10/panda/xarm7 without the target
            models. None of them may be a target model.
        n_distractors: overrides ``cell.n_distractors``.
        extra_robots: further target models (builtin names or URDF / mesh
            paths, as ``robot``), placed like ``robot``; their instances follow
            the main robot's in the labels and ``gt_poses``. Names (builtin
            name or file stem) must differ from each other and from ``robot``.
        n_extra_instances: instances of each extra robot.
        cell, scanner: the sub-configurations.
    """

    robot: str = "ur10"
    n_instances: int = 4
    seed: int = 0
    distractors: list[str] = field(default_factory=list)
    n_distractors: int = 1
    extra_robots: list[str] = field(default_factory=list)
    n_extra_instances: int = 2
    cell: CellConfig = field(default_factory=CellConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    # Posed arms: each instance of ``robot`` in its own joint configuration, drawn uniformly
    # within +-joint_spread_rad of the home pose (wrist joints x wrist_spread_factor), inside
    # the URDF's limits, above the base plane (plugins.synth.articulation). 0: every instance
    # at the home pose, as the model (the scene of a config without this field).
    joint_spread_rad: float = 0.0
    wrist_spread_factor: float = 2.0
    # A cell whose target robots do not fit is built again on a floor grown with the robots
    # (cell.floor_robot_area_factor = 4) instead of failing; scenes that fit are unchanged. The
    # dataset generator turns it off: it grows floors its own way (floor_growth).
    grow_floor_to_fit: bool = True


@dataclass
class DemoScene:
    """A synthetic scan and its ground truth.

    Attributes:
        scene_points: (N,3) float32, metres, world frame.
        scene_labels: (N,) int32: j >= 0 target instance j, -1 background and
            outliers, -2 distractor robots.
        model_vertices: (V,3) float64, metres, main target robot model frame.
        model_faces: (F,3) int64.
        gt_poses: (J,4,4) float64 model -> world (x_world = R x_model + t) of
            the model named ``gt_model_names[j]``.
        visible_fraction: (J,) float64, see ``ScanResult.visible_fraction``.
        robot_name: name of the main target robot.
        stations: (S,3) float64, metres, scanner origins (world frame); lets
            a consumer orient normals towards the sensor as with real scans.
        station_index: (N,) int16, station that measured each point.
        gt_model_names: J names, the model of each target instance:
            ``robot_name`` for the main robot's instances (first), then the
            name of each extra robot for its instances, in ``extra_robots`` order.
        extra_models: ``(name, vertices (V,3) float64, faces (F,3) int64)`` of
            each extra robot, model frame, in ``extra_robots`` order.
    """

    scene_points: np.ndarray
    scene_labels: np.ndarray
    model_vertices: np.ndarray
    model_faces: np.ndarray
    gt_poses: np.ndarray
    visible_fraction: np.ndarray
    robot_name: str
    stations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    station_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    gt_model_names: list[str] = field(default_factory=list)
    extra_models: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)
    # Posed arms: (J, A) float64 each instance's actuated joints (rad, m), columns joint_names;
    # (J, 0) when the instances are rigid copies of the model.
    gt_joints: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    joint_names: list[str] = field(default_factory=list)
    floor_m: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (2,) floor sides as built


def _as_dataclass(cls, value):
    """Accept the dataclass itself or a mapping (e.g. an OmegaConf DictConfig node)."""
    if isinstance(value, cls):
        return value
    return cls(**{k: value[k] for k in value.keys()})


def robot_name(spec: str) -> str:
    """Display name of a robot given as ``DemoConfig.robot``: the builtin name or the file stem."""
    return spec if is_builtin(spec) else Path(spec).stem.removesuffix(".urdf")


def _model_key(spec: str) -> str:
    """Identity of a robot model: the builtin or catalogue name, or the resolved file path."""
    return spec if is_builtin(spec) else str(Path(spec).expanduser().resolve())


def make_demo_scene(cfg: DemoConfig) -> DemoScene:
    """Build a cell around ``cfg.robot``, scan it, and return the merged cloud with ground truth.

    Deterministic: equal configs give bit-identical arrays.

    Raises:
        ValueError: unknown robot, repeated target robot names, a distractor
            that is a target model, or a layout that does not fit.
    """
    name = robot_name(cfg.robot)
    extra_specs = list(cfg.extra_robots)
    extra_names = [robot_name(r) for r in extra_specs]
    target_names = [name, *extra_names]
    for k, n in enumerate(extra_names):
        if n in target_names[: k + 1]:
            what = "the main robot" if n == name else "an earlier extra robot"
            raise ValueError(
                f"extra robot {extra_specs[k]!r} (name {n!r}) repeats {what}; "
                "target robot names must be unique"
            )
    target_keys = {_model_key(r) for r in [cfg.robot, *extra_specs]}
    bad = [d for d in cfg.distractors if _model_key(d) in target_keys]
    if bad:
        raise ValueError(f"distractors {bad} are target models {target_names}; a distractor must not be one")
    rng = np.random.default_rng(cfg.seed)
    posed = cfg.joint_spread_rad > 0
    if posed:
        from .articulation import arm_model
        from .robots import RobotSpec, builtin_spec

        if not (is_builtin(cfg.robot) or cfg.robot.endswith((".urdf", ".xacro"))):
            raise ValueError(f"joint_spread_rad={cfg.joint_spread_rad} needs a robot with joints (a builtin or "
                             f"catalogue name, or a URDF), not {cfg.robot!r}")
        spec = builtin_spec(cfg.robot) if is_builtin(cfg.robot) else RobotSpec(
            name, str(Path(cfg.robot).expanduser().resolve()))
        arm = arm_model(spec)
        # a stream of its own: the layout draws stay those of the unposed scene
        pose_rng = np.random.default_rng([cfg.seed, 0x90_5E])
        joints = np.array([arm.sample_configuration(pose_rng, cfg.joint_spread_rad, cfg.wrist_spread_factor)
                           for _ in range(cfg.n_instances)]).reshape(cfg.n_instances, len(arm.joint_names))
        target = arm.mesh(arm.home)
        posed_meshes = [arm.mesh(q) for q in joints]
    else:
        target = load_robot(cfg.robot)
    extras = [load_robot(r) for r in extra_specs]
    distractors = []
    if cfg.n_distractors > 0:
        # A fixed pool (not "whatever is installed") keeps a seed's scene the
        # same on machines with and without the optional pybullet models.
        pool = list(cfg.distractors) or [n for n in _DISTRACTOR_POOL if n not in target_keys]
        if not pool:
            raise ValueError(
                f"no distractor models left: the default pool {list(_DISTRACTOR_POOL)} are all "
                f"targets {target_names}; set distractors or n_distractors=0"
            )
        # only the drawn models are loaded: URDF parsing dominates small demos
        distractors = [load_robot(pool[i]) for i in rng.integers(len(pool), size=cfg.n_distractors)]
    cell_cfg = replace(
        _as_dataclass(CellConfig, cfg.cell), n_instances=cfg.n_instances, n_distractors=cfg.n_distractors
    )
    try:
        if posed:  # every instance its own model: the posed mesh is the surface the scanner sees
            layout = build_cell(replace(cell_cfg, n_instances=0), target, distractors, rng,
                                extra_targets=posed_meshes + extras,
                                extra_counts=[1] * len(posed_meshes) + [cfg.n_extra_instances] * len(extras))
            model_names = [name] * (1 + len(posed_meshes)) + extra_names
        else:
            layout = build_cell(cell_cfg, target, distractors, rng, extra_targets=extras,
                                extra_counts=[cfg.n_extra_instances] * len(extras))
            model_names = target_names
    except ValueError as error:
        if not (cfg.grow_floor_to_fit and cell_cfg.floor_robot_area_factor == 0 and "could not place" in str(error)):
            raise
        return make_demo_scene(replace(cfg, cell=replace(cell_cfg, floor_robot_area_factor=4.0)))
    scan = scan_cell(layout, _as_dataclass(ScannerConfig, cfg.scanner), rng)
    return DemoScene(
        scene_points=scan.points,
        scene_labels=scan.labels,
        model_vertices=np.array(layout.model_vertices, np.float64),
        model_faces=np.array(layout.model_faces, np.int64),
        gt_poses=layout.instance_poses,
        visible_fraction=scan.visible_fraction,
        robot_name=name,
        stations=scan.stations,
        station_index=scan.station_index,
        gt_model_names=[model_names[m] for m in layout.instance_models],
        extra_models=[(n, np.array(v, np.float64), np.array(f, np.int64)) for n, (v, f) in zip(extra_names, extras)],
        gt_joints=joints if posed else np.zeros((len(layout.instance_poses), 0)),
        joint_names=list(arm.joint_names) if posed else [],
        floor_m=np.asarray(layout.floor_xy_m, np.float64),
    )
