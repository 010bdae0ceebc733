"""Stage ``resolve_models``: one scene's instances of several models, with cross-model conflicts resolved.

Each model's filter_optimize keeps its own instances apart, but it cannot see the other models:
where two robot types look alike (a UR5 is a scaled-down UR10) the smaller one also fits inside
the larger one's scan points. This stage gathers every model's registrations and, across models,
applies the filter's final rule: instances claim the fine scan points their placed model explains,
largest claim first, and an instance whose points are mostly claimed already (more than
``max_shared``) is dropped. The larger explained surface wins because a wrong model placed on a
robot explains only part of it, whereas the right model explains all that is visible.

The output is one Registrations with ``model_index`` (which model each instance is), in model
order, each model's instances in their filter's order; the exports read it directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.geometry import world_to_local
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops

from .filter_optimize import _Overlap


@dataclass
class ResolveModelsConfig:
    # An instance sharing more than this fraction of its explained scan points with instances that
    # explain more is dropped (filter_optimize's max_shared, across models).
    max_shared: float = 0.5
    # Model point to scan point distance that counts as explained, in fine scan resolutions
    # (filter_optimize's overlap_factor).
    overlap_factor: float = 2.0
    workers: int = non_key(2)


@stage(
    "resolve_models",
    version="1",
    inputs={"registrations": Registrations, "model": PointCloud, "scene": PointCloud},
    outputs={"registrations": Registrations},
    config=ResolveModelsConfig,
    fan_in=("registrations", "model", "scene"),
)
def resolve_models(config: ResolveModelsConfig, registrations: list[Registrations], model: list[PointCloud],
                   scene: list[PointCloud]) -> dict:
    """Gather M models' registrations into one, dropping instances another model explains better.

    registrations: per model, its J_m instances (world frame); model: per model, its fine cloud
    (preprocess.model_fine); scene: the fine scan cloud, per model (preprocess.scene_fine; the
    first is used: every model's preprocessing sees the same scan). Returns registrations with
    ``model_index`` (J,) int64.
    """
    if not 0.0 <= config.max_shared <= 1.0 or config.overlap_factor <= 0:
        raise ValueError(f"resolve_models: max_shared ({config.max_shared}) must be in [0, 1] and overlap_factor "
                         f"({config.overlap_factor}) > 0")
    if not (len(registrations) == len(model) == len(scene)) or not registrations:
        raise ValueError(f"resolve_models: {len(registrations)} registrations, {len(model)} model and {len(scene)} "
                         "scene inputs; wire one of each per model, in the same order")
    scan = scene[0]
    scan_points = scan.points.astype(np.float64)
    distance = config.overlap_factor * ops.point_resolution(scan_points) if len(scan_points) > 1 else 0.0
    # (model, row in its registrations, scan rows it explains) for every instance.
    claims = []
    for index, (found, cloud) in enumerate(zip(registrations, model)):
        if len(found) == 0:
            continue
        overlap = _Overlap(cloud.points.astype(np.float64), scan_points, distance, config.workers)
        local = world_to_local(found.transforms, cloud.origin, scan.origin)
        for row, transform in enumerate(local):
            claims.append((index, row, np.unique(overlap.pairs(transform)[1])))
    claimed = np.zeros(len(scan_points), bool)
    keep = set()
    # Largest claim first; ties by model order then row, so the result does not depend on set order.
    for index, row, scan_rows in sorted(claims, key=lambda c: (-len(c[2]), c[0], c[1])):
        if len(scan_rows) and claimed[scan_rows].mean() > config.max_shared:
            continue
        claimed[scan_rows] = True
        keep.add((index, row))
    parts, model_index = [], []
    for index, found in enumerate(registrations):
        rows = np.array(sorted(row for i, row in keep if i == index), np.int64)
        parts.append(Registrations(found.transforms[rows].reshape(-1, 4, 4), found.scores[rows], found.overlap[rows],
                                   found.rmse[rows], found.inlier_counts[rows]))
        model_index.append(np.full(len(rows), index, np.int64))
    return {"registrations": Registrations.concatenate(parts, np.concatenate(model_index))}
