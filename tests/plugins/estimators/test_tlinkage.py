"""tlinkage: Tanimoto linkage of preference vectors recovers planted motions; deterministic; clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences
from plugins.estimators.tlinkage import TLinkageConfig, preference_matrix, tanimoto_linkage, tlinkage


def test_linkage_merges_only_rows_that_share_a_preference():
    # Rows 0-2 prefer hypotheses {0, 1}, rows 3-4 prefer {2}, row 5 prefers {3}; row 6 prefers nothing.
    preferences = np.array([
        [1.0, 0.9, 0, 0], [0.8, 1.0, 0, 0], [0.9, 0.7, 0, 0],
        [0, 0, 1.0, 0], [0, 0, 0.6, 0],
        [0, 0, 0, 1.0],
        [0, 0, 0, 0],
    ])
    labels = tanimoto_linkage(preferences)
    assert labels[0] == labels[1] == labels[2]
    assert labels[3] == labels[4] != labels[0]
    assert len({labels[5], labels[6], labels[0], labels[3]}) == 4


def test_linkage_stops_when_the_merged_preference_is_empty():
    # 0 and 1 share hypothesis 0, 1 and 2 share hypothesis 1: once {0, 1} merge (min = [1, 0, 0]),
    # row 2 no longer shares anything with the cluster (T-linkage, unlike single linkage).
    preferences = np.array([[1.0, 0, 0], [1.0, 0.5, 0], [0, 1.0, 1.0]])
    labels = tanimoto_linkage(preferences)
    assert labels[0] == labels[1] != labels[2]


def test_preferences_are_soft_votes_cut_at_the_cutoff():
    transforms = np.eye(4)[None]
    src = np.zeros((3, 3))
    tgt = np.array([[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0]])
    votes = preference_matrix(transforms, src, tgt, tau=0.01, cutoff=0.05)
    np.testing.assert_allclose(votes[:, 0], [1.0, np.exp(-1.0), 0.0], rtol=1e-5)


def test_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, scene, truth = planted_motions
    hypotheses = tlinkage(TLinkageConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    assert_recovers(hypotheses, truth, top=3)
    assert (hypotheses.inlier_counts[:3] >= 120).all()
    assert ((hypotheses.scores >= 0) & (hypotheses.scores <= 1)).all()


def test_same_seed_same_hypotheses(planted_motions):
    correspondences, model, scene, _ = planted_motions
    config = TLinkageConfig(num_hypotheses=1500)
    first = tlinkage(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    second = tlinkage(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    np.testing.assert_array_equal(first.transforms, second.transforms)


def test_noise_and_empty_input_give_no_instances(planted_motions, noise_only):
    _, model, scene, _ = planted_motions
    noise = tlinkage(TLinkageConfig(), correspondences=noise_only, model=model, scene=scene)["hypotheses"]
    assert (noise.inlier_counts < 20).all()
    empty = Correspondences(np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(tlinkage(TLinkageConfig(), correspondences=empty, model=model, scene=scene)["hypotheses"]) == 0


def test_bad_input_raises_a_clear_error(planted_motions):
    correspondences, model, scene, _ = planted_motions
    bad = Correspondences(np.array([0, 1, len(model) + 5]), np.array([0, 1, 2]), np.ones(3))
    with pytest.raises(ValueError, match="tlinkage: correspondences.model_rows"):
        tlinkage(TLinkageConfig(), correspondences=bad, model=model, scene=scene)
    with pytest.raises(ValueError, match="min_cluster_size"):
        tlinkage(TLinkageConfig(min_cluster_size=2), correspondences=correspondences, model=model, scene=scene)
    with pytest.raises(ValueError, match=">= 3 points"):
        tlinkage(TLinkageConfig(), correspondences=bad, model=model.subset(np.arange(2)), scene=scene)
