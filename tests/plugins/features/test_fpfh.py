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
    predicted = transform_points(motion, model.points[correspondences.source_index])
    return float((np.linalg.norm(predicted - moved.points[correspondences.target_index], axis=1) < tolerance).mean())


@pytest.mark.parametrize("mode", ["mutual", "target_to_source"])
def test_moved_copy_has_high_inlier_ratio(moved_copy, mode):
    model, moved, motion = moved_copy
    out = fpfh_matching(FpfhConfig(mode=mode), source=model, target=moved)
    c = out["correspondences"]
    assert len(c) > 0.3 * len(model)
    assert _inlier_ratio(c, model, moved, motion, 0.01) > 0.7
    assert out["source_features"].descriptors.shape == (len(model), 33)
    assert out["target_features"].descriptors.shape == (len(moved), 33)
    assert c.score.min() >= 0 and c.score.max() <= 1


def test_target_to_source_matches_every_target_point(moved_copy):
    model, moved, _ = moved_copy
    c = fpfh_matching(FpfhConfig(mode="target_to_source"), source=model, target=moved)["correspondences"]
    np.testing.assert_array_equal(np.sort(c.target_index), np.arange(len(moved)))


def test_k_mutual_keeps_every_copy():
    """Three identical target copies of each source descriptor: k = 3 keeps all, k = 1 only one."""
    rng = np.random.default_rng(0)
    source = rng.random((50, 8)).astype(np.float32)
    target = np.concatenate([source, source + 1e-4, source - 1e-4])
    kept3 = match_descriptors(source, target, "mutual", 3, 0.0)
    kept1 = match_descriptors(source, target, "mutual", 1, 0.0)
    assert len(kept3[0]) == 150 and len(kept1[0]) == 50
    np.testing.assert_array_equal(kept3[0], np.tile(np.arange(50), 3))


def test_ratio_test_drops_ambiguous_matches():
    source = np.array([[0.0, 0.0], [1.0, 0.0], [1.02, 0.0]], np.float32)
    target = np.array([[0.01, 0.0], [1.01, 0.0]], np.float32)
    s, t, _ = match_descriptors(source, target, "target_to_source", 1, 0.8)
    np.testing.assert_array_equal(t, [0])  # target 1 sits between two near-identical sources


def test_bad_config_names_the_field(moved_copy):
    model, moved, _ = moved_copy
    with pytest.raises(ValueError, match="mode"):
        fpfh_matching(FpfhConfig(mode="nearest"), source=model, target=moved)
    with pytest.raises(ValueError, match="target cloud"):
        fpfh_matching(FpfhConfig(), source=model, target=PointCloud(np.zeros((3, 3))))
