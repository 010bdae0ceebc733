"""Whether a placed model explains the scene around it: the test a fit must pass to be an instance.

Shared by the filter (rigid fits) and the articulate stage (fits whose joints were fitted): both
judge a placed surface by the same bound, so an instance means the same thing whichever made it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def unexplained_ratio(placed: np.ndarray, scene: np.ndarray, distance: float, band: float,
                      up: np.ndarray | None = None, mount_clearance: float = 0.0,
                      placed_tree: cKDTree | None = None) -> float:
    """How much of the scene right around a placed model its surface does not explain.

    placed: (N, 3) model points at the pose; scene: (M, 3) scene points, same frame; distance: the
    overlap distance d_th; band: the outer radius (> distance), metres.
    up: (3,) unit vector, the placed model's base axis (its z); with mount_clearance > 0 (metres),
    scene points less than that above the model's lowest point along it are what the robot stands
    or hangs on (a pedestal top, a plate, a wall) and are not counted as unexplained.
    placed_tree: a KD-tree over ``placed`` when the caller has one.
    Returns (scene points with d_th < distance to the model <= band) / max(1, scene points within
    d_th): 0 for a model alone in free space, about 1 or more when another surface runs alongside.
    """
    low, high = placed.min(axis=0) - band, placed.max(axis=0) + band
    near = scene[((scene >= low) & (scene <= high)).all(axis=1)]
    if len(near) == 0:
        return 0.0
    tree = cKDTree(placed) if placed_tree is None else placed_tree
    gap, _ = tree.query(near, k=1, distance_upper_bound=band)
    explained = int((gap <= distance).sum())
    unexplained = (gap > distance) & np.isfinite(gap)
    if up is not None and mount_clearance > 0:
        unexplained &= near @ up >= (placed @ up).min() + mount_clearance
    return float(unexplained.sum()) / max(explained, 1)


def max_unexplained_at(overlap: float, config) -> float:
    """The largest unexplained_ratio a fit of this overlap may have: linear in the overlap, so no
    overlap value is a threshold by itself. ``config`` has ``max_unexplained``,
    ``unexplained_slope`` and ``min_overlap_explained`` (the filter's and articulate's configs)."""
    return config.max_unexplained + config.unexplained_slope * max(overlap - config.min_overlap_explained, 0.0)


def fit_quality(plane_rms: float, noise: float) -> float:
    """1 for a fit whose residual is at the scan's noise, falling as exp(-x^2 / 2) with x the
    residual's excess in noise units (rms / noise - 1): 0.61 at twice the noise, 0.01 at four times."""
    if not np.isfinite(plane_rms) or noise <= 0:
        return 0.0 if not np.isfinite(plane_rms) else 1.0
    excess = max(plane_rms / noise - 1.0, 0.0)
    return float(np.exp(-0.5 * excess**2))
