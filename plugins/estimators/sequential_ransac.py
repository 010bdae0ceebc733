"""The ``sequential_ransac`` stage: learning-free multi-instance estimation.

Repeatedly: fit the best rigid motion to the remaining correspondences by locally sampled,
batched RANSAC; record it; remove every correspondence whose scene point lies on the model
placed at that motion (so the instance is not found again). Stops when the best motion explains
fewer than ``min_inliers`` correspondences, or after ``max_instances``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import local_to_world, model_diameter, transform_points
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops

from . import sampling


@dataclass
class SequentialRansacConfig:
    # Point spacing (metres) the distance thresholds scale with; 0 = measured median NN spacing
    # of the scene (about the coarse voxel size).
    resolution: float = 0.0
    # A correspondence is an inlier within inlier_factor x resolution: FPFH matches land on the
    # right voxel at best, so their error is about one voxel, plus noise.
    inlier_factor: float = 2.0
    # Triplets per round. Partners are drawn among the anchor's edge-compatible neighbours, so an
    # instance with 15 inliers among 2000 correspondences still gets a few dozen all-inlier
    # triplets out of 10000 (anchors are queried once each, which keeps a round cheap).
    samples_per_round: int = 10000
    # Partners are drawn within sample_radius_factor x model diameter of the anchor in the scene:
    # wide triangles give well-conditioned rotations; a smaller ball keeps partners on the
    # anchor's instance when instances stand close together.
    sample_radius_factor: float = 0.5
    # Edge-length consistency |p_a - p_b| ~ |q_a - q_b| within edge_tolerance_factor x inlier threshold.
    edge_tolerance_factor: float = 1.0
    # Triplet edges shorter than min_edge_factor x model diameter are rejected (ill-conditioned).
    min_edge_factor: float = 0.08
    # Hypotheses are ranked on probe_size random correspondences, the best rescore_top on all.
    probe_size: int = 4000
    rescore_top: int = 24
    # The verify_top best-supported hypotheses are refined and compared by geometric overlap
    # (fraction of the placed model on the scan's surface), which self-similar links cannot fool.
    verify_top: int = 8
    refine_iterations: int = 10
    # Stop when the best motion has fewer inliers than this. A scanned UR10 at 0.03 m voxels has
    # 600-1000 points and 15-300 correct FPFH matches; chance alignments of clutter reach ~10.
    min_inliers: int = 12
    max_instances: int = 16
    # Correspondences whose scene point is within removal_factor x resolution of the placed
    # model are removed after each round (the instance's surface, not only its inliers).
    removal_factor: float = 2.0
    # A round whose best motion fails is retried this many times with fresh samples before
    # stopping: one unlucky batch must not end the search.
    retries: int = 1
    seed: int = 0
    workers: int = non_key(2)


def _check(config: SequentialRansacConfig, correspondences, model: PointCloud, scene: PointCloud) -> None:
    if len(model) < 3 or len(scene) < 3:
        raise ValueError("sequential_ransac: model and scene need >= 3 points each (check preprocess)")
    for name, index, cloud in (("model", correspondences.model_rows, model), ("scene", correspondences.scene_rows, scene)):
        if len(index) and (index.min() < 0 or index.max() >= len(cloud)):
            raise ValueError(
                f"sequential_ransac: correspondences.{name}_rows points outside the {name} cloud "
                f"({len(cloud)} points); wire the same clouds that the matching stage used"
            )
    if config.min_inliers < 3:
        raise ValueError(f"sequential_ransac.min_inliers must be >= 3 (a rigid motion needs 3), got {config.min_inliers}")
    if config.samples_per_round < 1 or config.max_instances < 1:
        raise ValueError("sequential_ransac.samples_per_round and max_instances must be >= 1")


@stage(
    "sequential_ransac",
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=SequentialRansacConfig,
)
def sequential_ransac(
    config: SequentialRansacConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud
) -> dict:
    """Instance hypotheses from putative correspondences by sequential, locally sampled RANSAC.

    model: the CAD model's cloud (N points), scene: the scan's cloud (M points), correspondences index them.
    Returns H world-frame transforms (H may exceed the instance count), scores = fraction of the
    placed model's points within the inlier threshold of the scene (in [0, 1]), inlier_counts = supporting correspondences.
    """
    _check(config, correspondences, model, scene)
    rng = np.random.default_rng(config.seed)
    resolution = config.resolution if config.resolution > 0 else ops.point_resolution(scene.points)
    diameter = model_diameter(model.points)
    threshold = config.inlier_factor * resolution
    model_points = model.points.astype(np.float64)
    model_all = model_points[correspondences.model_rows]
    scene_all = scene.points.astype(np.float64)[correspondences.scene_rows]
    active = np.ones(len(correspondences), bool)
    scene_tree = cKDTree(scene.points.astype(np.float64))
    model_probe = model_points[np.linspace(0, len(model_points) - 1, min(1000, len(model_points))).astype(np.int64)]

    transforms, scores, counts = [], [], []
    failures = 0
    while len(transforms) < config.max_instances and active.sum() >= config.min_inliers:
        index = np.flatnonzero(active)
        model_corr, scene_corr = model_all[index], scene_all[index]
        tree = cKDTree(scene_corr)
        candidates, _ = sampling.generate_hypotheses(
            rng, model_corr, scene_corr, config.samples_per_round, config.sample_radius_factor * diameter,
            config.edge_tolerance_factor * threshold, config.min_edge_factor * diameter, tree,
        )
        leaders, support = sampling.leading_hypotheses(candidates, model_corr, scene_corr, threshold, rng, config.probe_size,
                                                       config.rescore_top)
        leaders = leaders[support >= config.min_inliers][: config.verify_top]
        transform, inliers = (None, None)
        if len(leaders):
            # Refine the best-supported few on their inliers, then let the scan decide: the one that
            # puts most of the model on the scene's surface wins.
            refined = [sampling.refine_on_inliers(candidates[i], model_corr, scene_corr, threshold, config.refine_iterations)
                       for i in leaders]
            stack = np.array([t for t, _ in refined])
            overlap = sampling.geometric_overlap(stack, model_probe, scene_tree, threshold, config.workers)
            support_refined = np.array([m.sum() for _, m in refined])
            pick = int(np.lexsort((-support_refined, -overlap))[0])
            transform, inliers = refined[pick]
        if transform is None or inliers.sum() < config.min_inliers:
            failures += 1
            if failures > config.retries:
                break
            continue
        failures = 0
        transforms.append(transform)
        counts.append(int(inliers.sum()))
        # Explained = on the placed model's surface: this also removes the instance's outlier
        # matches, which would otherwise seed near-duplicate hypotheses in later rounds.
        placed = cKDTree(transform_points(transform, model_points))
        near, _ = placed.query(scene_corr, k=1, distance_upper_bound=config.removal_factor * resolution, workers=config.workers)
        explained = np.isfinite(near) | inliers
        covered, _ = scene_tree.query(transform_points(transform, model_points), k=1, distance_upper_bound=threshold,
                                      workers=config.workers)
        scores.append(float(np.isfinite(covered).mean()))
        active[index[explained]] = False

    local = np.array(transforms).reshape(-1, 4, 4)
    world = local_to_world(local, model.origin, scene.origin) if len(local) else local
    scores_array = np.array(scores, np.float64)
    return {"hypotheses": InstanceHypotheses(world, scores_array, np.array(counts, np.int64))}
