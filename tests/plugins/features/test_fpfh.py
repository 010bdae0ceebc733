"""fpfh_matching: a model against a rigidly moved copy of itself matches mostly correctly."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud
from mrg_pipeline.geometry import make_transform, transform_points
from plugins.features.fpfh import FpfhConfig, fpfh_matching, match_descriptors
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def moved_copy(toy_preprocessed):
    """The coarse model and the same points moved by a known motion (normals rotated along)."""
    model = toy_preprocessed["model_coarse"]
    motion = make_transform(Rotation.from_euler("zyx", [40, 15, -25], degrees=True).as_matrix(), [1.5, -0.7, 0.3])
    moved = PointCloud(transform_points(motion, model.points), model.normals @ motion[:3, :3].T.astype(np.float32),
                       origin=np.array([10.0, 20.0, 0.0]))
    return model, moved, motion


def _inlier_ratio(correspondences, model, moved, motion, tolerance):
    predicted = transform_points(motion, model.points[correspondences.model_rows])
    return float((np.linalg.norm(predicted - moved.points[correspondences.scene_rows], axis=1) < tolerance).mean())


@pytest.mark.parametrize("mode", ["mutual", "scene_to_model"])
def test_moved_copy_has_high_inlier_ratio(moved_copy, mode):
    model, moved, motion = moved_copy
    out = fpfh_matching(FpfhConfig(mode=mode), model=model, scene=moved)
    c = out["correspondences"]
    assert len(c) > 0.3 * len(model)
    assert _inlier_ratio(c, model, moved, motion, 0.01) > 0.7
    assert out["model_features"].descriptors.shape == (len(model), 33)
    assert out["scene_features"].descriptors.shape == (len(moved), 33)
    assert c.score.min() >= 0 and c.score.max() <= 1


def test_scene_to_model_matches_every_scene_point(moved_copy):
    model, moved, _ = moved_copy
    c = fpfh_matching(FpfhConfig(mode="scene_to_model"), model=model, scene=moved)["correspondences"]
    np.testing.assert_array_equal(np.sort(c.scene_rows), np.arange(len(moved)))


def test_k_mutual_keeps_every_copy():
    """Three identical scene copies of each model descriptor: k = 3 keeps all, k = 1 only one."""
    rng = np.random.default_rng(0)
    model = rng.random((50, 8)).astype(np.float32)
    scene = np.concatenate([model, model + 1e-4, model - 1e-4])
    kept3 = match_descriptors(model, scene, "mutual", 3, 0.0)
    kept1 = match_descriptors(model, scene, "mutual", 1, 0.0)
    assert len(kept3[0]) == 150 and len(kept1[0]) == 50
    np.testing.assert_array_equal(kept3[0], np.tile(np.arange(50), 3))


def test_ratio_test_drops_ambiguous_matches():
    model = np.array([[0.0, 0.0], [1.0, 0.0], [1.02, 0.0]], np.float32)
    scene = np.array([[0.01, 0.0], [1.01, 0.0]], np.float32)
    s, t, _ = match_descriptors(model, scene, "scene_to_model", 1, 0.8)
    np.testing.assert_array_equal(t, [0])  # scene descriptor 1 sits between two near-identical model ones


def test_bad_config_names_the_field(moved_copy):
    model, moved, _ = moved_copy
    with pytest.raises(ValueError, match="mode"):
        fpfh_matching(FpfhConfig(mode="nearest"), model=model, scene=moved)
    with pytest.raises(ValueError, match="scene cloud"):
        fpfh_matching(FpfhConfig(), model=model, scene=PointCloud(np.zeros((3, 3))))
