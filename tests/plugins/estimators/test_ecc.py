"""ecc: distance-invariance clustering recovers planted motions; deterministic; clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences
from plugins.estimators.ecc import ECCConfig, ecc, shrink_to_clique
from plugins.estimators.multi_common import compatibility


def test_compatibility_is_distance_invariance():
    rng = np.random.default_rng(0)
    src = rng.random((6, 3))
    tgt = src + [5.0, 0.0, 0.0]          # one rigid motion (a translation): all pairs compatible
    tgt[5] = [9.0, 9.0, 9.0]             # except the one moved elsewhere
    value = compatibility(src, tgt, sigma=0.01, reach=10.0)
    assert (value[:5, :5][~np.eye(5, dtype=bool)] > 0.99).all()
    assert (value[5, :5] == 0).all() and (np.diag(value) == 0).all()
    np.testing.assert_allclose(value, value.T, atol=1e-6)
    assert (compatibility(src, tgt, sigma=0.01, reach=0.1)[:5, :5] < 1).any()  # beyond reach: 0


def test_shrink_to_clique_drops_the_loosely_connected():
    compatible = np.zeros((6, 6), bool)
    compatible[:4, :4] = True            # a 4-clique
    compatible[4, 0] = compatible[0, 4] = True   # 4 and 5 hang on one member each
    compatible[5, 1] = compatible[1, 5] = True
    np.fill_diagonal(compatible, False)
    group = shrink_to_clique(compatible, np.arange(6), ratio=0.5, passes=10)
    assert sorted(group.tolist()) == [0, 1, 2, 3]


def test_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, scene, truth = planted_motions
    hypotheses = ecc(ECCConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    assert_recovers(hypotheses, truth, top=3)
    assert (hypotheses.inlier_counts[:3] >= 120).all()


def test_same_input_same_hypotheses(planted_motions):
    correspondences, model, scene, _ = planted_motions
    first = ecc(ECCConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    second = ecc(ECCConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    np.testing.assert_array_equal(first.transforms, second.transforms)


def test_noise_and_empty_input_give_no_instances(planted_motions, noise_only):
    _, model, scene, _ = planted_motions
    noise = ecc(ECCConfig(), correspondences=noise_only, model=model, scene=scene)["hypotheses"]
    assert (noise.inlier_counts < 20).all()
    empty = Correspondences(np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(ecc(ECCConfig(), correspondences=empty, model=model, scene=scene)["hypotheses"]) == 0


def test_bad_input_raises_a_clear_error(planted_motions):
    correspondences, model, scene, _ = planted_motions
    with pytest.raises(ValueError, match="clique_ratio"):
        ecc(ECCConfig(clique_ratio=1.5), correspondences=correspondences, model=model, scene=scene)
    bad = Correspondences(np.array([-1, 1, 2]), np.array([0, 1, 2]), np.ones(3))
    with pytest.raises(ValueError, match="ecc: correspondences.model_rows"):
        ecc(ECCConfig(), correspondences=bad, model=model, scene=scene)


def test_max_correspondences_keeps_the_best_matches(planted_motions):
    from plugins.estimators.multi_common import prepare

    correspondences, model, scene, _ = planted_motions
    problem = prepare("ecc", correspondences, model, scene, 0.0, 2.0, max_correspondences=100)
    assert len(problem) == 100 and (np.diff(problem.index) > 0).all()
    assert problem.weights.min() >= np.sort(correspondences.score)[-100]
