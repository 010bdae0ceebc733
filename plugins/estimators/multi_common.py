"""Shared plumbing of the comparison estimators (``tlinkage``, ``ransacov``, ``ecc``, ``pointclm``,
``ppf``): input checks, the local-frame problem, residual and compatibility matrices, per-group
fitting, duplicate merging and the world-frame output.

Everything here works in the clouds' local frames (float32 points relative to each cloud's
``origin``, promoted to float64); :func:`emit` converts to the world frame with
``local_to_world``, as ``sequential_ransac`` does. Loops run over groups or chunks, never over
correspondences or points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import kabsch, local_to_world, model_diameter, pairwise_add
from plugins.lib import clouds as ops

from . import sampling

# (rows x columns) entries computed at a time by the chunked matrix helpers (~50-100 MB temporaries).
CHUNK_ENTRIES = 4_000_000
# Model points used to measure a hypothesis' geometric overlap with the scan (its score).
PROBE_POINTS = 1000


@dataclass
class Problem:
    """One scene's correspondences in local frames, plus the scales every threshold derives from."""

    model: PointCloud
    scene: PointCloud
    model_corr: np.ndarray     # (C, 3) model position of each correspondence
    scene_corr: np.ndarray     # (C, 3) scene position of each correspondence
    weights: np.ndarray        # (C,) matching scores
    index: np.ndarray          # (C,) rows of the original Correspondences kept (see max_correspondences)
    resolution: float          # metres: the scene's point spacing
    diameter: float            # metres: the model's diameter
    threshold: float           # metres: inlier distance of a correspondence to a pose
    model_points: np.ndarray   # (N, 3)
    _scene_tree: cKDTree | None = field(default=None, repr=False)

    @property
    def scene_tree(self) -> cKDTree:
        if self._scene_tree is None:
            self._scene_tree = cKDTree(self.scene.points.astype(np.float64))
        return self._scene_tree

    def __len__(self) -> int:
        return len(self.model_corr)


def check_clouds(name: str, model: PointCloud, scene: PointCloud) -> None:
    if model is None or scene is None or len(model) < 3 or len(scene) < 3:
        raise ValueError(f"{name}: model and scene need >= 3 points each (check preprocess)")


def check_correspondences(name: str, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> None:
    check_clouds(name, model, scene)
    if correspondences is None:
        raise ValueError(f"{name}: needs a correspondences input (wire correspondences.correspondences)")
    for port, index, cloud in (("model", correspondences.model_rows, model),
                               ("scene", correspondences.scene_rows, scene)):
        if len(index) and (index.min() < 0 or index.max() >= len(cloud)):
            raise ValueError(
                f"{name}: correspondences.{port}_rows points outside the {port} cloud ({len(cloud)} points); "
                "wire the same clouds that the matching stage used")


def require(name: str, condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(f"{name}: {message}")


def prepare(name: str, correspondences: Correspondences, model: PointCloud, scene: PointCloud,
            resolution: float, inlier_factor: float, max_correspondences: int = 0) -> Problem:
    """Check the inputs and build the local-frame :class:`Problem`.

    resolution <= 0: the scene's measured median NN spacing. max_correspondences > 0 keeps that
    many correspondences with the highest matching score (ties by index), bounding the (C, C)
    matrices of the compatibility-based methods.
    """
    check_correspondences(name, correspondences, model, scene)
    require(name, inlier_factor > 0, f"inlier_factor must be > 0, got {inlier_factor}")
    index = np.arange(len(correspondences))
    if 0 < max_correspondences < len(index):
        index = np.sort(np.argsort(-correspondences.score, kind="stable")[:max_correspondences])
    model_points = model.points.astype(np.float64)
    resolution = resolution if resolution > 0 else ops.point_resolution(scene.points)
    diameter = model_diameter(model_points)
    require(name, diameter > 0, "the model's points all coincide; wire preprocess.model_coarse as model")
    return Problem(
        model=model, scene=scene,
        model_corr=model_points[correspondences.model_rows[index]],
        scene_corr=scene.points.astype(np.float64)[correspondences.scene_rows[index]],
        weights=correspondences.score[index].astype(np.float64), index=index,
        resolution=float(resolution), diameter=float(diameter), threshold=float(inlier_factor * resolution),
        model_points=model_points,
    )


# --- matrices ---------------------------------------------------------------------------------

def squared_residuals(transforms: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray) -> np.ndarray:
    """(H, C) float32 |R_h p_c + t_h - q_c|^2, chunked over hypotheses (bounded memory)."""
    count = len(transforms)
    out = np.zeros((count, len(model_corr)), np.float32)
    if count == 0 or len(model_corr) == 0:
        return out
    step = max(1, CHUNK_ENTRIES // (3 * len(model_corr)))
    for start in range(0, count, step):
        block = transforms[start:start + step]
        moved = np.einsum("hij,cj->hci", block[:, :3, :3], model_corr) + block[:, None, :3, 3]
        out[start:start + step] = ((moved - scene_corr[None]) ** 2).sum(axis=2)
    return out


def length_differences(model_corr: np.ndarray, scene_corr: np.ndarray,
                       rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance invariance between correspondences: (R, C) | |p_i - p_j| - |q_i - q_j| | and (R, C) |q_i - q_j|.

    rows: the correspondences i (default: all, a (C, C) matrix). float32.
    """
    rows = np.arange(len(model_corr)) if rows is None else np.asarray(rows)
    diff = np.zeros((len(rows), len(model_corr)), np.float32)
    scene = np.zeros((len(rows), len(model_corr)), np.float32)
    step = max(1, CHUNK_ENTRIES // max(len(model_corr), 1))
    for start in range(0, len(rows), step):
        block = rows[start:start + step]
        dp = np.linalg.norm(model_corr[block, None] - model_corr[None], axis=2)
        dq = np.linalg.norm(scene_corr[block, None] - scene_corr[None], axis=2)
        diff[start:start + step] = np.abs(dp - dq)
        scene[start:start + step] = dq
    return diff, scene


def compatibility(model_corr: np.ndarray, scene_corr: np.ndarray, sigma: float, reach: float, near: float = 0.0,
                  rows: np.ndarray | None = None) -> np.ndarray:
    """(R, C) float32 soft spatial compatibility max(0, 1 - d^2 / sigma^2) of correspondence pairs.

    d = | |p_i - p_j| - |q_i - q_j| | (a rigid motion preserves distances). Pairs whose scene
    points are more than ``reach`` apart (about the model diameter) cannot share an instance and
    get 0; so do pairs closer than ``near`` in the scene (two matches of one spot say nothing
    about a rigid motion; clutter matched many times to one model point would otherwise form
    large compatible groups) and every pair (i, i).
    """
    diff, scene = length_differences(model_corr, scene_corr, rows)
    value = np.clip(1.0 - (diff / sigma) ** 2, 0.0, None)
    value[scene > reach] = 0.0
    if near > 0:
        value[scene < near] = 0.0
    rows = np.arange(len(model_corr)) if rows is None else np.asarray(rows)
    value[np.arange(len(rows)), rows] = 0.0
    return value.astype(np.float32)


# --- fitting ----------------------------------------------------------------------------------

def fit_group(members: np.ndarray, problem: Problem, refine_iterations: int,
              restrict: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares pose of a group of correspondences, then inlier re-selection.

    Kabsch on the members, then ``refine_iterations`` rounds of (inliers within the threshold ->
    Kabsch). restrict=True re-selects inliers among the members only. Returns (transform (4, 4),
    inlier mask over the problem's C correspondences).
    """
    members = np.asarray(members, np.int64)
    transform = kabsch(problem.model_corr[members], problem.scene_corr[members])
    if restrict:
        local, mask_local = sampling.refine_on_inliers(transform, problem.model_corr[members], problem.scene_corr[members],
                                                       problem.threshold, refine_iterations)
        mask = np.zeros(len(problem), bool)
        mask[members[mask_local]] = True
        return local, mask
    return sampling.refine_on_inliers(transform, problem.model_corr, problem.scene_corr, problem.threshold, refine_iterations)


def suppress_duplicates(transforms: np.ndarray, support: np.ndarray, problem: Problem, factor: float) -> np.ndarray:
    """Indices kept by greedy suppression in order of ``support``: a pose is dropped when its ADD to
    a kept one is below ``factor`` x model diameter (the same instance found twice)."""
    if len(transforms) == 0:
        return np.zeros(0, np.int64)
    points = probe_points(problem, 256)
    order = np.argsort(-np.asarray(support, np.float64), kind="stable")
    add = pairwise_add(transforms[order], transforms[order], points)
    kept: list[int] = []
    for rank in range(len(order)):
        if kept and (add[rank, kept] < factor * problem.diameter).any():
            continue
        kept.append(rank)
    return order[kept]


def probe_points(problem: Problem, count: int = PROBE_POINTS) -> np.ndarray:
    model = problem.model_points
    return model[np.linspace(0, len(model) - 1, min(count, len(model))).astype(np.int64)]


def emit(local: np.ndarray, counts: np.ndarray, problem: Problem, workers: int = 1) -> dict:
    """{"hypotheses": InstanceHypotheses} in the world frame, best first.

    scores = geometric overlap (fraction of the placed model's points within the inlier threshold
    of the scan, in [0, 1], as ``sequential_ransac`` reports), ties broken by support.
    """
    local = np.asarray(local, np.float64).reshape(-1, 4, 4)
    counts = np.asarray(counts, np.int64).reshape(-1)
    if len(local) == 0:
        return {"hypotheses": InstanceHypotheses(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0, np.int64))}
    scores = sampling.geometric_overlap(local, probe_points(problem), problem.scene_tree, problem.threshold, workers)
    order = np.lexsort((-counts, -scores))
    world = local_to_world(local[order], problem.model.origin, problem.scene.origin)
    return {"hypotheses": InstanceHypotheses(world, scores[order], counts[order])}
