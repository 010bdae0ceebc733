"""direct_registrations: an estimator's hypotheses, unfiltered, as registrations (the paper's baseline rows)."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import InstanceHypotheses
from plugins.estimators.direct import DirectRegistrationsConfig, direct_registrations


def test_keeps_every_hypothesis_in_order_and_measures_overlap(toy_preprocessed, toy_poses):
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    wrong = toy_poses[0].copy()
    wrong[:3, 3] += [0.0, 0.0, 5.0]            # 5 m above the floor: overlaps nothing
    transforms = np.concatenate([toy_poses, wrong[None], toy_poses[:1]])  # a duplicate stays a duplicate
    hypotheses = InstanceHypotheses(transforms, np.array([0.9, 0.8, 0.7, 1.5, 0.1]), np.arange(5))
    registrations = direct_registrations(DirectRegistrationsConfig(), hypotheses=hypotheses, model=model,
                                         scene=scene)["registrations"]
    np.testing.assert_array_equal(registrations.transforms, transforms)
    np.testing.assert_allclose(registrations.scores, [0.9, 0.8, 0.7, 1.0, 0.1])
    assert (registrations.overlap[:3] > 0.3).all() and registrations.overlap[3] == 0
    assert registrations.overlap[4] == pytest.approx(registrations.overlap[0])
    assert (registrations.rmse[:3] > 0).all() and (registrations.rmse[:3] < 0.05).all()
    limited = direct_registrations(DirectRegistrationsConfig(max_instances=2), hypotheses=hypotheses, model=model,
                                   scene=scene)["registrations"]
    assert len(limited) == 2


def test_no_hypotheses_no_registrations(toy_preprocessed):
    empty = InstanceHypotheses(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0, np.int64))
    out = direct_registrations(DirectRegistrationsConfig(), hypotheses=empty, model=toy_preprocessed["model_coarse"],
                               scene=toy_preprocessed["scene_coarse"])["registrations"]
    assert len(out) == 0
