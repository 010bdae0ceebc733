"""One-call synthetic demo: a scanned robot cell with ground truth."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .cell import CellConfig, build_cell
from .robots import load_robot
from .scanner import ScannerConfig, scan_cell

__all__ = ["DemoConfig", "DemoScene", "make_demo_scene"]

_DISTRACTOR_POOL = ("ur5", "ur10", "panda", "xarm7")


@dataclass
class DemoConfig:
    """Demo scene parameters (a Hydra / OmegaConf structured config).

    Attributes:
        robot: builtin robot name (``ur10``, ``ur5``, ``xarm7``, ``panda``,
            ``kuka_iiwa``) or a URDF path.
        n_instances: target robot instances; overrides ``cell.n_instances``.
        seed: the whole scene is a pure function of the config and this seed.
        distractors: builtin names (or URDF paths) the distractor robots are
            drawn from; empty means ur5/ur10/panda/xarm7 without the target.
        n_distractors: overrides ``cell.n_distractors``.
        cell, scanner: the sub-configurations.
    """

    robot: str = "ur10"
    n_instances: int = 4
    seed: int = 0
    distractors: list[str] = field(default_factory=list)
    n_distractors: int = 1
    cell: CellConfig = field(default_factory=CellConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)


@dataclass
class DemoScene:
    """A synthetic scan and its ground truth.

    Attributes:
        scene_points: (N,3) float32, metres, world frame.
        scene_labels: (N,) int32: j >= 0 target instance j, -1 background and
            outliers, -2 distractor robots.
        model_vertices: (V,3) float64, metres, robot model frame.
        model_faces: (F,3) int64.
        gt_poses: (J,4,4) float64 model -> world (x_world = R x_model + t).
        visible_fraction: (J,) float64, see ``ScanResult.visible_fraction``.
        robot_name: name of the target robot.
        stations: (S,3) float64, metres, scanner origins (world frame); lets
            a consumer orient normals towards the sensor as with real scans.
        station_index: (N,) int16, station that measured each point.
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


def _as_dataclass(cls, value):
    """Accept the dataclass itself or a mapping (e.g. an OmegaConf DictConfig node)."""
    if isinstance(value, cls):
        return value
    return cls(**{k: value[k] for k in value.keys()})


def make_demo_scene(cfg: DemoConfig) -> DemoScene:
    """Build a cell around ``cfg.robot``, scan it, and return the merged cloud with ground truth.

    Deterministic: equal configs give bit-identical arrays.

    Raises:
        ValueError: unknown robot or a layout that does not fit.
    """
    rng = np.random.default_rng(cfg.seed)
    target = load_robot(cfg.robot)
    distractors = []
    if cfg.n_distractors > 0:
        # A fixed pool (not "whatever is installed") keeps a seed's scene the
        # same on machines with and without the optional pybullet models.
        pool = list(cfg.distractors) or [n for n in _DISTRACTOR_POOL if n != cfg.robot]
        # only the drawn models are loaded: URDF parsing dominates small demos
        distractors = [load_robot(pool[i]) for i in rng.integers(len(pool), size=cfg.n_distractors)]
    cell_cfg = replace(
        _as_dataclass(CellConfig, cfg.cell), n_instances=cfg.n_instances, n_distractors=cfg.n_distractors
    )
    layout = build_cell(cell_cfg, target, distractors, rng)
    scan = scan_cell(layout, _as_dataclass(ScannerConfig, cfg.scanner), rng)
    name = cfg.robot if "/" not in cfg.robot and not cfg.robot.endswith(".urdf") else Path(cfg.robot).stem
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
    )
