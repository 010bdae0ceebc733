"""The geometric core the estimators rest on: Kabsch and the batched sampling/scoring helpers."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mrg_pipeline.geometry import kabsch, make_transform, transform_points
from plugins.estimators import sampling


def _random_motions(rng, count):
    return make_transform(Rotation.random(count, random_state=rng.integers(2**31)).as_matrix(), rng.normal(0, 5, (count, 3)))


def test_kabsch_recovers_a_known_transform_exactly():
    rng = np.random.default_rng(0)
    motion = _random_motions(rng, 1)[0]
    model = rng.normal(size=(50, 3))
    estimate = kabsch(model, transform_points(motion, model))
    np.testing.assert_allclose(estimate, motion, atol=1e-6)


def test_kabsch_batched_and_weighted():
    rng = np.random.default_rng(1)
    motions = _random_motions(rng, 8)
    model = rng.normal(size=(8, 3, 3))  # minimal samples, like RANSAC's
    scene = np.einsum("bij,bnj->bni", motions[:, :3, :3], model) + motions[:, None, :3, 3]
    np.testing.assert_allclose(kabsch(model, scene), motions, atol=1e-6)
    # A zero weight makes a corrupted pair irrelevant.
    points = rng.normal(size=(20, 3))
    moved = transform_points(motions[0], points)
    moved[0] += 10.0
    weights = np.ones(20)
    weights[0] = 0.0
    np.testing.assert_allclose(kabsch(points, moved, weights), motions[0], atol=1e-6)


def test_score_hypotheses_matches_a_direct_count():
    rng = np.random.default_rng(2)
    model, scene = rng.random((300, 3)), rng.random((300, 3))
    transforms = _random_motions(rng, 5)
    transforms[0] = kabsch(model[:3], scene[:3])
    direct = [(np.linalg.norm(transform_points(t, model) - scene, axis=1) <= 0.3).sum() for t in transforms]
    np.testing.assert_array_equal(sampling.score_hypotheses(transforms, model, scene, 0.3), direct)


def test_local_triplets_stay_local_and_compatible():
    rng = np.random.default_rng(3)
    scene = rng.random((2000, 3)) * 4
    model = scene.copy()  # every pair compatible: isolates the locality
    triplets = sampling.local_triplets(rng, scene, 500, 0.8, model_corr=model, tolerance=0.01, min_edge=0.1)
    assert len(triplets) > 400
    spread = np.linalg.norm(scene[triplets[:, 1:]] - scene[triplets[:, :1]], axis=2)
    assert spread.max() <= 0.8 and spread.min() >= 0.1
    assert (triplets[:, 0] != triplets[:, 1]).all() and (triplets[:, 1] != triplets[:, 2]).all()
    # With a scrambled model nothing is compatible.
    none = sampling.local_triplets(rng, scene, 500, 0.8, model_corr=rng.permutation(model), tolerance=1e-6)
    assert len(none) == 0


def test_refine_on_inliers_converges_to_the_truth():
    rng = np.random.default_rng(4)
    motion = _random_motions(rng, 1)[0]
    model = rng.random((400, 3))
    scene = transform_points(motion, model) + rng.normal(0, 0.002, (400, 3))
    scene[300:] = rng.random((100, 3)) * 5  # outliers
    start = motion.copy()
    start[:3, 3] += 0.02
    refined, mask = sampling.refine_on_inliers(start, model, scene, 0.05)
    assert mask[:300].all() and mask[300:].mean() < 0.05
    np.testing.assert_allclose(refined[:3, 3], motion[:3, 3], atol=2e-3)
