"""The articulate stages: a URDF's kinematic model as a source node, and the per-instance joint fit."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Articulations, KinematicModel, PointCloud, Registrations
from mrg_pipeline.registry import non_key, resolved_key, stage


log = logging.getLogger(__name__)


def _selected(config: "KinematicsConfig") -> Optional[str]:
    """The model file this node reads: ``path``, or entry ``model`` of a list of them."""
    path = config.path
    if isinstance(path, (list, tuple)):
        if not 0 <= config.model < len(path):
            raise ValueError(f"kinematics.model={config.model} but input.model lists {len(path)} models; "
                             f"give an index in [0, {len(path)})")
        path = path[config.model]
    return None if path in (None, "") else str(path)


def _scene_robot(path: str) -> Optional[str]:
    """The robot of a generated dataset scene file (plugins/dataset/FORMAT.md), None for another file."""
    if not path.lower().endswith(".mcap") or not Path(path).is_file():
        return None
    from mrg_pipeline.codecs import read_metadata

    try:
        metadata = read_metadata(path)
    except Exception:  # not a dataset scene: no robot to articulate
        return None
    if metadata.get("stage") != "dataset_scene":
        return None
    return (metadata.get("record") or {}).get("robot") or (metadata.get("config") or {}).get("robot")


def _content_key(config: "KinematicsConfig") -> Any:
    """The cache key of ``path``: the digests of the URDF and of every mesh file it names, and the
    file's stem (the model's default name); not where the file lies, so a copied cache still hits.
    A dataset scene file: its robot's name and the digest of that robot's URDF (or xacro)."""
    path = _selected(config)
    if path is None:
        return None
    stem = Path(path).stem
    robot = _scene_robot(path)
    if robot is not None:
        from plugins.synth.robots import builtin_spec, is_builtin, resolve_urdf

        if not is_builtin(robot):
            return {"stem": stem, "robot": robot}
        urdf = resolve_urdf(builtin_spec(robot))
        digest = hashlib.sha256(urdf.read_bytes() if urdf.is_file() else b"missing").hexdigest()
        return {"robot": robot, "sha256": digest, "spec": repr(builtin_spec(robot))}
    if not path.lower().endswith(".urdf"):
        return {"stem": stem}  # no kinematics: only the name can differ
    from plugins.io.urdf import mesh_files

    digest = hashlib.sha256()
    for file in [Path(path), *mesh_files(path, config.package_paths)]:
        digest.update(file.name.encode())
        digest.update(file.read_bytes() if file.is_file() else b"missing")
    return {"stem": stem, "sha256": digest.hexdigest()}


@dataclass
class KinematicsConfig:
    # The model file (as input.model, a list for several models): a URDF gives a kinematic model,
    # a mesh none. Its cache key is the content of the URDF and its meshes.
    path: Optional[Any] = resolved_key(None, _content_key)
    model: int = 0                       # which entry of a list of model files
    name: Optional[Any] = None           # the model's name (input.model_name); default: the file stem
    package_paths: List[str] = field(default_factory=list)   # searched for package:// meshes
    joints: Optional[Dict[str, float]] = None                 # the nominal configuration (rad, m)
    samples: int = 8000                  # link surface samples the fit measures residuals on
    # Without a model file (the built-in demo): the demo's robot, a builtin or catalogue name, read
    # from its URDF at the home pose the demo's model mesh is at.
    robot: Optional[str] = None


@stage("load_kinematics", version="1", inputs={}, outputs={"kinematics": KinematicModel}, config=KinematicsConfig)
def load_kinematics(config: KinematicsConfig) -> dict:
    """The kinematic model of a URDF model file: links, joints, link meshes and surface samples."""
    from plugins.io.readers import model_name_from_path
    from plugins.io.urdf import read_urdf_kinematics

    path = _selected(config)
    names = config.name if isinstance(config.name, (list, tuple)) else [config.name]
    name = names[config.model] if config.model < len(names) and names[config.model] else None
    if path is None:
        if config.robot and config.model == 0:
            return {"kinematics": _catalogue_kinematics(str(config.robot), name or str(config.robot), config.samples)}
        return {"kinematics": KinematicModel.none(name or "model")}
    robot = _scene_robot(path)
    if robot is not None:
        # a generated scene: its robot's URDF at the home pose its model mesh is at
        return {"kinematics": _catalogue_kinematics(robot, name or robot, config.samples)}
    name = name or model_name_from_path(path)
    if not path.lower().endswith(".urdf"):
        return {"kinematics": KinematicModel.none(name)}
    if isinstance(config.path, (list, tuple)) and config.joints:
        # each model of a several-model run is read by load_model, at q = 0
        raise ValueError("input.urdf.joints sets the nominal configuration of a single-model run; with several "
                         "models give URDFs whose zero configuration is the nominal one, or leave it unset")
    return {"kinematics": read_urdf_kinematics(path, config.package_paths, config.joints, name, config.samples)}


def _catalogue_kinematics(robot: str, name: str, samples: int) -> KinematicModel:
    """The kinematic model of a builtin or catalogue robot (plugins/synth) at its home configuration,
    read as the scene generator reads it (xacro expanded, its package's mesh lookup); a robot that
    is not builtin has none, and its instances keep their rigid poses."""
    import warnings

    import yourdfpy

    from plugins.io.urdf import _kinematic_model
    from plugins.synth.robots import _make_filename_handler, builtin_spec, expand_xacro, is_builtin, resolve_urdf

    if not is_builtin(robot):
        log.warning("kinematics: scene robot %r is no builtin or catalogue arm; its instances stay rigid", robot)
        return KinematicModel.none(name)
    spec = builtin_spec(robot)
    path = resolve_urdf(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # yourdfpy calls a deprecated trimesh API
        urdf = yourdfpy.URDF.load(expand_xacro(path) if path.suffix == ".xacro" else str(path),
                                  filename_handler=_make_filename_handler(path, spec.package), build_scene_graph=True,
                                  load_meshes=True, build_collision_scene_graph=True, load_collision_meshes=True)
    # the generator's home pose: the spec's values, every other actuated joint at 0, clipped to the limits
    given = dict(spec.joints)
    home = {}
    for joint in urdf.robot.joints:
        if joint.type in ("revolute", "prismatic", "continuous") and joint.mimic is None:
            low, high = -np.inf, np.inf
            if joint.type != "continuous" and joint.limit is not None:
                low = -np.inf if joint.limit.lower is None else joint.limit.lower
                high = np.inf if joint.limit.upper is None else joint.limit.upper
            home[joint.name] = float(np.clip(given.get(joint.name, 0.0), low, high))
    model = _kinematic_model(urdf, str(path), home, int(samples))
    import dataclasses

    return dataclasses.replace(model, name=name)


@dataclass
class ArticulateConfig:
    model: int = 0                  # the run's model (Registrations.model_index) the kinematics belong to
    # The fit looks for each joint within +-search_range rad (+-search_range_m for a prismatic joint)
    # of the nominal configuration (and the URDF's limits): coarse sweeps along the chain try
    # search_steps values across that range, search_passes times, the last around the current value.
    search_range: float = 0.8
    search_range_m: float = 0.1
    search_steps: int = 25
    search_passes: int = 3
    search_samples: int = 1000      # surface samples a sweep scores
    coarse_distance: float = 0.03   # m: a sample within this of a scan point lands on the scan
    # Gauss-Newton: trimming distance from start_distance down to inlier_distance (m).
    start_distance: float = 0.05
    inlier_distance: float = 0.015
    iterations: int = 18
    refine_samples: int = 3000      # surface samples in the model-to-scan term
    refine_points: int = 5000       # at most this many scan points in the scan-to-model term
    normal_cos: float = 0.5         # |cos| between scan and model normals for a pair to count
    # The base pose prior: the rigid registration, with these standard deviations.
    prior_rotation_rad: float = 0.1
    prior_translation_m: float = 0.05
    min_points: int = 200           # scan points on the rigid model needed to try a fit
    crop_margin_m: float = 0.1      # scan points within the robot's reach plus this are looked at
    workers: int = non_key(1)       # threads of the nearest-neighbour queries


@stage(
    "articulate", version="1",
    inputs={"registrations": Registrations, "kinematics": KinematicModel, "scene": PointCloud},
    outputs={"registrations": Registrations, "articulations": Articulations},
    config=ArticulateConfig,
    fan_in=("scene",),
)
def articulate(config: ArticulateConfig, registrations: Registrations, kinematics: KinematicModel,
               scene: list[PointCloud]) -> dict:
    """Fit each instance's base pose and joint angles to the scan (a URDF model); others pass through."""
    _check(config)
    cloud = scene[0]
    count = len(registrations)
    ours = np.ones(count, bool) if registrations.model_index is None else registrations.model_index == config.model
    actuated = kinematics.actuated
    joint_names = [kinematics.joint_names[j] for j in actuated]
    links = len(kinematics.link_names)
    joints = np.tile(kinematics.nominal[actuated], (count, 1))
    frames = np.zeros((count, links, 4, 4))
    rms = np.full((count, links), np.nan)
    points_per_link = np.zeros((count, links), np.int64)
    confidence = np.zeros(count)
    fitted = np.zeros(count, bool)
    status = ["rigid: the model has no joints (a mesh file)" if not kinematics.articulated
              else "rigid: another model's instance"] * count
    transforms = registrations.transforms.copy()
    if kinematics.articulated and ours.any():
        # torch (through .fit) only when there is something to fit: listing stages, --help and
        # mesh-model runs do not load it.
        import torch

        from .fit import ArticulatedModel, FitSettings, fit_instance

        torch.set_num_threads(max(config.workers, 1))
        prepared = ArticulatedModel(kinematics, config.search_samples, config.refine_samples)
        settings = FitSettings(**{name: getattr(config, name) for name in FitSettings.__dataclass_fields__})
        local = cloud.points.astype(np.float64)
        normals = None if cloud.normals is None else cloud.normals.astype(np.float64)
        tree = cKDTree(local)
        for i in np.flatnonzero(ours):  # a loop over instances; each fit is vectorised over points
            base = registrations.transforms[i].copy()
            base[:3, 3] -= cloud.origin
            fit = fit_instance(prepared, local, normals, tree, base, settings)
            fit.transform[:3, 3] += cloud.origin
            fit.link_frames[:, :3, 3] += cloud.origin
            transforms[i] = fit.transform
            joints[i], frames[i], rms[i], points_per_link[i] = fit.q, fit.link_frames, fit.link_rms, fit.link_points
            confidence[i], fitted[i], status[i] = fit.confidence, fit.fitted, fit.status
            log.info("articulate: instance %d %s (confidence %.2f)", i + 1, fit.status, fit.confidence)
    if links:
        # instances not fitted: their links at the nominal configuration on the rigid pose
        from plugins.io.urdf import link_transforms

        nominal = link_transforms(kinematics, kinematics.nominal)
        for i in np.flatnonzero(~fitted):
            frames[i] = transforms[i] @ nominal
    out = Registrations(transforms, registrations.scores, registrations.overlap, registrations.rmse,
                        registrations.inlier_counts, model_index=registrations.model_index)
    articulations = Articulations(joint_names, list(kinematics.link_names), joints, frames, rms, points_per_link,
                                  confidence, fitted, status, model_index=registrations.model_index)
    return {"registrations": out, "articulations": articulations}


def _check(config: ArticulateConfig) -> None:
    positive = ("search_range", "search_range_m", "coarse_distance", "start_distance", "inlier_distance",
                "prior_rotation_rad", "prior_translation_m")
    for name in positive:
        if not getattr(config, name) > 0:
            raise ValueError(f"articulate.{name} must be > 0, got {getattr(config, name)}")
    for name in ("search_steps", "search_samples", "iterations", "refine_samples", "refine_points", "min_points"):
        if getattr(config, name) < 1:
            raise ValueError(f"articulate.{name} must be >= 1, got {getattr(config, name)}")
    if config.search_passes < 0:
        raise ValueError(f"articulate.search_passes must be >= 0, got {config.search_passes}")
    if not 0 <= config.normal_cos <= 1:
        raise ValueError(f"articulate.normal_cos must be in [0, 1], got {config.normal_cos}")
