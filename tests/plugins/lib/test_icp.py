"""plugins/lib/icp.py: the rigid update, both refinement loops, the box crops."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mrg_pipeline.geometry import make_transform, transform_points
from plugins.lib.icp import BoxCrop, icp_model_to_scene, icp_scene_to_model, icp_step


def _box_surface(rng: np.random.Generator, count: int = 6000):
    """Points (N, 3) and outward normals (N, 3) on an asymmetric box's six faces."""
    extents = np.array([0.8, 0.5, 0.3])
    face = rng.integers(0, 6, count)
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    points = (rng.random((count, 3)) - 0.5) * extents
    points[np.arange(count), axis] = sign * extents[axis] / 2
    normals = np.zeros((count, 3))
    normals[np.arange(count), axis] = sign
    return points, normals


def _offset(degrees: float, metres: float, rng: np.random.Generator) -> np.ndarray:
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    rotation = Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()
    return make_transform(rotation, metres * direction / np.linalg.norm(direction))


def test_one_step_solves_exact_pairs():
    rng = np.random.default_rng(0)
    points, normals = _box_surface(rng)
    truth = _offset(1.0, 0.01, rng)
    moved = transform_points(np.linalg.inv(truth), points)
    np.testing.assert_allclose(icp_step(moved, points, None, "point_to_point"), truth, atol=1e-9)
    # point-to-plane is linearised: one step from 1 deg / 1 cm lands within a small fraction of it
    step = icp_step(moved, points, normals, "point_to_plane")
    assert np.abs(step - truth).max() < 2e-3


def test_both_loops_recover_a_pose():
    """Pairs from the scene on a scan that sees three of the box's faces (the model is the whole
    box), pairs from the model on a scan of all of it: both converge to the true pose."""
    rng = np.random.default_rng(1)
    model, model_normals = _box_surface(rng)
    pose = make_transform(Rotation.from_euler("z", 0.4).as_matrix(), (2.0, -1.0, 0.15))
    scene = transform_points(pose, model[(model_normals @ np.array([-1.0, -1.0, 1.0])) > 0])  # the faces a station sees
    start = _offset(2.0, 0.02, rng) @ pose
    model_tree = cKDTree(model)
    scene_normals = None
    fitted = icp_scene_to_model(start, scene, model_tree, model, model_normals, [0.1, 0.03, 0.01], 30,
                                "point_to_plane")
    assert np.linalg.norm(fitted[:3, 3] - pose[:3, 3]) < 1e-4
    whole = transform_points(pose, _box_surface(np.random.default_rng(3))[0])
    fitted = icp_model_to_scene(start, model, whole, cKDTree(whole), scene_normals, [0.1, 0.03, 0.01], 30,
                                "point_to_point")
    assert np.linalg.norm(fitted[:3, 3] - pose[:3, 3]) < 3e-3


def test_box_crop_rows_match_a_full_mask():
    rng = np.random.default_rng(2)
    points = rng.random((5000, 3)) * 4
    crop = BoxCrop(points)
    for _ in range(20):
        low = rng.random(3) * 3
        high = low + rng.random(3)
        mask = np.flatnonzero(((points >= low) & (points <= high)).all(axis=1))
        np.testing.assert_array_equal(crop.rows(low, high), mask)
