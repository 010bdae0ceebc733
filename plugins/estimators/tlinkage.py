"""The ``tlinkage`` stage: T-linkage (Magri & Fusiello, CVPR 2014) for rigid motions.

1. Hypotheses: rigid motions from spatially local minimal samples (three correspondences; the
   2nd and 3rd drawn among the 1st's edge-compatible scene neighbours, ``sampling.generate_hypotheses``).
2. Preference vectors: correspondence c votes for hypothesis h with exp(-r_ch / tau) when its
   residual r_ch < cutoff_factor x tau, 0 otherwise (the soft votes of T-linkage).
3. Agglomerative clustering with the Tanimoto distance
   d(p, q) = 1 - <p, q> / (|p|^2 + |q|^2 - <p, q>): the two closest clusters merge, the merged
   cluster's preference is the element-wise minimum of theirs, until every distance is 1
   (no two clusters prefer a common hypothesis).
4. Outlier rejection: clusters with fewer than ``min_cluster_size`` members are outliers.
5. One motion per cluster: least squares (Kabsch) on its members, then inlier re-selection.

Two reductions keep it tractable on thousands of correspondences, neither of which changes the
clustering of the inliers: hypotheses preferred by fewer than ``min_hypothesis_support``
correspondences are dropped (they link only their own sample), and correspondences that prefer no
hypothesis are outliers from the start (their Tanimoto distance to everything is 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common
from . import sampling

NAME = "tlinkage"


@dataclass
class TLinkageConfig:
    # Point spacing (metres) the thresholds scale with; 0 = the scene's measured median NN spacing.
    resolution: float = 0.0
    # Inlier distance of a correspondence to a fitted motion (final fit): inlier_factor x resolution.
    inlier_factor: float = 2.0
    # Soft-vote scale tau = tau_factor x resolution; votes are cut at cutoff_factor x tau
    # (T-linkage's 5 tau).
    tau_factor: float = 0.5
    cutoff_factor: float = 5.0
    # Minimal samples drawn (local, edge-compatible triplets as in sequential_ransac).
    num_hypotheses: int = 6000
    sample_radius_factor: float = 0.5     # x model diameter: partner ball around the anchor
    edge_tolerance_factor: float = 1.0    # x inlier threshold: edge-length consistency of a triplet
    min_edge_factor: float = 0.08         # x model diameter: shortest triplet edge
    # Hypotheses preferred by fewer correspondences than this are dropped before clustering.
    min_hypothesis_support: int = 6
    # At most this many hypotheses (the best supported) enter the preference matrix.
    max_hypotheses: int = 3000
    # Clusters with fewer members are outliers.
    min_cluster_size: int = 8
    refine_iterations: int = 10
    # Final motions closer than this x model diameter (ADD) are one instance (the better supported stays).
    duplicate_factor: float = 0.05
    max_instances: int = 32
    # At most this many correspondences (the best matching scores) are clustered: the linkage keeps a
    # dense (C, C) distance matrix (4000: 128 MB).
    max_correspondences: int = 4000
    seed: int = 0
    workers: int = non_key(2)


def _check(config: TLinkageConfig) -> None:
    for name in ("tau_factor", "cutoff_factor", "sample_radius_factor", "edge_tolerance_factor"):
        common.require(NAME, getattr(config, name) > 0, f"{name} must be > 0, got {getattr(config, name)}")
    common.require(NAME, config.num_hypotheses >= 1, "num_hypotheses must be >= 1")
    common.require(NAME, config.min_cluster_size >= 3, f"min_cluster_size must be >= 3 (a rigid motion needs 3), "
                                                       f"got {config.min_cluster_size}")
    common.require(NAME, config.max_instances >= 1 and config.max_hypotheses >= 1,
                   "max_instances and max_hypotheses must be >= 1")


def preference_matrix(transforms: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray, tau: float,
                      cutoff: float) -> np.ndarray:
    """(C, H) float32 soft votes exp(-r / tau) for r < cutoff, else 0."""
    residual = np.sqrt(common.squared_residuals(transforms, model_corr, scene_corr)).T
    return np.where(residual < cutoff, np.exp(-residual / tau), 0.0).astype(np.float32)


def tanimoto_linkage(preferences: np.ndarray) -> np.ndarray:
    """Agglomerative clustering of the rows of ``preferences`` (K, H) with the Tanimoto distance.

    Repeatedly merges the closest pair of clusters (lowest index first on ties); a merged cluster's
    preference vector is the element-wise minimum of the two. Stops when no two clusters are at
    distance < 1. Returns (K,) int64 cluster labels 0..L-1 (in order of first member).

    A dense (K, K) distance matrix with a cached nearest neighbour per row: each merge costs one
    (K, H) mat-vec plus a rescan of the rows whose nearest neighbour was one of the merged pair.
    """
    vectors = np.asarray(preferences, np.float64).copy()
    count = len(vectors)
    parent = np.arange(count)
    if count < 2:
        return np.zeros(count, np.int64)
    norms = (vectors * vectors).sum(axis=1)
    gram = vectors @ vectors.T
    denominator = norms[:, None] + norms[None] - gram
    distance = np.where(denominator > 0, 1.0 - gram / np.where(denominator > 0, denominator, 1.0), 1.0)
    np.fill_diagonal(distance, np.inf)
    active = np.ones(count, bool)
    nearest = np.argmin(distance, axis=1)
    nearest_distance = distance[np.arange(count), nearest]
    while True:
        i = int(np.argmin(nearest_distance))
        if not nearest_distance[i] < 1.0 - 1e-12:
            break
        j = int(nearest[i])
        i, j = min(i, j), max(i, j)
        vectors[i] = np.minimum(vectors[i], vectors[j])
        parent[parent == j] = i
        active[j] = False
        distance[j, :] = np.inf
        distance[:, j] = np.inf
        nearest_distance[j] = np.inf
        # The merged cluster's distances to every active one.
        norm_i = float(vectors[i] @ vectors[i])
        dots = vectors @ vectors[i]
        denominator = norms + norm_i - dots
        row = np.where(denominator > 0, 1.0 - dots / np.where(denominator > 0, denominator, 1.0), 1.0)
        norms[i] = norm_i
        row[~active] = np.inf
        row[i] = np.inf
        distance[i, :] = row
        distance[:, i] = row
        nearest[i] = int(np.argmin(row))
        nearest_distance[i] = row[nearest[i]]
        # Rows whose nearest neighbour was i or j rescan; the others may now have i as nearest.
        stale = np.flatnonzero(active & ((nearest == i) | (nearest == j)))
        stale = stale[stale != i]
        if len(stale):
            nearest[stale] = np.argmin(distance[stale], axis=1)
            nearest_distance[stale] = distance[stale, nearest[stale]]
        closer = active & (row < nearest_distance)
        closer[i] = False
        nearest[closer] = i
        nearest_distance[closer] = row[closer]
    _, labels = np.unique(parent, return_inverse=True)
    return labels.astype(np.int64)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=TLinkageConfig,
)
def tlinkage(config: TLinkageConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> dict:
    """Instance hypotheses by T-linkage: preference vectors over sampled motions, Tanimoto linkage.

    model: the CAD model's cloud, scene: the scan's cloud (local frames relative to their origins), indexed by the
    correspondences. Returns one world-frame motion per cluster of >= min_cluster_size members,
    scores = geometric overlap of the placed model with the scan (in [0, 1]), inlier_counts =
    correspondences within the inlier threshold of the fitted motion.
    """
    _check(config)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor,
                             config.max_correspondences)
    if len(problem) < config.min_cluster_size:
        return common.emit(np.zeros((0, 4, 4)), np.zeros(0), problem)
    rng = np.random.default_rng(config.seed)
    resolution, diameter = problem.resolution, problem.diameter
    tau = config.tau_factor * resolution
    cutoff = config.cutoff_factor * tau
    candidates, _ = sampling.generate_hypotheses(
        rng, problem.model_corr, problem.scene_corr, config.num_hypotheses, config.sample_radius_factor * diameter,
        config.edge_tolerance_factor * problem.threshold, config.min_edge_factor * diameter, cKDTree(problem.scene_corr))
    if len(candidates) == 0:
        return common.emit(np.zeros((0, 4, 4)), np.zeros(0), problem)
    support = sampling.score_hypotheses(candidates, problem.model_corr, problem.scene_corr, cutoff)
    keep = np.flatnonzero(support >= config.min_hypothesis_support)
    keep = keep[np.argsort(-support[keep], kind="stable")][: config.max_hypotheses]
    preferences = preference_matrix(candidates[np.sort(keep)], problem.model_corr, problem.scene_corr, tau, cutoff)
    voters = np.flatnonzero(preferences.any(axis=1))
    if len(voters) < config.min_cluster_size:
        return common.emit(np.zeros((0, 4, 4)), np.zeros(0), problem)
    labels = tanimoto_linkage(preferences[voters])
    sizes = np.bincount(labels)
    transforms, counts = [], []
    for label in np.argsort(-sizes, kind="stable"):
        if sizes[label] < config.min_cluster_size:
            break
        members = voters[labels == label]
        transform, inliers = common.fit_group(members, problem, config.refine_iterations)
        if inliers.sum() < 3:
            continue
        transforms.append(transform)
        counts.append(int(inliers.sum()))
    transforms_array = np.array(transforms).reshape(-1, 4, 4)
    counts_array = np.array(counts, np.int64)
    kept = common.suppress_duplicates(transforms_array, counts_array, problem, config.duplicate_factor)
    kept = kept[: config.max_instances]
    return common.emit(transforms_array[kept], counts_array[kept], problem, config.workers)
