"""union_hypotheses: several estimators' hypotheses joined for filter_optimize."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import InstanceHypotheses
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.estimators.union import UnionHypothesesConfig, union_hypotheses


def _hypotheses(*yaws_and_scores):
    transforms = np.array([make_transform(yaw_rotation(y), [y, 0, 0]) for y, _ in yaws_and_scores]).reshape(-1, 4, 4)
    return InstanceHypotheses(transforms, [s for _, s in yaws_and_scores], np.arange(len(yaws_and_scores)) + 10)


def test_every_source_in_wiring_order():
    first, second = _hypotheses((0.1, 5.0), (0.2, 9.0)), _hypotheses((0.3, 0.5))
    union = union_hypotheses(UnionHypothesesConfig(), hypotheses=[first, second])["hypotheses"]
    np.testing.assert_array_equal(union.transforms, np.concatenate([first.transforms, second.transforms]))
    assert union.scores.tolist() == [5.0, 9.0, 0.5] and union.inlier_counts.tolist() == [10, 11, 10]


def test_each_source_capped_by_its_own_scores():
    first, second = _hypotheses((0.1, 5.0), (0.2, 9.0), (0.4, 7.0)), _hypotheses((0.3, 0.5), (0.5, 0.9))
    union = union_hypotheses(UnionHypothesesConfig(max_per_source=1), hypotheses=[first, second])["hypotheses"]
    assert union.scores.tolist() == [9.0, 0.9]
    empty = union_hypotheses(UnionHypothesesConfig(), hypotheses=[InstanceHypotheses(np.zeros((0, 4, 4)), [], [])])
    assert len(empty["hypotheses"]) == 0
    with pytest.raises(ValueError, match="max_per_source"):
        union_hypotheses(UnionHypothesesConfig(max_per_source=-1), hypotheses=[first])
