"""The articulate stages: a URDF's kinematic model as a source node, and the per-instance joint fit."""

from __future__ import annotations

import hashlib
import logging
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Articulations, KinematicModel, PointCloud, Registrations
from mrg_pipeline.geometry import transform_points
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
    # the meshes the generator drew the robot with (a catalogue spec may name the collision ones)
    model = _kinematic_model(urdf, str(path), home, int(samples), spec.geometry)

    return dataclasses.replace(model, name=name)


@dataclass
class ArticulateConfig:
    model: int = 0                  # the run's model (Registrations.model_index) the kinematics belong to
    # The fit looks for each joint within +-search_range rad (+-search_range_m for a prismatic joint)
    # of the nominal configuration (and the URDF's limits): coarse sweeps along the chain try
    # search_steps values across that range, search_passes times, the last around the current value.
    search_range: float = 0.8
    search_range_m: float = 0.1
    # A revolute joint the fit leaves within a coarse step of its range's edge is searched again
    # within +-search_range_max rad (and the URDF's limits), and the fit that explains more scan
    # points is kept: an arm may stand beyond the range, but a wider range for every joint invites
    # twin poses of symmetric links. The filter's instances only, not its candidates. <= search_range: off.
    search_range_max: float = 1.6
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
    # ... but about the first joint's axis (the base's turn that joint undoes) this one: the base's
    # own surface decides how the arm's direction splits between the base and the joint.
    prior_yaw_rad: float = 0.3
    # A rigid registration whose base axis leans from the world's vertical (up or down) by more than
    # 1 and at most this many degrees is also fitted from the base stood upright, and the fit that
    # explains more scan points is kept (robots are mounted level; a rigid model fitted to a posed
    # arm leans with it). The filter's instances only, not its candidates. 0: off.
    level_start_deg: float = 30.0
    min_points: int = 200           # scan points on the rigid model needed to try a fit
    crop_margin_m: float = 0.1      # scan points within the robot's reach plus this are looked at
    # The filter's candidates (fits its explained-scene bound rejected: an arm posed otherwise than
    # the model file leaves the rest of itself beside the rigid fit) are fitted too, and become
    # instances when the fitted arm passes the same bound: its overlap at least
    # min_overlap_explained, its unexplained_ratio at most max_unexplained + unexplained_slope x
    # (overlap - min_overlap_explained), with d_th = overlap_factor x the scene's resolution, the
    # band explain_band_factor x d_th, the mount below mount_clearance_factor x d_th, and at most
    # max_shared of its scene inliers claimed by another instance (conf/articulate/default.yaml
    # reads them from the filter's config).
    rescue_candidates: bool = True
    overlap_factor: float = 1.5
    min_overlap_explained: float = 0.15
    explain_band_factor: float = 6.0
    mount_clearance_factor: float = 1.0
    max_unexplained: float = 0.3
    unexplained_slope: float = 0.75
    max_shared: float = 0.5
    workers: int = non_key(1)       # threads of the nearest-neighbour queries


@stage(
    "articulate", version="2",
    inputs={"registrations": Registrations, "kinematics": KinematicModel, "scene": PointCloud,
            "candidates": Registrations, "model": PointCloud},
    outputs={"registrations": Registrations, "articulations": Articulations},
    config=ArticulateConfig,
    optional_inputs=("candidates", "model"),
    fan_in=("scene", "candidates", "model"),
)
def articulate(config: ArticulateConfig, registrations: Registrations, kinematics: KinematicModel,
               scene: list[PointCloud], candidates: Optional[list[Registrations]] = None,
               model: Optional[list[PointCloud]] = None) -> dict:
    """Fit each instance's base pose and joint angles to the scan (a URDF model); others pass through.

    scene: the fine scene (the first of the fan-in list; every model's is the same scan).
    candidates, model: per model (fan-in, model after model), the filter's rejected fits and the
    fine model cloud; the articulated model's candidates that pass the explained-scene bound once
    fitted are added as instances (ArticulateConfig.rescue_candidates).
    """
    _check(config)
    cloud = scene[0]
    ours = np.ones(len(registrations), bool) if registrations.model_index is None \
        else registrations.model_index == config.model
    actuated = kinematics.actuated
    joint_names = [kinematics.joint_names[j] for j in actuated]
    links = len(kinematics.link_names)
    from plugins.io.urdf import link_transforms

    nominal_frames = link_transforms(kinematics, kinematics.nominal) if links else np.zeros((0, 4, 4))
    rows = [_rigid_row(registrations, i, kinematics, nominal_frames,
                       "rigid: the model has no joints (a mesh file)" if not kinematics.articulated
                       else "rigid: another model's instance") for i in range(len(registrations))]
    ours_candidates = _ours(candidates, config.model)
    ours_model = _ours(model, config.model)
    rescue = (config.rescue_candidates and ours_candidates is not None and len(ours_candidates)
              and ours_model is not None)
    if kinematics.articulated and (ours.any() or rescue):
        from .fit import ArticulatedModel, FitSettings, fit_instance

        prepared = ArticulatedModel(kinematics, config.search_samples, config.refine_samples)
        settings = FitSettings(**{name: getattr(config, name) for name in FitSettings.__dataclass_fields__})
        local = cloud.points.astype(np.float64)
        normals = None if cloud.normals is None else cloud.normals.astype(np.float64)
        tree = cKDTree(local)

        # A candidate (a fit the filter rejected) is fitted once, from its own pose and within the
        # search range: given the second starts and searches too, it found poses on clutter that
        # pass the bound.
        candidate_settings = dataclasses.replace(settings, level_start_deg=0.0, search_range_max=0.0)

        def fit(transform: np.ndarray, candidate: bool = False):
            base = transform.copy()
            base[:3, 3] -= cloud.origin
            result = fit_instance(prepared, local, normals, tree, base, candidate_settings if candidate else settings)
            result.transform[:3, 3] += cloud.origin
            result.link_frames[:, :3, 3] += cloud.origin
            return result

        for i in np.flatnonzero(ours):  # a loop over instances; each fit is vectorised over points
            result = fit(registrations.transforms[i])
            rows[i].update(transform=result.transform, q=result.q, frames=result.link_frames, rms=result.link_rms,
                           points=result.link_points, confidence=result.confidence, fitted=result.fitted,
                           status=result.status)
            log.info("articulate: instance %d %s (confidence %.2f)", i + 1, result.status, result.confidence)
        if rescue:
            rows += _rescued(config, rows, registrations, ours_candidates, ours_model, model, kinematics,
                             nominal_frames, cloud, local, tree, fit)
    out, articulations = _assemble(rows, registrations.model_index is not None, joint_names, kinematics)
    return {"registrations": out, "articulations": articulations}


def _ours(per_model: Optional[list], index: int):
    """The articulated model's entry of a fan-in input (None when unwired or absent)."""
    if not per_model or index >= len(per_model):
        return None
    return per_model[index]


def _rigid_row(registrations: Registrations, i: int, kinematics: KinematicModel, nominal_frames: np.ndarray,
               status: str) -> dict:
    """Instance ``i`` as it came: its rigid pose, the links at the nominal configuration."""
    transform = registrations.transforms[i].copy()
    links = len(kinematics.link_names)
    return dict(transform=transform, score=float(registrations.scores[i]), overlap=float(registrations.overlap[i]),
                rmse=float(registrations.rmse[i]), inliers=int(registrations.inlier_counts[i]),
                model_index=None if registrations.model_index is None else int(registrations.model_index[i]),
                q=kinematics.nominal[kinematics.actuated].copy(), frames=transform @ nominal_frames,
                rms=np.full(links, np.nan), points=np.zeros(links, np.int64), confidence=0.0, fitted=False,
                status=status)


def _rescued(config: ArticulateConfig, rows: list[dict], registrations: Registrations, candidates: Registrations,
             model_cloud: PointCloud, models: Optional[list[PointCloud]], kinematics: KinematicModel,
             nominal_frames: np.ndarray, cloud: PointCloud, local: np.ndarray, tree: cKDTree, fit) -> list[dict]:
    """The candidates whose fitted arm passes the filter's explained-scene test, as new rows.

    A loop over the candidates (at most the filter's max_candidates); each test is vectorised.
    """
    from .rescue import PosedSurface

    surface = PosedSurface(kinematics, model_cloud, local, tree, config, config.workers)
    origin = np.eye(4)
    origin[:3, 3] = -cloud.origin
    claimed = np.zeros(len(local), bool)
    for row in rows:  # what the instances already found explain
        index = 0 if row["model_index"] is None else row["model_index"]
        if index == config.model:
            placed, _ = surface.place(origin[None] @ row["frames"])
        elif models is not None and index < len(models):
            other = models[index]
            placed = transform_points(origin @ row["transform"], other.points.astype(np.float64) + other.origin)
        else:
            continue
        claimed[surface.scene_rows(placed)] = True
    model_index = None if registrations.model_index is None else config.model
    added = []
    for c in range(len(candidates)):
        rigid = origin @ candidates.transforms[c]
        start = surface.scene_rows(surface.place(rigid @ nominal_frames)[0])
        if len(start) == 0 or claimed[start].mean() > config.max_shared:
            continue  # the rigid fit lies on an instance already found
        result = fit(candidates.transforms[c], candidate=True)
        if not result.fitted:
            continue
        verdict = surface.judge(origin[None] @ result.link_frames, result.transform[:3, 2])
        if not verdict.passed or claimed[verdict.scene_rows].mean() > config.max_shared:
            log.info("articulate: candidate %d rejected (overlap %.2f, unexplained %.2f)", c + 1, verdict.overlap,
                     verdict.unexplained)
            continue
        claimed[verdict.scene_rows] = True
        log.info("articulate: candidate %d is an instance (overlap %.2f, unexplained %.2f)", c + 1, verdict.overlap,
                 verdict.unexplained)
        added.append(dict(transform=result.transform, score=float(np.clip(verdict.overlap * verdict.quality, 0, 1)),
                          overlap=verdict.overlap, rmse=verdict.rmse, inliers=verdict.inliers, model_index=model_index,
                          q=result.q, frames=result.link_frames, rms=result.link_rms, points=result.link_points,
                          confidence=result.confidence, fitted=True,
                          status="fitted: a candidate the rigid model did not explain"))
    return added


def _assemble(rows: list[dict], with_model_index: bool, joint_names: list[str], kinematics: KinematicModel):
    """Registrations and Articulations of the rows, in their order (the instances that came in, then
    the candidates added)."""
    links = len(kinematics.link_names)

    def stack(name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
        return np.array([row[name] for row in rows], dtype).reshape((len(rows),) + shape)

    model_index = np.array([row["model_index"] for row in rows], np.int64) if with_model_index else None
    out = Registrations(stack("transform", (4, 4)), stack("score", ()), stack("overlap", ()), stack("rmse", ()),
                        stack("inliers", (), np.int64), model_index=model_index)
    articulations = Articulations(joint_names, list(kinematics.link_names), stack("q", (len(joint_names),)),
                                  stack("frames", (links, 4, 4)), stack("rms", (links,)),
                                  stack("points", (links,), np.int64), stack("confidence", ()),
                                  stack("fitted", (), bool), [row["status"] for row in rows],
                                  model_index=model_index)
    return out, articulations


def _check(config: ArticulateConfig) -> None:
    positive = ("search_range", "search_range_m", "coarse_distance", "start_distance", "inlier_distance",
                "prior_rotation_rad", "prior_translation_m", "prior_yaw_rad")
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
