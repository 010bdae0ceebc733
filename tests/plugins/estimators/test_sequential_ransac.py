"""sequential_ransac recovers several planted rigid motions among mostly-outlier correspondences."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences, PointCloud
from mrg_pipeline.geometry import local_to_world, make_transform, transform_points
from plugins.estimators.sequential_ransac import SequentialRansacConfig, sequential_ransac
from scipy.spatial.transform import Rotation


@pytest.fixture(scope="module")
def planted(toy_preprocessed):
    """Three copies of the toy model 3 m apart plus clutter; 150 true pairs each, 60 % outliers."""
    rng = np.random.default_rng(5)
    model = toy_preprocessed["model_coarse"]
    motions = np.stack([
        make_transform(Rotation.from_euler("zyx", angles, degrees=True).as_matrix(), offset)
        for angles, offset in (((20, 0, 0), (0, 0, 0)), ((150, 10, 5), (3, 0, 0)), ((-80, -5, 0), (0, 3, 0)))
    ])
    copies = [transform_points(m, model.points) + rng.normal(0, 0.003, (len(model), 3)) for m in motions]
    clutter = rng.random((1500, 3)) * [5, 5, 1.5] - [1, 1, 0]
    scene = PointCloud(np.concatenate(copies + [clutter]), origin=np.array([100.0, 200.0, 0.0]))
    model_rows, scene_rows = [], []
    for j in range(3):
        rows = rng.choice(len(model), 150, replace=False)
        model_rows.append(rows)
        scene_rows.append(rows + j * len(model))
    inliers = 450
    outliers = int(inliers / 0.4) - inliers  # 60 % of all correspondences
    model_rows.append(rng.integers(0, len(model), outliers))
    scene_rows.append(rng.integers(0, len(scene), outliers))
    correspondences = Correspondences(np.concatenate(model_rows), np.concatenate(scene_rows),
                                      rng.random(inliers + outliers))
    world = local_to_world(motions, model.origin, scene.origin)
    return correspondences, model, scene, world


def test_recovers_three_planted_motions(planted, pose_errors):
    correspondences, model, scene, truth = planted
    hypotheses = sequential_ransac(SequentialRansacConfig(), correspondences=correspondences, model=model,
                                   scene=scene)["hypotheses"]
    assert 3 <= len(hypotheses) <= 8
    te, re = pose_errors(hypotheses.transforms, truth)
    # Each planted motion is found, and found first (they carry the most support).
    for j in range(3):
        assert te[:, j].min() < 0.02 and re[np.argmin(te[:, j]), j] < 1.0, j
    assert (te[:3].min(axis=1) < 0.02).all()
    assert (hypotheses.inlier_counts[:3] >= 120).all()
    assert ((hypotheses.scores >= 0) & (hypotheses.scores <= 1)).all()


def test_same_seed_same_hypotheses(planted):
    correspondences, model, scene, _ = planted
    config = SequentialRansacConfig(samples_per_round=2000)
    first = sequential_ransac(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    second = sequential_ransac(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    np.testing.assert_array_equal(first.transforms, second.transforms)


def test_no_support_no_hypotheses(planted):
    _, model, scene, _ = planted
    rng = np.random.default_rng(0)
    noise = Correspondences(rng.integers(0, len(model), 300), rng.integers(0, len(scene), 300), np.ones(300))
    hypotheses = sequential_ransac(SequentialRansacConfig(), correspondences=noise, model=model, scene=scene)["hypotheses"]
    assert len(hypotheses) <= 1 and (hypotheses.inlier_counts < 20).all()


def test_bad_indices_name_the_wiring(planted):
    _, model, scene, _ = planted
    bad = Correspondences(np.array([0, 1, len(model) + 5]), np.array([0, 1, 2]), np.ones(3))
    with pytest.raises(ValueError, match="model_rows"):
        sequential_ransac(SequentialRansacConfig(), correspondences=bad, model=model, scene=scene)
