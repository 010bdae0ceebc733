"""ICP pieces: one rigid update from matched pairs, and the two refinement loops (pairs drawn from
the model, pairs drawn from the scene), plus fast axis-aligned crops of a fixed cloud.

Written in numpy rather than open3d's registration_icp: open3d's threaded reductions change the
last bits from run to run, and stage outputs must be reproducible. Every function works in one
frame (the caller's local frame); transforms are (4, 4) float64 taking model points into it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mrg_pipeline.geometry import invert_transform, kabsch, make_transform, transform_points

METHODS = ("point_to_plane", "point_to_point")


class BoxCrop:
    """Fast axis-aligned crops of a fixed cloud (N, 3): its points sorted by x, a crop is a binary
    search for the x range and a mask over that slab only. Rows come back ascending, as a full
    mask's would."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.order = np.argsort(points[:, 0], kind="stable")
        self.x = points[self.order, 0]

    def rows(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """(K,) int64 ascending indices of the points inside the box [low, high] (3,)."""
        start, stop = np.searchsorted(self.x, [low[0], high[0]], side="left")[0], np.searchsorted(self.x, high[0], "right")
        candidates = self.order[start:stop]
        inside = ((self.points[candidates] >= low) & (self.points[candidates] <= high)).all(axis=1)
        return np.sort(candidates[inside])

    def near_model(self, transform: np.ndarray, model_tree: cKDTree, margin: float) -> np.ndarray:
        """The points (K, 3) inside the bounding box of the model (its KD-tree, in the model's
        frame) placed by ``transform``, grown by ``margin``."""
        corners = np.stack(np.meshgrid(*zip(model_tree.mins, model_tree.maxes), indexing="ij"), axis=-1).reshape(-1, 3)
        placed = transform_points(transform, corners)
        return self.points[self.rows(placed.min(axis=0) - margin, placed.max(axis=0) + margin)]


def icp_step(moved: np.ndarray, target: np.ndarray, normals: np.ndarray | None, method: str) -> np.ndarray:
    """One update (4, 4) taking ``moved`` (K, 3) towards its matched ``target`` (K, 3): Kabsch for
    point_to_point or without normals, else linearised point-to-plane along ``normals`` (K, 3)."""
    if method == "point_to_point" or normals is None:
        return kabsch(moved, target)
    # Linearised point-to-plane: (R p + t - q).n with R ~ I + [w]x about the pairs' centroid,
    # which keeps the 6x6 system well conditioned wherever the frame's origin is.
    centre = moved.mean(axis=0)
    arm = moved - centre
    a = np.concatenate([np.cross(arm, normals), normals], axis=1)
    b = -np.einsum("ij,ij->i", moved - target, normals)
    solution, *_ = np.linalg.lstsq(a.T @ a, a.T @ b, rcond=None)
    rotation = Rotation.from_rotvec(solution[:3]).as_matrix()
    return make_transform(rotation, centre - rotation @ centre + solution[3:])


def icp_model_to_scene(transform: np.ndarray, model_points: np.ndarray, scene_points: np.ndarray, scene_tree: cKDTree,
                       scene_normals: np.ndarray | None, distances: list[float], max_iterations: int, method: str,
                       workers: int = 1, tolerance: float = 1e-6) -> np.ndarray:
    """ICP pairing each model point (N, 3) with its nearest scene point (``scene_tree`` over
    ``scene_points`` (M, 3); normals (M, 3) or None) within each distance of ``distances`` in
    turn, up to ``max_iterations`` updates per distance; an update that moves no matched point by
    more than ``tolerance`` (m) ends that distance. Returns the refined (4, 4)."""
    for distance in distances:
        for _ in range(max_iterations):
            moved = transform_points(transform, model_points)
            d, nearest = scene_tree.query(moved, k=1, distance_upper_bound=distance, workers=workers)
            hit = np.isfinite(d)
            if hit.sum() < 6:
                break
            step = icp_step(moved[hit], scene_points[nearest[hit]],
                            None if scene_normals is None else scene_normals[nearest[hit]], method)
            transform = step @ transform
            if np.linalg.norm(transform_points(step, moved[hit]) - moved[hit], axis=1).max() < tolerance:
                break
    return transform


def icp_scene_to_model(transform: np.ndarray, scene_points: np.ndarray, model_tree: cKDTree, model_points: np.ndarray,
                       model_normals: np.ndarray | None, distances: list[float], max_iterations: int, method: str,
                       workers: int = 1, tolerance: float = 1e-6) -> np.ndarray:
    """ICP pairing each scene point (K, 3) with its nearest model point (``model_tree`` over
    ``model_points`` (N, 3) in the model's frame), point-to-plane along the model's normals
    (N, 3) unless ``method`` is point_to_point or there are none; loops as
    :func:`icp_model_to_scene`.

    A complete model (hidden faces, the base plate, the far side of every link) and a scan that
    sees one side of it: pairs drawn from the model pull its hidden surface onto the nearest
    visible points, which biases the pose towards the stations. Every scene point near the model
    lies on a surface the model has, so pairs drawn from the scene, measured along the model's
    normal, are unbiased under symmetric noise.
    """
    if model_normals is None:
        method = "point_to_point"
    for distance in distances:
        for _ in range(max_iterations):
            moved = transform_points(invert_transform(transform), scene_points)  # scene points in the model's frame
            d, nearest = model_tree.query(moved, k=1, distance_upper_bound=distance, workers=workers)
            hit = np.isfinite(d)
            if hit.sum() < 6:
                break
            step = icp_step(moved[hit], model_points[nearest[hit]],
                            None if method == "point_to_point" else model_normals[nearest[hit]], method)
            transform = transform @ invert_transform(step)
            if np.linalg.norm(transform_points(step, moved[hit]) - moved[hit], axis=1).max() < tolerance:
                break
    return transform
