"""The ``ecc`` stage: correspondence clustering after ECC (Tang & Zou, CVPR 2022).

ECC groups the putative correspondences directly, without sampling motions:

1. distance invariance: correspondences i and j are compatible when
   | |p_i - p_j| - |q_i - q_j| | < compat_factor x resolution (a rigid motion preserves
   distances), their scene points lie within the model's reach and are not the same spot;
2. clustering of compatible groups: seeds are taken in order of compatibility degree (how many
   correspondences each is compatible with); a seed's group is itself plus its compatible
   correspondences, shrunk to a near-clique (members compatible with fewer than
   ``clique_ratio`` of the group are dropped, repeatedly); a group of at least
   ``min_cluster_size`` becomes a cluster and its members stop being seeds;
3. one motion per cluster: least squares (Kabsch) on the cluster, inliers re-selected within it;
4. merging: clusters whose motions are the same instance (ADD < merge_factor x model diameter)
   are merged and re-fitted on all correspondences; merged clusters smaller than
   ``min_cluster_size`` inliers are outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import pairwise_add
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common

NAME = "ecc"


@dataclass
class ECCConfig:
    # Point spacing (metres) the thresholds scale with; 0 = the scene's measured median NN spacing.
    resolution: float = 0.0
    # Inlier distance of a correspondence to a fitted motion: inlier_factor x resolution.
    inlier_factor: float = 2.0
    # Distance invariance threshold: compat_factor x resolution.
    compat_factor: float = 2.0
    # Pairs closer than near_factor x resolution in the scene are not evidence (same spot).
    near_factor: float = 2.0
    # Seeds need at least this many compatible correspondences.
    min_degree: int = 8
    max_seeds: int = 1000
    # Group shrinking: a member must be compatible with >= clique_ratio of the other members.
    clique_ratio: float = 0.5
    clique_passes: int = 10
    # Clusters (and merged clusters' inlier sets) smaller than this are outliers.
    min_cluster_size: int = 8
    refine_iterations: int = 10
    # Clusters whose motions are closer than merge_factor x model diameter (ADD) are merged.
    merge_factor: float = 0.1
    # At most this many correspondences (the best matching scores) enter the (C, C) matrix.
    max_correspondences: int = 6000
    max_instances: int = 32
    seed: int = 0  # ECC is deterministic; kept for the common estimator interface
    workers: int = non_key(2)


def _check(config: ECCConfig) -> None:
    for name in ("compat_factor", "merge_factor"):
        common.require(NAME, getattr(config, name) > 0, f"{name} must be > 0, got {getattr(config, name)}")
    common.require(NAME, 0 <= config.clique_ratio <= 1, f"clique_ratio must be in [0, 1], got {config.clique_ratio}")
    common.require(NAME, config.min_cluster_size >= 3, f"min_cluster_size must be >= 3 (a rigid motion needs 3), "
                                                       f"got {config.min_cluster_size}")
    common.require(NAME, config.max_seeds >= 1 and config.max_instances >= 1, "max_seeds and max_instances must be >= 1")


def shrink_to_clique(compatible: np.ndarray, group: np.ndarray, ratio: float, passes: int) -> np.ndarray:
    """Drop members compatible with fewer than ``ratio`` of the other members, until none is (or ``passes``)."""
    for _ in range(passes):
        if len(group) < 2:
            break
        inner = compatible[np.ix_(group, group)].sum(axis=1)
        keep = inner >= ratio * (len(group) - 1)
        if keep.all():
            break
        if not keep.any():
            return group[:0]
        # Drop only the worst-connected half of the failing members per pass: removing members
        # lowers everyone's count, so dropping all of them at once can dissolve a real cluster.
        failing = np.flatnonzero(~keep)
        worst = failing[np.argsort(inner[failing], kind="stable")[: max(1, (len(failing) + 1) // 2)]]
        mask = np.ones(len(group), bool)
        mask[worst] = False
        group = group[mask]
    return group


def merge_clusters(transforms: np.ndarray, problem: common.Problem, factor: float) -> np.ndarray:
    """(K,) labels: connected components of 'ADD < factor x diameter' between cluster motions."""
    if len(transforms) == 0:
        return np.zeros(0, np.int64)
    add = pairwise_add(transforms, transforms, common.probe_points(problem, 256))
    rows, cols = np.nonzero(add < factor * problem.diameter)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(transforms),) * 2)
    return connected_components(graph, directed=False)[1].astype(np.int64)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=ECCConfig,
)
def ecc(config: ECCConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> dict:
    """Instance hypotheses by distance-invariance clustering of the correspondences (ECC-style).

    Returns one world-frame motion per merged cluster, scores = geometric overlap of the placed
    model with the scan (in [0, 1]), inlier_counts = correspondences within the inlier threshold.
    """
    _check(config)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor,
                             config.max_correspondences)
    empty = np.zeros((0, 4, 4))
    if len(problem) < config.min_cluster_size:
        return common.emit(empty, np.zeros(0), problem)
    sigma = config.compat_factor * problem.resolution
    compatible = common.compatibility(problem.model_corr, problem.scene_corr, sigma, problem.diameter + sigma,
                                      config.near_factor * problem.resolution) > 0
    degree = compatible.sum(axis=1)
    order = np.argsort(-degree, kind="stable")
    order = order[degree[order] >= config.min_degree][: config.max_seeds]
    claimed = np.zeros(len(problem), bool)
    clusters = []
    for seed_index in order:
        if claimed[seed_index]:
            continue
        group = np.concatenate([[seed_index], np.flatnonzero(compatible[seed_index] & ~claimed)])
        group = shrink_to_clique(compatible, group, config.clique_ratio, config.clique_passes)
        if len(group) < config.min_cluster_size:
            continue
        transform, inliers = common.fit_group(group, problem, config.refine_iterations, restrict=True)
        if inliers.sum() < config.min_cluster_size:
            continue
        claimed[group] = True
        clusters.append((transform, np.flatnonzero(inliers)))
    if not clusters:
        return common.emit(empty, np.zeros(0), problem)
    labels = merge_clusters(np.array([t for t, _ in clusters]), problem, config.merge_factor)
    transforms, counts = [], []
    for label in range(labels.max() + 1):
        members = np.unique(np.concatenate([m for (_, m), l in zip(clusters, labels) if l == label]))
        transform, inliers = common.fit_group(members, problem, config.refine_iterations)
        if inliers.sum() < config.min_cluster_size:
            continue
        transforms.append(transform)
        counts.append(int(inliers.sum()))
    transforms_array = np.array(transforms).reshape(-1, 4, 4)
    counts_array = np.array(counts, np.int64)
    kept = common.suppress_duplicates(transforms_array, counts_array, problem, config.merge_factor)
    kept = kept[: config.max_instances]
    return common.emit(transforms_array[kept], counts_array[kept], problem, config.workers)
