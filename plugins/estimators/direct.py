"""The ``direct_registrations`` stage: an estimator's hypotheses taken as its final registrations.

This is how the paper evaluates the methods it compares against (Table 1/2: each method's own
output; Table 8: MRG's matching followed by each method *instead of* MRG's filtering and
optimisation): no duplicate suppression, no refinement, no overlap test. It stands where
``filter_optimize`` stands in the pipeline (``plugins.benchmark.compare`` wires it for the "alone"
rows) and only measures what a Registrations artefact reports: the overlap of each placed model
with the scene (coarse clouds, d_th = overlap_factor x resolution), the RMS distance of those pairs
and their count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud, Registrations
from mrg_pipeline.geometry import world_to_local
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops

NAME = "direct_registrations"


@dataclass
class DirectRegistrationsConfig:
    # Point resolution (metres) of the scene; 0 = its measured median NN spacing.
    resolution: float = 0.0
    # A placed model point overlaps the scene within overlap_factor x resolution (paper: 1.5 pr).
    overlap_factor: float = 1.5
    # Keep at most this many hypotheses in the estimator's order (0: all).
    max_instances: int = 0
    workers: int = non_key(2)


@stage(
    NAME,
    version="1",
    inputs={"hypotheses": InstanceHypotheses, "model": PointCloud, "scene": PointCloud},
    outputs={"registrations": Registrations},
    config=DirectRegistrationsConfig,
)
def direct_registrations(config: DirectRegistrationsConfig, hypotheses: InstanceHypotheses, model: PointCloud,
                         scene: PointCloud) -> dict:
    """Every hypothesis (world frame) becomes a registration, in the estimator's order.

    scores = the estimator's scores clipped to [0, 1]; overlap = fraction of the coarse model's
    points within overlap_factor x resolution of the coarse scene; rmse (metres) and
    inlier_counts of those pairs.
    """
    if len(model) < 3 or len(scene) < 3:
        raise ValueError(f"{NAME}: model and scene need >= 3 points each (check preprocess)")
    if config.overlap_factor <= 0:
        raise ValueError(f"{NAME}: overlap_factor must be > 0, got {config.overlap_factor}")
    transforms = hypotheses.transforms
    if config.max_instances > 0:
        transforms = transforms[: config.max_instances]
    if len(transforms) == 0:
        return {"registrations": Registrations.empty()}
    scores = np.clip(hypotheses.scores[: len(transforms)], 0.0, 1.0)
    model_points = model.points.astype(np.float64)
    scene_points = scene.points.astype(np.float64)
    resolution = config.resolution if config.resolution > 0 else ops.point_resolution(scene_points)
    distance_limit = config.overlap_factor * resolution
    local = world_to_local(transforms, model.origin, scene.origin)
    moved = np.einsum("hij,nj->hni", local[:, :3, :3], model_points) + local[:, None, :3, 3]
    distance, _ = cKDTree(scene_points).query(moved.reshape(-1, 3), k=1, distance_upper_bound=distance_limit,
                                               workers=config.workers)
    distance = distance.reshape(len(transforms), -1)
    hit = np.isfinite(distance)
    counts = hit.sum(axis=1)
    squared = np.where(hit, distance, 0.0) ** 2
    rmse = np.sqrt(squared.sum(axis=1) / np.maximum(counts, 1))
    return {"registrations": Registrations(transforms, scores, counts / len(model_points), rmse, counts.astype(np.int64))}
