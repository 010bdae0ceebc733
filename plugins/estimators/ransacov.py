"""The ``ransacov`` stage: RansaCov (Magri & Fusiello, ICCV 2016) for rigid motions.

Multi-model fitting as maximum set coverage:

1. a pool of hypotheses from spatially local minimal samples (``sampling.generate_hypotheses``),
   each with its consensus set: the correspondences within the inlier threshold;
2. the greedy solver of maximum coverage: repeatedly pick the hypothesis whose consensus set
   covers most of the still uncovered correspondences, until that gain falls below ``min_gain``
   (or ``max_instances`` are picked);
3. each picked hypothesis is re-fitted by least squares on its consensus set (inlier
   re-selection), the usual final step of a sampling method.

The consensus sets are a (H, C) boolean matrix and each greedy step is one mat-vec over it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common
from . import sampling

NAME = "ransacov"


@dataclass
class RansaCovConfig:
    # Point spacing (metres) the thresholds scale with; 0 = the scene's measured median NN spacing.
    resolution: float = 0.0
    # A correspondence is covered by a hypothesis within inlier_factor x resolution (its consensus set).
    inlier_factor: float = 2.0
    # Hypothesis pool: local, edge-compatible minimal samples.
    num_hypotheses: int = 10000
    sample_radius_factor: float = 0.5
    edge_tolerance_factor: float = 1.0
    min_edge_factor: float = 0.08
    # Greedy maximum coverage stops when the best hypothesis covers fewer new correspondences.
    min_gain: int = 10
    max_instances: int = 32
    refine_iterations: int = 10
    # Re-fitted motions closer than this x model diameter (ADD) are one instance.
    duplicate_factor: float = 0.05
    seed: int = 0
    workers: int = non_key(2)


def _check(config: RansaCovConfig) -> None:
    for name in ("sample_radius_factor", "edge_tolerance_factor"):
        common.require(NAME, getattr(config, name) > 0, f"{name} must be > 0, got {getattr(config, name)}")
    common.require(NAME, config.num_hypotheses >= 1 and config.max_instances >= 1,
                   "num_hypotheses and max_instances must be >= 1")
    common.require(NAME, config.min_gain >= 3, f"min_gain must be >= 3 (a rigid motion needs 3), got {config.min_gain}")


def greedy_max_coverage(cover: np.ndarray, min_gain: int, max_sets: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy maximum coverage over the rows of ``cover`` (H, C) bool.

    Returns (picked row indices, their gains), in the order picked; ties go to the lowest row.
    """
    uncovered = np.ones(cover.shape[1], np.float32)
    as_float = cover.astype(np.float32)
    picked, gains = [], []
    while len(picked) < max_sets and len(cover):
        gain = as_float @ uncovered
        best = int(np.argmax(gain))
        if gain[best] < min_gain:
            break
        picked.append(best)
        gains.append(int(round(float(gain[best]))))
        uncovered[cover[best]] = 0.0
    return np.array(picked, np.int64), np.array(gains, np.int64)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=RansaCovConfig,
)
def ransacov(config: RansaCovConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> dict:
    """Instance hypotheses by RansaCov: greedy maximum coverage of consensus sets.

    Returns one world-frame motion per picked hypothesis (re-fitted on its consensus set), scores =
    geometric overlap of the placed model with the scan (in [0, 1]), inlier_counts = correspondences
    within the inlier threshold of the re-fitted motion.
    """
    _check(config)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor)
    empty = np.zeros((0, 4, 4))
    if len(problem) < config.min_gain:
        return common.emit(empty, np.zeros(0), problem)
    rng = np.random.default_rng(config.seed)
    diameter = problem.diameter
    candidates, _ = sampling.generate_hypotheses(
        rng, problem.model_corr, problem.scene_corr, config.num_hypotheses, config.sample_radius_factor * diameter,
        config.edge_tolerance_factor * problem.threshold, config.min_edge_factor * diameter, cKDTree(problem.scene_corr))
    if len(candidates) == 0:
        return common.emit(empty, np.zeros(0), problem)
    # Only hypotheses that could ever pass the stopping rule enter the (H, C) consensus matrix.
    support = sampling.score_hypotheses(candidates, problem.model_corr, problem.scene_corr, problem.threshold)
    candidates = candidates[support >= config.min_gain]
    cover = common.squared_residuals(candidates, problem.model_corr, problem.scene_corr) <= problem.threshold ** 2
    picked, _ = greedy_max_coverage(cover, config.min_gain, config.max_instances)
    transforms, counts = [], []
    for index in picked:
        transform, inliers = sampling.refine_on_inliers(candidates[index], problem.model_corr, problem.scene_corr,
                                                        problem.threshold, config.refine_iterations)
        transforms.append(transform)
        counts.append(int(inliers.sum()))
    transforms_array = np.array(transforms).reshape(-1, 4, 4)
    counts_array = np.array(counts, np.int64)
    kept = common.suppress_duplicates(transforms_array, counts_array, problem, config.duplicate_factor)
    return common.emit(transforms_array[kept], counts_array[kept], problem, config.workers)
