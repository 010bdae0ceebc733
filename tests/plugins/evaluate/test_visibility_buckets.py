"""Recall by visibility bucket: evaluate's per-scene counts and aggregate's pooled recall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrg_pipeline.artefacts import GroundTruth, Registrations
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.evaluate.metrics import (
    VISIBILITY_EDGES, EvaluateConfig, aggregate, bucket_counts, bucket_index, bucket_labels, evaluate, proposed_counts,
)

GT = np.array([make_transform(yaw_rotation(0.1 * i), [2.0 * i, 0.0, 0.0]) for i in range(4)])


def _score(visible, hit_rows):
    truth = GroundTruth(GT[: len(visible)], np.asarray(visible, np.float64))
    predicted = GT[list(hit_rows)].reshape(-1, 4, 4)
    j = len(predicted)
    registrations = Registrations(predicted, np.ones(j), np.ones(j), np.zeros(j), np.zeros(j, np.int64))
    return evaluate(EvaluateConfig(), registrations=registrations, ground_truth=truth)["metrics"]


def test_bucket_edges_and_labels():
    # a value on an edge belongs to the bucket above it
    np.testing.assert_array_equal(bucket_index([0.0, 0.049, 0.05, 0.2, 0.3, 0.6, 1.0], VISIBILITY_EDGES),
                                  [0, 0, 1, 2, 3, 4, 4])
    assert bucket_labels(VISIBILITY_EDGES) == ["<5", "5-15", "15-30", "30-60", ">=60"]
    assert bucket_labels((300, 600, 1000), 1.0) == ["<300", "300-600", "600-1000", ">=1000"]


def test_evaluate_counts_instances_and_hits_per_visibility_bucket():
    scalars = _score([0.03, 0.2, 0.7, 0.25], hit_rows=[0, 2]).scalars
    assert [scalars[f"n_gt_visible_{i}"] for i in range(5)] == [1, 0, 2, 0, 1]
    assert [scalars[f"recalled_visible_{i}"] for i in range(5)] == [1, 0, 0, 0, 1]


def test_a_duplicate_does_not_recall_a_second_instance_in_its_bucket():
    # two predictions on robot 0: one-to-one, robot 1 (same bucket) stays missed
    scalars = _score([0.2, 0.2], hit_rows=[0, 0]).scalars
    assert scalars["n_gt_visible_2"] == 2 and scalars["recalled_visible_2"] == 1


def test_aggregate_pools_buckets_over_instances_not_scenes():
    first = _score([0.03, 0.03, 0.03, 0.7], hit_rows=[0, 3])      # bucket 0: 1 of 3
    second = _score([0.03], hit_rows=[0])                         # bucket 0: 1 of 1
    result = aggregate([first, second])
    assert result["n_gt_visible_0"] == 4 and result["recall_visible_0"] == pytest.approx(0.5)
    assert result["n_gt_visible_4"] == 1 and result["recall_visible_4"] == 1.0
    assert result["n_gt_visible_1"] == 0 and math.isnan(result["recall_visible_1"])


def test_other_bucket_names_pool_too():
    counts = bucket_counts([100, 700, 2000], [False, True, True], (300, 600, 1000), "visible_points")
    assert counts["n_gt_visible_points_0"] == 1 and counts["recalled_visible_points_0"] == 0
    first = _score([0.5], hit_rows=[0])
    first.scalars.update(counts)
    result = aggregate([first])
    assert result["recall_visible_points_0"] == 0.0 and result["recall_visible_points_2"] == 1.0
    assert result["recall_visible_3"] == 1.0  # the visible-fraction buckets are still there
    with pytest.raises(ValueError, match="bucket_counts: 2 values for 3 instances"):
        bucket_counts([1, 2], [True, True, False], (300,), "x")


def test_an_unknown_visibility_is_in_no_bucket():
    # NaN sorts past every edge: without the mask an instance of unknown visibility would count
    # as a well-visible robot (Scan2CAD ground truth has no visible fraction).
    counts = bucket_counts(np.array([np.nan, 0.02, np.nan]), np.array([False, True, True]),
                           VISIBILITY_EDGES, "visible")
    n = len(VISIBILITY_EDGES) + 1
    assert sum(counts[f"n_gt_visible_{i}"] for i in range(n)) == 1
    assert counts["n_gt_visible_0"] == 1 and counts["recalled_visible_0"] == 1
    assert counts[f"n_gt_visible_{n - 1}"] == 0


def test_proposed_counts_the_robots_with_a_hypothesis_within_the_thresholds():
    """Robot 0 has a hypothesis 5 cm / 3 degrees off, robot 1 one 30 cm off, robot 2 one turned 20
    degrees, robot 3 none: one of four proposed; pooled over two scenes by aggregate."""
    truth = GroundTruth(GT, np.full(4, 0.5))
    near = GT[0].copy()
    near[:3, 3] += [0.05, 0.0, 0.0]
    near[:3, :3] = near[:3, :3] @ yaw_rotation(np.radians(3.0))
    shifted, turned = GT[1].copy(), GT[2].copy()
    shifted[:3, 3] += [0.3, 0.0, 0.0]
    turned[:3, :3] = turned[:3, :3] @ yaw_rotation(np.radians(20.0))
    counts = proposed_counts(np.stack([near, shifted, turned]), truth, EvaluateConfig())
    assert counts == {"n_gt_proposed_0": 4, "recalled_proposed_0": 1}
    assert proposed_counts(np.zeros((0, 4, 4)), truth, EvaluateConfig())["recalled_proposed_0"] == 0
    assert proposed_counts(GT, GroundTruth.unknown(), EvaluateConfig()) == {}
    named = GroundTruth(GT, np.full(4, 0.5), model_names=["ur10"] * 4)
    assert proposed_counts(GT, named, EvaluateConfig()) == {}  # which rows count is evaluate's to say
    metrics = _score([0.5, 0.5, 0.5, 0.5], [0])
    metrics.scalars.update(counts)
    other = _score([0.5, 0.5], [0, 1])
    other.scalars.update(proposed_counts(GT[:2], GroundTruth(GT[:2], np.full(2, 0.5)), EvaluateConfig()))
    summary = aggregate([metrics, other])
    assert summary["n_gt_proposed_0"] == 6 and math.isclose(summary["recall_proposed_0"], 3 / 6)
