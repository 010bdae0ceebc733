"""ransacov: greedy maximum coverage of consensus sets recovers planted motions; deterministic; clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences
from plugins.estimators.ransacov import RansaCovConfig, greedy_max_coverage, ransacov


def test_greedy_coverage_picks_the_largest_new_cover_first():
    cover = np.zeros((4, 12), bool)
    cover[0, :6] = True      # 6 elements
    cover[1, 4:9] = True     # 5, of which 3 new after set 0
    cover[2, 9:12] = True    # 3 new
    cover[3, :5] = True      # a subset of set 0: never picked
    picked, gains = greedy_max_coverage(cover, min_gain=3, max_sets=10)
    assert picked.tolist()[0] == 0
    assert sorted(picked.tolist()) == [0, 1, 2] and gains.tolist()[0] == 6 and set(gains.tolist()[1:]) == {3}
    picked, _ = greedy_max_coverage(cover, min_gain=4, max_sets=10)
    assert picked.tolist() == [0]
    assert greedy_max_coverage(cover, min_gain=3, max_sets=1)[0].tolist() == [0]


def test_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, scene, truth = planted_motions
    hypotheses = ransacov(RansaCovConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    assert_recovers(hypotheses, truth, top=3)
    assert (hypotheses.inlier_counts[:3] >= 120).all()


def test_same_seed_same_hypotheses(planted_motions):
    correspondences, model, scene, _ = planted_motions
    config = RansaCovConfig(num_hypotheses=2000)
    first = ransacov(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    second = ransacov(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    np.testing.assert_array_equal(first.transforms, second.transforms)


def test_noise_and_empty_input_give_no_instances(planted_motions, noise_only):
    _, model, scene, _ = planted_motions
    noise = ransacov(RansaCovConfig(), correspondences=noise_only, model=model, scene=scene)["hypotheses"]
    assert (noise.inlier_counts < 20).all()
    empty = Correspondences(np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(ransacov(RansaCovConfig(), correspondences=empty, model=model, scene=scene)["hypotheses"]) == 0


def test_bad_input_raises_a_clear_error(planted_motions):
    correspondences, model, scene, _ = planted_motions
    bad = Correspondences(np.array([0, 1, 2]), np.array([0, 1, len(scene)]), np.ones(3))
    with pytest.raises(ValueError, match="ransacov: correspondences.scene_rows"):
        ransacov(RansaCovConfig(), correspondences=bad, model=model, scene=scene)
    with pytest.raises(ValueError, match="min_gain"):
        ransacov(RansaCovConfig(min_gain=1), correspondences=correspondences, model=model, scene=scene)
