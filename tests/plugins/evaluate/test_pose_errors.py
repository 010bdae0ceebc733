"""The pose error distribution: pooled medians and p90 over the hits, and the mean offset in the
robots' base frames, which shows a systematic bias that the TE norm alone hides."""

from __future__ import annotations

import numpy as np

from mrg_pipeline.artefacts import GroundTruth, Registrations
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.evaluate.metrics import EvaluateConfig, aggregate, evaluate


def _scene(offsets_base: list[tuple[float, float, float]], yaws: list[float]):
    truth = np.stack([make_transform(yaw_rotation(yaw), (3.0 * i, 1.0, 0.0)) for i, yaw in enumerate(yaws)])
    predicted = truth.copy()
    for i, offset in enumerate(offsets_base):
        predicted[i, :3, 3] += truth[i, :3, :3] @ np.asarray(offset)  # offset given in the base frame
    n = len(predicted)
    registrations = Registrations(predicted, np.ones(n), np.ones(n), np.full(n, 0.003), np.full(n, 100))
    return evaluate(EvaluateConfig(), registrations, GroundTruth(truth, np.full(len(truth), 0.5)))["metrics"]


def test_offsets_are_measured_in_each_robots_base_frame():
    # Each robot 1 cm off along its own x axis, whatever its yaw: the world-frame offsets cancel.
    metrics = _scene([(0.01, 0.0, 0.0)] * 4, [0.0, np.pi / 2, np.pi, -np.pi / 2])
    assert np.isclose(metrics.scalars["mean_error_base_x_m"], 0.01)
    assert abs(metrics.scalars["mean_error_base_y_m"]) < 1e-12 and abs(metrics.scalars["mean_error_base_z_m"]) < 1e-12


def test_aggregate_pools_the_hits_of_every_scene():
    first = _scene([(0.0, 0.0, 0.002)], [0.3])
    second = _scene([(0.0, 0.0, 0.004), (0.0, 0.0, 0.006), (0.0, 0.0, 0.008)], [0.1, 1.2, -2.0])
    summary = aggregate([first, second])
    assert np.isclose(summary["median_te_m"], 0.005)
    assert np.isclose(summary["p90_te_m"], np.percentile([0.002, 0.004, 0.006, 0.008], 90))
    # Weighted by hits, not a mean of the two scenes' means (0.0035 would be that).
    assert np.isclose(summary["mean_error_base_z_m"], 0.005)
    assert summary["median_re_deg"] < 1e-6
