"""The ``pointclm`` stage: PointCLM (Yuan et al., ECCV 2022) with its learned contrastive embedding.

1. embedding: a trained network (``pointclm_net.EmbeddingNet``, checkpoint
   ``checkpoints/pointclm_ur10.pt``, trained by ``python -m plugins.estimators.train_pointclm``)
   maps every correspondence to a unit vector f_i; s_ij = max(0, 1 - d_ij^2 / sigma^2) is the
   spatial compatibility (``multi_common.compatibility``), also the network's attention weight;
2. pruning, as the published evaluation does: a correspondence is kept when more than
   ``min_degree`` others are both spatially compatible (s > ``prune_compat``) and similar in the
   embedding (f_i.f_j > ``prune_similarity``); at most ``max_pruned`` (highest such degree) stay;
3. clustering: eigengap number of instances and spectral clustering (k-means on the row-normalised
   eigenvectors, ``spectral_compat.spectral_embedding``) of the affinity among the kept ones:
   ``affinity=spatial`` uses s (the published code), ``joint`` uses s x max(0, f_i.f_j);
4. a RANSAC per cluster, the best motion re-fitted on its inliers; clusters with fewer than
   ``min_inliers`` inliers are dropped, duplicates (ADD < duplicate_factor x diameter) merged.

The learning-free variant (compatibility only, no embedding) is the ``spectral_compat`` stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common
from .spectral_compat import ClusteringConfig, check_clustering, fit_clusters, spectral_embedding

NAME = "pointclm"
DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "pointclm_ur10.pt")
AFFINITIES = ("spatial", "joint")


@dataclass
class PointCLMConfig(ClusteringConfig):
    # The embedding network (train_pointclm's output). The key holds the file's content, not its path.
    checkpoint: str = non_key(DEFAULT_CHECKPOINT)
    # Pruning by compatibility and embedding similarity as well as by degree (published: s > 0.9,
    # f.f > 0.85, more than 20 partners).
    prune_compat: float = 0.5
    prune_similarity: float = 0.85
    affinity: str = "spatial"
    # At most this many correspondences (best matching scores) are embedded: the network's
    # attention and the compatibility are (C, C).
    max_correspondences: int = 4000


def _check(config: PointCLMConfig) -> None:
    common.require(NAME, config.affinity in AFFINITIES, f"affinity must be one of {AFFINITIES}, got '{config.affinity}'")
    check_clustering(NAME, config)


def load_net(path: str):
    from . import checkpoint_io
    from .pointclm_net import load_checkpoint

    return checkpoint_io.cached(NAME, path, lambda file: load_checkpoint(file, f"{NAME}.checkpoint")[0])


def embed(net, model_corr: np.ndarray, scene_corr: np.ndarray, compatibility: np.ndarray, diameter: float) -> np.ndarray:
    """(C, channels) float32 unit embeddings of the correspondences (model_corr, scene_corr (C, 3), compatibility (C, C))."""
    import torch

    from .pointclm_net import normalised_positions

    positions = torch.from_numpy(normalised_positions(model_corr, scene_corr, diameter))[None]
    with torch.no_grad():
        return net(positions, torch.from_numpy(compatibility)[None])[0].numpy()


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=PointCLMConfig,
    source_files=("checkpoint",),
)
def pointclm(config: PointCLMConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> dict:
    """Instance hypotheses by learned-embedding pruning, eigengap spectral clustering and a RANSAC per cluster.

    Returns one world-frame motion per cluster with >= min_inliers inliers, scores = geometric
    overlap of the placed model with the scan (in [0, 1]), inlier_counts = its inliers in the cluster.
    """
    _check(config)
    net = load_net(config.checkpoint)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor,
                             config.max_correspondences)
    empty = np.zeros((0, 4, 4))
    if len(problem) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    rng = np.random.default_rng(config.seed)
    sigma = config.compat_factor * problem.resolution
    compat = common.compatibility(problem.model_corr, problem.scene_corr, sigma, problem.diameter + sigma,
                                  config.near_factor * problem.resolution)
    feature = embed(net, problem.model_corr, problem.scene_corr, compat, problem.diameter)
    similarity = feature @ feature.T
    degree = ((compat > config.prune_compat) & (similarity > config.prune_similarity)).sum(axis=1)
    kept = np.flatnonzero(degree > config.min_degree)
    kept = np.sort(kept[np.argsort(-degree[kept], kind="stable")][: config.max_pruned])
    if len(kept) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    sub = compat[np.ix_(kept, kept)].astype(np.float64)
    if config.affinity == "joint":
        sub = sub * np.clip(similarity[np.ix_(kept, kept)], 0.0, None)
    connected = sub.sum(axis=1) > 0
    kept, sub = kept[connected], sub[np.ix_(connected, connected)]
    if len(kept) < config.min_inliers:
        return common.emit(empty, np.zeros(0), problem)
    k, spectral, _ = spectral_embedding(sub, config.max_clusters)
    if k == 1:
        labels = np.zeros(len(kept), np.int64)
    else:
        _, labels = kmeans2(spectral, k, iter=config.kmeans_iterations, minit="++", seed=int(rng.integers(2**31)))
    transforms, counts = fit_clusters(problem, kept, labels, k, config, rng)
    keep = common.suppress_duplicates(transforms, counts, problem, config.duplicate_factor)
    return common.emit(transforms[keep], counts[keep], problem, config.workers)
