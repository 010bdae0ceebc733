"""The ``filter_optimize`` stage: the paper's instance filtering and optimisation (Section 3.4).

From any estimator's hypotheses to final registrations:

1. overlap of each hypothesis: fraction of the placed model's points within d_th = overlap_factor x
   point resolution of the scene;
2. rank by overlap and suppress duplicates: sim(Ti, Tj) = 1 - ADD(Ti, Tj) / r >= theta, with r
   the model diameter (the better-overlapping one survives);
3. refine each survivor: iterative inlier selection with a shrinking distance threshold and
   weighted Kabsch on nearest-neighbour pairs (coarse clouds); drop those whose coarse overlap
   is still low, and the second fits of a robot: ranked by their refined coarse overlap, a fit
   whose coarse scene inliers mostly belong to a better one (``refine_max_shared``). Only the
   rest get ICP on the fine clouds cropped around the instance, whose last passes pair each scene
   point with the model surface (pairs from the complete model into a one-sided scan would pull
   the pose towards the scanner). ICP is most of the stage's time, so its cost follows the
   robots in the scan (and the fits that look like one), not the estimator's hypotheses: an
   estimator proposes a robot several times, turned about its base or shifted along a link,
   and those fits would end on the best one's pose or on its points, where step 4 rejects them;
4. re-measure the overlap on the fine clouds (a much sharper test than the coarse d_th), re-check
   duplicates, reject fits whose overlap is below ``min_overlap_explained``, fits whose scene
   around them the model does not explain (:func:`unexplained_ratio` above a bound that rises
   with the overlap, :func:`max_unexplained_at`) and fits whose scene inliers are mostly claimed by
   a better instance; sort by score (the final overlap times the fit quality). A heavily occluded
   robot has little overlap and little beside its surface; a model laid on part of a larger
   object has the rest of that object around it, whatever its overlap. What lies just below the
   model's base along its axis is the robot's mount (a pedestal top, a plate, a wall) and is not
   counted against it (``mount_clearance_factor``). The fits rejected only by the explained-scene
   bound go out as ``candidates`` (an arm posed otherwise than the model file leaves the rest of
   itself beside the rigid fit), for a stage that can fit the joints to judge again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud, Registrations
from mrg_pipeline.geometry import (
    invert_transform, kabsch, local_to_world, model_diameter, pairwise_add, transform_points, world_to_local,
)
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops
from plugins.lib.explained import fit_quality, max_unexplained_at, unexplained_ratio
from plugins.lib.icp import BoxCrop, icp_model_to_scene, icp_scene_to_model

ICP_METHODS = ("point_to_plane", "point_to_point", "none")
ICP_PAIRS = ("final_scene_to_model", "scene_to_model", "model_to_scene")
OVERLAP_DISTANCES = ("point", "plane")
# With overlap_distance=plane a model point counts when the nearest scene point within this many
# d_th is within d_th along that point's normal: the plane reaches across the gaps between scan
# points, not beyond the next one.
PLANE_REACH = 2.0

# ADD needs only a mean distance over the model: a fixed subsample is exact enough and keeps
# pairwise_add's (A, B, N, 3) temporaries small.
ADD_POINTS = 256


@dataclass
class FilterOptimizeConfig:
    # Similarity threshold (paper: 0.8 on Welding-Station): sim = 1 - ADD / model diameter.
    theta: float = 0.8
    # Point resolution pr (metres) of the coarse scene; 0 = its measured median NN spacing.
    resolution: float = 0.0
    # d_th = overlap_factor x pr decides which model points overlap the scene (paper: 1.5 pr).
    overlap_factor: float = 1.5
    # The distance the overlap and the inlier selection measure (paper Table 9): "point", a model
    # point's distance to the nearest scene point; "plane", its distance along that scene point's
    # normal (the nearest one within PLANE_REACH x d_th), which does not grow with the scan's spacing.
    overlap_distance: str = "point"
    # Only the best max_hypotheses (by overlap, after suppression) are refined: bounds the cost
    # when an estimator returns thousands of hypotheses.
    max_hypotheses: int = 64
    # Iterative inlier refinement: the NN-pair threshold shrinks geometrically from
    # refine_start_factor x d_th to d_th over refine_iterations weighted Kabsch steps, so a pose
    # several voxels off is pulled in before the tight threshold rejects clutter.
    refine_iterations: int = 6
    refine_start_factor: float = 3.0
    # A hypothesis whose coarse overlap after that refinement is below this goes no further (and
    # one below half of it before the refinement is not refined): ICP costs the most, and the
    # coarse d_th is 2-3 times the fine one, so such a fit is far below min_overlap_explained at
    # the fine one. 0 refines every survivor.
    refine_min_overlap: float = 0.2
    # After that refinement, before any ICP: survivors ranked by their refined coarse overlap, one
    # whose coarse scene inliers (within d_th) are more than this fraction those of a better-ranked
    # survivor is a second fit of the same robot (shifted along a link, flipped) and is not refined
    # further: ICP is most of the stage's time, and such a fit ends either on the better one's pose
    # or on its points (max_shared rejects it there). Real robots side by side share almost no
    # coarse inliers, second fits most of them. 1 refines every survivor.
    refine_max_shared: float = 0.5
    # ICP on the fine clouds: point_to_plane converges in a few iterations on planar robot links;
    # point_to_point is the fallback for scenes without normals; "none" skips ICP.
    icp: str = "point_to_plane"
    icp_max_iterations: int = 30
    # ICP correspondence distances: icp_coarse_factor x d_th, then d_th, then icp_fine_factor x
    # the fine clouds' resolution: a wide first pass pulls in link ends still a few cm off after
    # the coarse refinement, the last pass fits at the fine grid's scale.
    icp_coarse_factor: float = 2.0
    icp_fine_factor: float = 3.0
    # Which cloud the ICP pairs are drawn from. "final_scene_to_model": the wide passes pair
    # model points with the scene (they pull a pose some cm off in), the passes at
    # icp_fine_factor pair every scene point near the model with its nearest model point, measured
    # along the model's normal; "scene_to_model": every pass so; "model_to_scene": every pass from
    # the model. Pairs from a complete model into a one-sided scan are biased towards the
    # scanner: its hidden faces snap onto the nearest visible points.
    icp_pairs: str = "final_scene_to_model"
    # The wide ICP passes (before the final ones, with final_scene_to_model) use about this many
    # model points, an evenly strided subsample.
    icp_wide_points: int = 3000
    # ... and stop when an update moves no point by more than this (metres): the final passes
    # converge to a micrometre from wherever they start.
    icp_wide_tolerance: float = 1e-4
    # An extra last pass at this many fine resolutions (0: none).
    icp_final_factor: float = 0.0
    # The fine scene is cropped to the placed model's bounding box grown by this many d_th.
    crop_margin_factor: float = 2.0
    # Final overlap is measured on the fine clouds (d_th = overlap_factor x fine resolution).
    # A fit is kept when its overlap is at least min_overlap_explained and its unexplained_ratio
    # (the scene points within explain_band_factor x d_th of the placed fine model but farther
    # than d_th from it, per scene point within d_th) is at most
    #     max_unexplained + unexplained_slope x (overlap - min_overlap_explained).
    # A real robot has little beside its surface (pedestal rims, a cable, scanner noise), and the
    # more of it the scan shows the more clutter beside it is tolerated; a small arm laid on a
    # larger robot, or a copy fitted across two objects, has the rest of that object there at any
    # overlap. One bound continuous in the overlap: a fixed overlap above which a fit is kept on
    # overlap alone put a knife edge under false fits of overlap 0.35-0.4, which harmless input
    # changes (a LAS offset, a point-cloud model) moved across it. Chosen on val splits only
    # (scripts/filter_fit_stats.py; UR10, xArm7, single station, rough scanner): the previous
    # bound at low overlaps, where the rough scanner's mixed pixels put real robots' ratios near
    # it, and the slope that keeps every real robot of higher overlap while rejecting every false
    # fit (docs/BENCHMARKS.md has the margins).
    min_overlap_explained: float = 0.15
    explain_band_factor: float = 6.0
    # Scene points less than this many d_th above the placed model's lowest point (along its base
    # axis) are its mount, not unexplained: a pedestal's top, a wall plate, run right along a base
    # that stands on them, and a small arm's whole band is mostly its pedestal. 0 counts them.
    mount_clearance_factor: float = 1.0
    max_unexplained: float = 0.3
    unexplained_slope: float = 0.75
    # Fits with at least this overlap are kept on overlap alone (no explained-scene check); the
    # default 1 applies the check at every overlap.
    min_overlap: float = 1.0
    # Reject an instance when more than this fraction of its scene inliers already belong to a
    # better instance (a second fit of the same robot, flipped or shifted along a link).
    max_shared: float = 0.5
    # Up to this many fits (by overlap) rejected only by the explained-scene bound go out as
    # ``candidates``: an arm whose joints stand otherwise than in the model file is such a fit (the
    # rigid model covers part of it, the rest of the arm lies beside it), and the articulate stage
    # judges it again by the same bound with its joints fitted. 0: none.
    max_candidates: int = 8
    workers: int = non_key(2)


def _check(config: FilterOptimizeConfig, model: PointCloud, scene: PointCloud, model_fine: PointCloud,
           scene_fine: PointCloud) -> None:
    if config.icp not in ICP_METHODS:
        raise ValueError(f"filter_optimize.icp must be one of {ICP_METHODS}, got {config.icp!r}")
    if config.overlap_distance not in OVERLAP_DISTANCES:
        raise ValueError(f"filter_optimize.overlap_distance must be one of {OVERLAP_DISTANCES}, got {config.overlap_distance!r}")
    if config.overlap_distance == "plane" and (scene.normals is None or scene_fine.normals is None):
        raise ValueError("filter_optimize: overlap_distance plane needs scene and scene_fine normals; run preprocess or "
                         "set overlap_distance: point")
    if config.icp_pairs not in ICP_PAIRS:
        raise ValueError(f"filter_optimize.icp_pairs must be one of {ICP_PAIRS}, got {config.icp_pairs!r}")
    if not 0 <= config.min_overlap_explained <= 1:
        raise ValueError(f"filter_optimize.min_overlap_explained must be in [0, 1], got {config.min_overlap_explained}")
    if config.explain_band_factor <= 1 or config.max_unexplained < 0 or config.unexplained_slope < 0:
        raise ValueError(f"filter_optimize: need explain_band_factor > 1, max_unexplained >= 0 and unexplained_slope >= 0, "
                         f"got {config.explain_band_factor}, {config.max_unexplained} and {config.unexplained_slope}")
    if not 0 <= config.refine_max_shared <= 1:
        raise ValueError(f"filter_optimize.refine_max_shared must be in [0, 1] (1 refines every survivor), "
                         f"got {config.refine_max_shared}")
    if not 0 < config.theta <= 1:
        raise ValueError(f"filter_optimize.theta must be in (0, 1], got {config.theta}")
    for name, cloud in (("model", model), ("scene", scene), ("model_fine", model_fine), ("scene_fine", scene_fine)):
        if len(cloud) < 3:
            raise ValueError(f"filter_optimize: the {name} cloud has {len(cloud)} points; need >= 3 (check preprocess)")
    if config.icp == "point_to_plane" and scene_fine.normals is None:
        raise ValueError("filter_optimize: icp point_to_plane needs scene_fine normals; run preprocess or set icp: point_to_point")


class _Overlap:
    """Overlap of a placed model with a scene, on fixed clouds (local frames)."""

    def __init__(self, model_points: np.ndarray, scene_points: np.ndarray, distance: float, workers: int,
                 tree: cKDTree | None = None, scene_normals: np.ndarray | None = None) -> None:
        self.model = model_points
        self.scene = scene_points
        self.tree = cKDTree(scene_points) if tree is None else tree
        self.distance = distance
        self.workers = workers
        # (M, 3) scene normals: distances along them (overlap_distance=plane); None: point distances.
        self.normals = scene_normals

    def _query(self, placed: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
        """(K,) distances of placed points (K, 3) to the scene (inf beyond ``distance``) and nearest rows."""
        reach = distance if self.normals is None else PLANE_REACH * distance
        d, nearest = self.tree.query(placed, k=1, distance_upper_bound=reach, workers=self.workers)
        if self.normals is None:
            return d, nearest
        rows = np.flatnonzero(np.isfinite(d))
        along = np.full(len(d), np.inf)
        along[rows] = np.abs(np.einsum("ij,ij->i", placed[rows] - self.scene[nearest[rows]], self.normals[nearest[rows]]))
        return np.where(along <= distance, along, np.inf), nearest

    def pairs(self, transform: np.ndarray, distance: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(model rows, scene rows, distances) of model points within ``distance`` of the scene."""
        distance = self.distance if distance is None else distance
        d, nearest = self._query(transform_points(transform, self.model), distance)
        hit = np.isfinite(d)
        return np.flatnonzero(hit), nearest[hit], d[hit]

    def ratio(self, transform: np.ndarray) -> float:
        return len(self.pairs(transform)[0]) / len(self.model)

    def ratios(self, transforms: np.ndarray, batch_points: int = 1 << 20) -> np.ndarray:
        """(H,) overlap of each of (H, 4, 4) transforms: one tree query per batch of hypotheses."""
        per_batch = max(1, batch_points // max(len(self.model), 1))
        out = []
        for start in range(0, len(transforms), per_batch):
            chunk = np.asarray(transforms[start:start + per_batch], np.float64)
            # p R^T + t as transform_points does, one matrix product per hypothesis (einsum's broadcast loop is far slower)
            placed = self.model @ chunk[:, :3, :3].transpose(0, 2, 1) + chunk[:, None, :3, 3]
            d, _ = self._query(placed.reshape(-1, 3), self.distance)
            out.append(np.isfinite(d).reshape(len(chunk), -1).sum(axis=1) / len(self.model))
        return np.concatenate(out) if out else np.zeros(0)


def _suppress(transforms: np.ndarray, order: np.ndarray, add_points: np.ndarray, radius: float, theta: float) -> list[int]:
    """Greedy duplicate suppression in ``order``: keep a hypothesis unless sim >= theta to a kept one.

    ADD is at least the distance between the two placements of the points' centroid (the mean of
    the distances is at least the distance of the means), so only kept hypotheses whose centroid
    lies within (1 - theta) x radius need the exact ADD: the result is the same, without the
    quadratic cost when hypotheses are many and spread over the scene.
    """
    centroid = add_points.mean(axis=0)
    placed = np.einsum("hij,j->hi", transforms[:, :3, :3], centroid) + transforms[:, :3, 3]
    reach = (1.0 - theta) * radius
    kept: list[int] = []
    for i in order:
        if kept:
            near = np.asarray(kept)[np.linalg.norm(placed[kept] - placed[i], axis=1) <= reach + 1e-12]
            if len(near):
                add = pairwise_add(transforms[[i]], transforms[near], add_points)[0]
                if (1.0 - add / radius >= theta).any():
                    continue
        kept.append(int(i))
    return kept


def _refine_inliers(transform: np.ndarray, overlap: _Overlap, config: FilterOptimizeConfig) -> np.ndarray:
    """Weighted Kabsch on NN pairs within a geometrically shrinking threshold."""
    steps = max(config.refine_iterations, 1)
    start = max(config.refine_start_factor, 1.0) * overlap.distance
    for step in range(steps):
        threshold = start * (overlap.distance / start) ** (step / max(steps - 1, 1))
        rows, scene_rows, d = overlap.pairs(transform, threshold)
        if len(rows) < 3:
            break
        # Tukey-like weights: pairs near the threshold are probably clutter or the wrong surface.
        weights = (1.0 - (d / threshold) ** 2) ** 2 + 1e-6
        transform = kabsch(overlap.model[rows], overlap.scene[scene_rows], weights)
    return transform


def _distinct_fits(scene_rows: list[np.ndarray], ratios: np.ndarray, n_scene: int, max_shared: float) -> np.ndarray:
    """(K,) ascending indices of the fits to refine further: greedily in descending ``ratios`` (H,)
    (stable), a fit is dropped when more than ``max_shared`` of its scene inliers ``scene_rows``
    (H arrays of rows into a scene of ``n_scene`` points) are claimed by fits kept before it; a
    kept fit claims its inliers."""
    claimed = np.zeros(n_scene, bool)
    keep = []
    for i in np.argsort(-ratios, kind="stable"):
        rows = scene_rows[i]
        if len(rows) and claimed[rows].mean() > max_shared:
            continue
        claimed[rows] = True
        keep.append(int(i))
    return np.sort(np.asarray(keep, np.int64))


def _icp(transform_fine: np.ndarray, model_fine: np.ndarray, slab: BoxCrop, tree: cKDTree, scene_normals: np.ndarray | None,
         distances: list[float], config: FilterOptimizeConfig, tolerance: float = 1e-6) -> np.ndarray:
    """ICP of the fine model onto the fine scene around the placed model (local frames), pairs
    from the model (:func:`plugins.lib.icp.icp_model_to_scene`).

    slab, tree: crops and a KD-tree of the whole fine scene, built once per stage call; a scene
    with fewer than 10 points in the placed model's box grown by crop_margin_factor x the widest
    distance leaves the pose as it is.
    """
    placed = transform_points(transform_fine, model_fine)
    margin = config.crop_margin_factor * distances[0]
    if len(slab.rows(placed.min(axis=0) - margin, placed.max(axis=0) + margin)) < 10:
        return transform_fine
    normals = None if config.icp == "point_to_point" else scene_normals
    return icp_model_to_scene(transform_fine, model_fine, slab.points, tree, normals, distances, config.icp_max_iterations,
                              config.icp, config.workers, tolerance)


def _scene_support(transform_fine: np.ndarray, model_tree: cKDTree, slab: BoxCrop, distance: float, workers: int) -> int:
    """How many scene points (M, 3) lie within ``distance`` of the model placed by ``transform_fine``."""
    near = slab.near_model(transform_fine, model_tree, distance)
    d, _ = model_tree.query(transform_points(invert_transform(transform_fine), near), k=1,
                            distance_upper_bound=distance, workers=workers)
    return int(np.isfinite(d).sum())


def _plane_rms(transform_fine: np.ndarray, model_tree: cKDTree, model_fine: np.ndarray, model_normals: np.ndarray | None,
               slab: BoxCrop, distance: float, workers: int) -> float:
    """RMS distance (metres) of the scene points within ``distance`` of the placed model to its
    surface: along the nearest model point's normal (its plain distance without normals). Unlike
    the model-side pair distances it does not grow with the point spacing, only with the noise
    and the misfit. NaN when no scene point is that close."""
    near = slab.near_model(transform_fine, model_tree, distance)
    moved = transform_points(invert_transform(transform_fine), near)
    d, nearest = model_tree.query(moved, k=1, distance_upper_bound=distance, workers=workers)
    hit = np.isfinite(d)
    if not hit.any():
        return float("nan")
    if model_normals is None:
        return float(np.sqrt(np.mean(d[hit] ** 2)))
    along = np.einsum("ij,ij->i", moved[hit] - model_fine[nearest[hit]], model_normals[nearest[hit]])
    return float(np.sqrt(np.mean(along**2)))


def _icp_scene_to_model(transform_fine: np.ndarray, model_tree: cKDTree, model_fine: np.ndarray,
                        model_normals: np.ndarray | None, slab: BoxCrop, distances: list[float],
                        config: FilterOptimizeConfig) -> np.ndarray:
    """ICP pairing every scene point near the placed model with its nearest model point
    (:func:`plugins.lib.icp.icp_scene_to_model`: unbiased on a one-sided scan). model_tree:
    KD-tree of model_fine (N, 3) in its local frame; slab: crops of the fine scene."""
    near = slab.near_model(transform_fine, model_tree, max(distances))
    if len(near) < 10:
        return transform_fine
    return icp_scene_to_model(transform_fine, near, model_tree, model_fine, model_normals, distances,
                              config.icp_max_iterations, config.icp, config.workers)


@stage(
    "filter_optimize",
    version="5",
    inputs={"hypotheses": InstanceHypotheses, "model": PointCloud, "scene": PointCloud,
            "model_fine": PointCloud, "scene_fine": PointCloud},
    outputs={"registrations": Registrations, "candidates": Registrations},
    config=FilterOptimizeConfig,
)
def filter_optimize(config: FilterOptimizeConfig, hypotheses: InstanceHypotheses, model: PointCloud, scene: PointCloud,
                    model_fine: PointCloud, scene_fine: PointCloud) -> dict:
    """Merge duplicate hypotheses, refine the rest, keep those that overlap the scene.

    hypotheses: (H, 4, 4) world-frame model-to-scene transforms from any estimator.
    model/scene: coarse clouds (overlap, ranking, inlier refinement); model_fine/scene_fine: ICP.
    Returns registrations (world frame) sorted by score in [0, 1] descending: the final overlap
    times fit_quality (the scene points' RMS distance to the model surface against the scan's
    noise, ops.surface_noise); overlap, inlier_counts and rmse (metres) are measured on the fine
    clouds: model_fine points within overlap_factor x fine resolution of scene_fine, and the RMS
    distance of those pairs. candidates: the fits rejected only because the scene around them is
    not explained (at most max_candidates, by overlap, their score the overlap), same fields.
    """
    _check(config, model, scene, model_fine, scene_fine)
    if len(hypotheses) == 0:
        return {"registrations": Registrations.empty(), "candidates": Registrations.empty()}
    model_points = model.points.astype(np.float64)
    scene_points = scene.points.astype(np.float64)
    scene_tree = cKDTree(scene_points)
    resolution = config.resolution if config.resolution > 0 else ops.point_resolution(scene_points, tree=scene_tree)
    d_th = config.overlap_factor * resolution
    radius = model_diameter(model_points)
    if radius <= 0:
        raise ValueError("filter_optimize: the model's points all coincide; wire preprocess.model_coarse as model")
    add_points = model_points[np.linspace(0, len(model_points) - 1, min(ADD_POINTS, len(model_points))).astype(np.int64)]
    plane = config.overlap_distance == "plane"
    overlap = _Overlap(model_points, scene_points, d_th, config.workers, scene_tree,
                       scene.normals.astype(np.float64) if plane else None)

    # 1-2: rank by overlap, suppress duplicates, in the coarse clouds' local frames.
    local = world_to_local(hypotheses.transforms, model.origin, scene.origin)
    ratios = overlap.ratios(local)
    order = np.lexsort((-hypotheses.scores, -ratios))  # overlap first, estimator score breaks ties
    # A hypothesis this far from the scene before any refinement (half the gate after it) is hopeless.
    order = order[ratios[order] >= 0.5 * config.refine_min_overlap]
    kept = _suppress(local, order, add_points, radius, config.theta)[: config.max_hypotheses]

    # 3: refine each survivor (coarse inlier refinement, then ICP in the fine clouds' frames).
    fine_model = model_fine.points.astype(np.float64)
    fine_scene = scene_fine.points.astype(np.float64)
    fine_normals = None if scene_fine.normals is None else scene_fine.normals.astype(np.float64)
    fine_model_normals = None if model_fine.normals is None else model_fine.normals.astype(np.float64)
    model_tree = cKDTree(fine_model)
    fine_tree, slab = cKDTree(fine_scene), BoxCrop(fine_scene)
    wide_stride = max(1, len(fine_model) // max(config.icp_wide_points, 1))
    fine_resolution = ops.point_resolution(fine_scene, tree=fine_tree)
    fine_distance = config.icp_fine_factor * fine_resolution
    # Final overlap is judged on the fine clouds: at the coarse grid's d_th (~6 cm) a model placed
    # on a similar robot or on clutter still "overlaps" 40 %, at the fine grid's it does not.
    fine_overlap = _Overlap(fine_model, fine_scene, config.overlap_factor * fine_resolution, config.workers, fine_tree,
                            fine_normals if plane else None)
    # 3a: the cheap coarse refinement of every survivor, then the gate and the second fits out.
    coarse = [_refine_inliers(local[i], overlap, config) for i in kept]
    coarse_pairs = [overlap.pairs(transform) for transform in coarse]
    coarse_ratios = np.array([len(rows) / len(model_points) for rows, _, _ in coarse_pairs])
    passing = np.flatnonzero(coarse_ratios >= config.refine_min_overlap) if config.refine_min_overlap > 0 \
        else np.arange(len(coarse))
    passing = passing[_distinct_fits([np.unique(coarse_pairs[i][1]) for i in passing], coarse_ratios[passing],
                                     len(scene_points), config.refine_max_shared)]

    # 3b: ICP of the rest, in the fine clouds' frames.
    refined = []
    for i in passing:
        transform = coarse[i]
        if config.icp != "none":
            fine_before = world_to_local(local_to_world(transform, model.origin, scene.origin), model_fine.origin,
                                         scene_fine.origin)
            schedule = [config.icp_coarse_factor * d_th, d_th, max(fine_distance, 1e-6)]
            final = [max(fine_distance, 1e-6)] + ([config.icp_final_factor * fine_resolution]
                                                  if config.icp_final_factor > 0 else [])
            if config.icp_pairs == "model_to_scene":
                fine = _icp(fine_before, fine_model, slab, fine_tree, fine_normals, schedule, config)
            elif config.icp_pairs == "scene_to_model":
                fine = _icp_scene_to_model(fine_before, model_tree, fine_model, fine_model_normals, slab,
                                           schedule[:2] + final, config)
            else:
                # The wide passes only pull the pose in: a fixed subsample of the model does that
                # as well at a fraction of the queries; the final passes use every point.
                fine = _icp(fine_before, fine_model[::wide_stride], slab, fine_tree, fine_normals, schedule[:2], config,
                            tolerance=config.icp_wide_tolerance)
                fine = _icp_scene_to_model(fine, model_tree, fine_model, fine_model_normals, slab, final, config)
            # ICP can slide onto a neighbouring object; keep it only if the support does not drop.
            # Pairs from the scene are judged by the scene points they explain: the model-side
            # overlap rewards the biased pose that pairs from the model converge to.
            if config.icp_pairs == "model_to_scene":
                better = fine_overlap.ratio(fine) >= fine_overlap.ratio(fine_before)
            else:
                better = _scene_support(fine, model_tree, slab, fine_overlap.distance, config.workers) >= \
                    _scene_support(fine_before, model_tree, slab, fine_overlap.distance, config.workers)
            if better:
                transform = world_to_local(local_to_world(fine, model_fine.origin, scene_fine.origin), model.origin,
                                           scene.origin)
        refined.append(transform)
    refined_array = np.array(refined).reshape(-1, 4, 4)

    # 4: re-rank, re-check duplicates, reject low overlap and fits on already claimed points.
    fine_local = world_to_local(local_to_world(refined_array, model.origin, scene.origin), model_fine.origin, scene_fine.origin)
    final_ratios = fine_overlap.ratios(fine_local)
    order = np.argsort(-final_ratios, kind="stable")
    survivors = _suppress(refined_array, order, add_points, radius, config.theta)
    claimed = np.zeros(len(fine_scene), bool)
    out_t, out_overlap, out_rmse, out_counts, out_quality = [], [], [], [], []
    candidates = []
    noise = ops.surface_noise(fine_scene, fine_overlap.tree, workers=config.workers)
    for i in survivors:
        if final_ratios[i] < min(config.min_overlap, config.min_overlap_explained):
            continue
        if final_ratios[i] < config.min_overlap:
            placed, band = transform_points(fine_local[i], fine_model), config.explain_band_factor * fine_overlap.distance
            around = slab.points[slab.rows(placed.min(axis=0) - band, placed.max(axis=0) + band)]
            ratio = unexplained_ratio(placed, around, fine_overlap.distance, band, fine_local[i][:3, 2],
                                      config.mount_clearance_factor * fine_overlap.distance)
            if ratio > max_unexplained_at(final_ratios[i], config):
                if len(candidates) < config.max_candidates and final_ratios[i] >= config.min_overlap_explained:
                    candidates.append(i)
                continue
        rows, scene_rows, d = fine_overlap.pairs(fine_local[i])
        scene_rows = np.unique(scene_rows)
        if len(scene_rows) == 0 or claimed[scene_rows].mean() > config.max_shared:
            continue
        claimed[scene_rows] = True
        out_t.append(local_to_world(refined_array[i], model.origin, scene.origin))
        out_overlap.append(final_ratios[i])
        out_rmse.append(float(np.sqrt(np.mean(d**2))))
        out_counts.append(len(rows))
        out_quality.append(fit_quality(_plane_rms(fine_local[i], model_tree, fine_model, fine_model_normals, slab,
                                                  fine_overlap.distance, config.workers), noise))
    candidate_out = _candidates(candidates, refined_array, fine_local, final_ratios, fine_overlap, model, scene)
    if not out_t:
        return {"registrations": Registrations.empty(), "candidates": candidate_out}
    # A fit's confidence: how much of the model the scan shows, discounted by how far its
    # residual lies above the scan's noise (on a coarse scan any placement "overlaps").
    scores = np.clip(np.array(out_overlap) * np.array(out_quality), 0.0, 1.0)
    order = np.argsort(-scores, kind="stable")
    return {"registrations": Registrations(np.array(out_t)[order], scores[order], np.array(out_overlap)[order],
                                           np.array(out_rmse)[order], np.array(out_counts, np.int64)[order]),
            "candidates": candidate_out}


def _candidates(rows: list[int], refined: np.ndarray, fine_local: np.ndarray, ratios: np.ndarray,
                fine_overlap: _Overlap, model: PointCloud, scene: PointCloud) -> Registrations:
    """The fits ``rows`` of ``refined`` (coarse-local (R, 4, 4)) as world-frame Registrations, scored
    by their fine overlap."""
    if not rows:
        return Registrations.empty()
    pairs = [fine_overlap.pairs(fine_local[i]) for i in rows]
    return Registrations(local_to_world(refined[rows], model.origin, scene.origin), ratios[rows], ratios[rows],
                         np.array([float(np.sqrt(np.mean(d**2))) if len(d) else 0.0 for _, _, d in pairs]),
                         np.array([len(r) for r, _, _ in pairs], np.int64))
