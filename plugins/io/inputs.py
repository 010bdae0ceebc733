"""The source stages: a scan and a CAD model from files, or the built-in demo cell (``load_inputs``),
and one more model file per model in runs with several (``load_model``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from mrg_pipeline.artefacts import GroundTruth, PointCloud, TriangleMesh
from mrg_pipeline.registry import stage
from plugins.synth.demo import DemoConfig

from .checks import check_sampling, drop_non_finite
from .readers import (UNIT_SCALE, InputError, model_name_from_path, read_model, read_pose_models, read_poses,
                      read_scene)
from .urdf import UrdfConfig

# Coordinates beyond this (metres) are georeferenced: keep them in a float64 origin so the
# float32 points that stages compute on keep sub-millimetre precision.
RECENTRE_ABOVE_M = 1.0e3


@dataclass
class InputConfig:
    scene: Optional[str] = None         # scan file; null (with model null) runs the built-in demo cell
    # CAD model file (mesh or point cloud), or a list of them for a cell with several robot types
    # (mrg_pipeline/models.py repeats the matching chain per model; this stage then reads the first).
    model: Optional[Any] = None
    ground_truth: Optional[str] = None  # optional instances.json-style file of true poses, for metrics
    units: str = "m"                    # units of the scene file: m, cm or mm
    model_units: Optional[Any] = None   # units of the model file(s) when they differ from `units`
    model_name: Optional[Any] = None    # name(s) used for instances (ur10_01, ...); default: model file stem
    urdf: UrdfConfig = field(default_factory=UrdfConfig)  # package paths, nominal joints of a URDF model
    demo: DemoConfig = field(default_factory=DemoConfig)


@stage(
    "load_inputs", version="1",
    inputs={},
    outputs={"scene": PointCloud, "model": TriangleMesh, "ground_truth": GroundTruth},
    config=InputConfig,
    source_files=("scene", "model", "ground_truth"),
)
def load_inputs(config: InputConfig) -> dict:
    """Read the scan and the model (or build the demo cell), in metres, with ground truth if known."""
    for name in ("model", "model_units", "model_name"):
        if isinstance(getattr(config, name), (list, tuple)):
            raise InputError(f"input.{name} is a list, but this pipeline was built for one model; run it through "
                             "the CLI (which repeats the per-model stages) or give a single value")
    if config.scene is None and config.model is None:
        return _demo(config.demo)
    if config.scene is None or config.model is None:
        missing = "input.scene" if config.scene is None else "input.model"
        raise InputError(f"{missing} is not set; give both input.scene=SCAN and input.model=MODEL "
                         "(or neither, for the built-in demo)")
    scene_scale = _unit_scale(config.units, "input.units")
    model_scale = _unit_scale(config.model_units or config.units, "input.model_units")

    raw_scene = drop_non_finite(read_scene(config.scene), config.scene)
    raw_model = read_model(config.model, config.urdf)
    scene_points = raw_scene.points * scene_scale
    model_vertices = raw_model.vertices * model_scale
    _check_extents(scene_points, model_vertices, config)

    scene_origin = _origin_for(scene_points)
    normals = raw_scene.normals
    scene = PointCloud(scene_points - scene_origin, normals=normals, colors=raw_scene.colors, origin=scene_origin)
    model = _mesh(model_vertices, raw_model.faces, config.model_name or model_name_from_path(config.model))
    if config.ground_truth:
        transforms = read_poses(config.ground_truth)
        # Instances that name their model ("model": "ur5", as our own instances.json writes) make a
        # ground truth for a cell with several models; evaluate then matches within each model.
        ground_truth = GroundTruth(transforms, np.full(len(transforms), np.nan),
                                   model_names=read_pose_models(config.ground_truth))
    else:
        ground_truth = GroundTruth.unknown()
    return {"scene": scene, "model": model, "ground_truth": ground_truth}


def _mesh(vertices: np.ndarray, faces: np.ndarray, name: str) -> TriangleMesh:
    origin = _origin_for(vertices)
    return TriangleMesh(vertices - origin, faces, origin=origin, name=name)


def _demo(demo: DemoConfig) -> dict:
    from plugins.synth.demo import make_demo_scene

    cell = make_demo_scene(demo)
    scene = PointCloud(cell.scene_points, labels=cell.scene_labels)
    model = TriangleMesh(cell.model_vertices, cell.model_faces, name=cell.robot_name)
    # Names only when the cell holds several target models: evaluate then matches by model.
    names = list(getattr(cell, "gt_model_names", None) or []) if getattr(demo, "extra_robots", None) else None
    ground_truth = GroundTruth(cell.gt_poses, cell.visible_fraction, model_names=names or None)
    return {"scene": scene, "model": model, "ground_truth": ground_truth}


@dataclass
class ModelConfig:
    path: Optional[str] = None      # CAD model file (mesh or point cloud)
    robot: Optional[str] = None     # or a built-in robot (ur10, ur5, ...) or URDF, as the demo composes it
    units: str = "m"                # units of the model file: m, cm or mm
    name: Optional[str] = None      # name of its instances (ur5_01, ...); default: file stem / robot name


@stage(
    "load_model", version="1",
    inputs={},
    outputs={"model": TriangleMesh},
    config=ModelConfig,
    source_files=("path",),
)
def load_model(config: ModelConfig) -> dict:
    """Read one CAD model, in metres: a source node per model in runs with several models."""
    if (config.path is None) == (config.robot is None):
        raise InputError("load_model: give exactly one of path (a model file) and robot (a built-in robot name)")
    if config.robot is not None:
        from plugins.synth.robots import load_robot

        vertices, faces = load_robot(config.robot)
        return {"model": _mesh(np.asarray(vertices, np.float64), faces,
                               config.name or model_name_from_path(config.robot))}
    raw = read_model(config.path)
    vertices = raw.vertices * _unit_scale(config.units, f"units of model '{config.path}'")
    if not np.isfinite(vertices).all():
        raise InputError(f"model file '{config.path}' has NaN or Inf coordinates; repair the model")
    size = _finite_extent(vertices)
    if size == 0.0:
        raise InputError(f"model file '{config.path}': all vertices are identical; it has no shape")
    if size > 50.0:
        raise InputError(f"model file '{config.path}' is {size:.0f} m across in units '{config.units}'; a robot "
                         "model that large is almost certainly in millimetres: set input.model_units=mm")
    return {"model": _mesh(vertices, raw.faces, config.name or model_name_from_path(config.path))}


def _unit_scale(units: str, parameter: str) -> float:
    if units not in UNIT_SCALE:
        raise InputError(f"{parameter}={units!r} is not a unit; use one of {', '.join(UNIT_SCALE)}")
    return UNIT_SCALE[units]


def _finite_extent(points: np.ndarray) -> float:
    finite = points[np.isfinite(points).all(axis=1)]
    if len(finite) == 0:
        return 0.0
    return float(np.linalg.norm(finite.max(axis=0) - finite.min(axis=0)))


def _check_extents(scene_points: np.ndarray, model_vertices: np.ndarray, config: InputConfig) -> None:
    """Catch the usual unit mistakes, and a scan too sparse for the model, before hours of computing
    a meaningless answer. scene_points (N, 3) finite float64 metres; model_vertices (V, 3) float64."""
    if not np.isfinite(model_vertices).all():
        raise InputError(f"model file '{config.model}' has NaN or Inf coordinates; repair the model")
    scene_size = _finite_extent(scene_points)
    model_size = _finite_extent(model_vertices)
    if model_size == 0.0:
        raise InputError(f"model file '{config.model}': all vertices are identical; it has no shape")
    if scene_size == 0.0:
        raise InputError(f"scene file '{config.scene}': all points are identical; it is not a scan")
    if model_size > 50.0:
        raise InputError(
            f"model file '{config.model}' is {model_size:.0f} m across in units '{config.model_units or config.units}'; "
            "a robot model that large is almost certainly in millimetres: set input.model_units=mm")
    if scene_size > 5.0e4:
        raise InputError(
            f"scene file '{config.scene}' is {scene_size:.0f} m across in units '{config.units}'; "
            "a cell that large is almost certainly in millimetres: set input.units=mm")
    if model_size > 1.5 * scene_size:
        raise InputError(
            f"model file '{config.model}' ({model_size:.2f} m across) is larger than the scene "
            f"'{config.scene}' ({scene_size:.2f} m across); check input.units and input.model_units")
    check_sampling(scene_points, model_size, config.scene, config.model, config.units, config.model_units)


def _origin_for(points: np.ndarray) -> np.ndarray:
    finite = points[np.isfinite(points).all(axis=1)]
    if len(finite) and np.abs(finite).max() > RECENTRE_ABOVE_M:
        return np.round(finite.mean(axis=0), 0)
    return np.zeros(3)
