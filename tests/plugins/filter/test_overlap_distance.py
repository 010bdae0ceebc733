"""filter.overlap_distance: the distance the overlap and the inlier selection measure (paper Table 9)."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud
from plugins.filter.filter_optimize import FilterOptimizeConfig, _Overlap, filter_optimize


def _sparse_plane(spacing=0.04, side=1.0):
    """A scan of the plane z = 0 every ``spacing`` metres: (M, 3) points and their (M, 3) normals."""
    ticks = np.arange(0.0, side + 1e-9, spacing)
    xy = np.stack(np.meshgrid(ticks, ticks), -1).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(len(xy))]), np.tile([0.0, 0.0, 1.0], (len(xy), 1))


def test_plane_distance_does_not_grow_with_the_scan_spacing():
    scene, normals = _sparse_plane()
    ticks = np.arange(0.1, 0.9, 0.01)
    model = np.column_stack([np.stack(np.meshgrid(ticks, ticks), -1).reshape(-1, 2), np.zeros(len(ticks) ** 2)])
    point, plane = _Overlap(model, scene, 0.02, 1), _Overlap(model, scene, 0.02, 1, scene_normals=normals)
    lifted = np.eye(4)
    lifted[2, 3] = 0.01  # 1 cm above the scanned surface: within d_th of it, between its points
    assert plane.ratio(lifted) == 1.0
    assert point.ratio(lifted) < 0.7
    lifted[2, 3] = 0.03  # beyond d_th of the surface: neither counts it
    assert plane.ratio(lifted) == 0.0 and point.ratio(lifted) == 0.0
    np.testing.assert_allclose(plane.ratios(np.stack([np.eye(4), lifted])), [1.0, 0.0])


def _run(pre, transforms, **config):
    hypotheses = InstanceHypotheses(transforms, np.ones(len(transforms)), np.full(len(transforms), 50))
    return filter_optimize(FilterOptimizeConfig(**config), hypotheses=hypotheses, model=pre["model_coarse"],
                           scene=pre["scene_coarse"], model_fine=pre["model_fine"], scene_fine=pre["scene_fine"])["registrations"]


def test_plane_distance_keeps_the_true_instances(toy_preprocessed, toy_poses, pose_errors):
    found = _run(toy_preprocessed, toy_poses, overlap_distance="plane")
    te, re = pose_errors(found.transforms, toy_poses)
    assert len(found) == len(toy_poses) and (te.min(axis=0) < 0.01).all() and (re.min(axis=0) < 0.5).all()


def test_bad_overlap_distance_names_the_field(toy_preprocessed, toy_poses):
    with pytest.raises(ValueError, match="overlap_distance"):
        _run(toy_preprocessed, toy_poses, overlap_distance="points")
    bare = dict(toy_preprocessed, scene_fine=PointCloud(toy_preprocessed["scene_fine"].points,
                                                         origin=toy_preprocessed["scene_fine"].origin))
    with pytest.raises(ValueError, match="overlap_distance plane needs"):
        _run(bare, toy_poses, overlap_distance="plane", icp="point_to_point")
