"""The ``spectral_compat`` stage: PointCLM-style clustering (after Yuan et al., ECCV 2022), learning-free.

PointCLM embeds the correspondences with a contrastively trained network, prunes outliers and
clusters the embeddings spectrally. This variant does **not** use the learned embedding: the
similarity of two correspondences is their spatial compatibility alone. (Until the learned
``pointclm`` stage existed, this stage was called ``pointclm``; its results in older docs are
this method's.)

1. spatial compatibility: s_ij = max(0, 1 - d_ij^2 / sigma^2), d_ij = | |p_i - p_j| - |q_i - q_j| |,
   sigma = compat_factor x resolution (0 beyond the model's reach and for pairs at the same spot);
2. pruning: correspondences compatible (s > 0) with fewer than ``min_degree`` others are outliers;
   of the rest, at most ``max_pruned`` (highest compatibility degree) are kept;
3. spectral clustering: the normalised Laplacian L = I - D^-1/2 W D^-1/2 of the kept ones; the
   number of instances k is the position of the largest gap among its ``max_clusters`` + 1
   smallest eigenvalues (the eigengap heuristic); k-means (seeded) on the row-normalised
   eigenvectors of the k smallest;
4. a RANSAC per cluster (local minimal samples, support counted within the cluster), the best
   motion re-fitted on its inliers; clusters with fewer than ``min_inliers`` are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.linalg import eigh
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common
from . import sampling

NAME = "spectral_compat"


@dataclass
class ClusteringConfig:
    """The fields this stage and the learned PointCLM share: the scale, the compatibility, the
    pruning, the eigengap clustering and the RANSAC per cluster (:func:`check_clustering`)."""

    # Point spacing (metres) the thresholds scale with; 0 = the scene's measured median NN spacing.
    resolution: float = 0.0
    # Inlier distance of a correspondence to a fitted motion: inlier_factor x resolution.
    inlier_factor: float = 2.0
    # Compatibility kernel width sigma = compat_factor x resolution.
    compat_factor: float = 1.5
    # Pairs closer than near_factor x resolution in the scene are not evidence (same spot).
    near_factor: float = 2.0
    # Pruning: a correspondence needs this many compatible partners.
    min_degree: int = 6
    # At most this many correspondences (highest degree) are clustered (dense eigendecomposition).
    max_pruned: int = 1500
    # Eigengap search range for the number of instances.
    max_clusters: int = 24
    kmeans_iterations: int = 50
    # RANSAC per cluster.
    ransac_samples: int = 2000
    sample_radius_factor: float = 0.5
    edge_tolerance_factor: float = 1.0
    min_edge_factor: float = 0.08
    min_inliers: int = 6
    refine_iterations: int = 10
    # Re-fitted motions closer than this x model diameter (ADD) are one instance.
    duplicate_factor: float = 0.05
    seed: int = 0
    workers: int = non_key(2)


@dataclass
class SpectralCompatConfig(ClusteringConfig):
    # At most this many correspondences (the best matching scores) enter the (C, C) matrix.
    max_correspondences: int = 6000


def check_clustering(name: str, config: ClusteringConfig) -> None:
    """The checks of the pruning, clustering and per-cluster RANSAC fields, in estimator ``name``'s
    words (this stage and the learned PointCLM share those fields)."""
    for field in ("compat_factor", "sample_radius_factor", "edge_tolerance_factor"):
        common.require(name, getattr(config, field) > 0, f"{field} must be > 0, got {getattr(config, field)}")
    common.require(name, config.max_clusters >= 1, f"max_clusters must be >= 1, got {config.max_clusters}")
    common.require(name, config.min_inliers >= 3, f"min_inliers must be >= 3 (a rigid motion needs 3), "
                                                  f"got {config.min_inliers}")
    common.require(name, config.max_pruned >= 3 and config.ransac_samples >= 1,
                   "max_pruned must be >= 3 and ransac_samples >= 1")


def spectral_embedding(weights: np.ndarray, max_clusters: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Eigengap number of clusters k and the row-normalised (K, k) embedding of a similarity matrix.

    weights: (K, K) symmetric, non-negative, zero diagonal, every row with a positive sum.
    Returns (k, embedding, the max_clusters + 1 smallest eigenvalues of the normalised Laplacian).
    """
    count = len(weights)
    degree = weights.sum(axis=1)
    scale = 1.0 / np.sqrt(degree)
    normalised = (weights * scale[:, None]) * scale[None, :]
    top = min(max_clusters + 1, count)
    # The largest eigenvalues of D^-1/2 W D^-1/2 are 1 - the smallest of L.
    values, vectors = eigh(normalised.astype(np.float64), subset_by_index=[count - top, count - 1])
    laplacian = 1.0 - values[::-1]
    vectors = vectors[:, ::-1]
    gaps = np.diff(laplacian)  # gaps[k - 1] = lambda_k - lambda_{k-1}: k clusters below the gap
    k = int(np.argmax(gaps[: max_clusters])) + 1 if len(gaps) else 1
    embedding = vectors[:, :k]
    norms = np.linalg.norm(embedding, axis=1, keepdims=True)
    return k, embedding / np.where(norms > 0, norms, 1.0), laplacian


def fit_clusters(problem: common.Problem, kept: np.ndarray, labels: np.ndarray, k: int, config,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A RANSAC per cluster (local minimal samples, support counted within the cluster), the best
    motion re-fitted on its inliers. kept (K,) correspondence rows, labels (K,) cluster of each.

    config: the fields min_inliers, ransac_samples, sample_radius_factor, edge_tolerance_factor,
    min_edge_factor, refine_iterations. Returns (transforms (H, 4, 4) local, inlier counts (H,)).
    """
    transforms, counts = [], []
    for label in range(k):
        members = kept[labels == label]
        if len(members) < config.min_inliers:
            continue
        model_corr, scene_corr = problem.model_corr[members], problem.scene_corr[members]
        candidates, _ = sampling.generate_hypotheses(
            rng, model_corr, scene_corr, config.ransac_samples, config.sample_radius_factor * problem.diameter,
            config.edge_tolerance_factor * problem.threshold, config.min_edge_factor * problem.diameter, cKDTree(scene_corr))
        if len(candidates) == 0:
            continue
        support = sampling.score_hypotheses(candidates, model_corr, scene_corr, problem.threshold)
        best = int(np.argmax(support))
        if support[best] < config.min_inliers:
            continue
        transform, inliers = sampling.refine_on_inliers(candidates[best], model_corr, scene_corr, problem.threshold,
                                                        config.refine_iterations)
        if inliers.sum() < config.min_inliers:
            continue
        transforms.append(transform)
        counts.append(int(inliers.sum()))
    return np.array(transforms).reshape(-1, 4, 4), np.array(counts, np.int64)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=SpectralCompatConfig,
)
def spectral_compat(config: SpectralCompatConfig, correspondences: Correspondences, model: PointCloud,
                    scene: PointCloud) -> dict:
    """Instance hypotheses by compatibility pruning, eigengap spectral clustering and a RANSAC per cluster.

    Learning-free: PointCLM's contrastive embedding is replaced by spatial compatibility.
    Returns one world-frame motion per cluster with >= min_inliers inliers, scores = geometric
    overlap of the placed model with the scan (in [0, 1]), inlier_counts = its inliers in the cluster.
    """
    check_clustering(NAME, config)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor,
                             config.max_correspondences)
    empty = np.zeros((0, 4, 4))
    if len(problem) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    rng = np.random.default_rng(config.seed)
    sigma = config.compat_factor * problem.resolution
    weights = common.compatibility(problem.model_corr, problem.scene_corr, sigma, problem.diameter + sigma,
                                   config.near_factor * problem.resolution)
    degree = (weights > 0).sum(axis=1)
    kept = np.flatnonzero(degree >= config.min_degree)
    kept = np.sort(kept[np.argsort(-degree[kept], kind="stable")][: config.max_pruned])
    if len(kept) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    sub = weights[np.ix_(kept, kept)].astype(np.float64)
    # Pruning can leave a row without partners among the kept ones: it joins no cluster.
    connected = sub.sum(axis=1) > 0
    kept, sub = kept[connected], sub[np.ix_(connected, connected)]
    if len(kept) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    k, embedding, _ = spectral_embedding(sub, config.max_clusters)
    if k == 1:
        labels = np.zeros(len(kept), np.int64)
    else:
        seed = int(rng.integers(2**31))
        _, labels = kmeans2(embedding, k, iter=config.kmeans_iterations, minit="++", seed=seed)
    transforms, counts = fit_clusters(problem, kept, labels, k, config, rng)
    keep = common.suppress_duplicates(transforms, counts, problem, config.duplicate_factor)
    return common.emit(transforms[keep], counts[keep], problem, config.workers)
