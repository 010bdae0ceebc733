"""evaluate / aggregate on hand-made prediction sets (paper Section 4.1 metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrg_pipeline.artefacts import GroundTruth, Metrics, Registrations, TriangleMesh
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from mrg_pipeline.geometry import make_transform, yaw_rotation
from mrg_pipeline.registry import REGISTRY
from plugins.evaluate.metrics import EvaluateConfig, aggregate, evaluate, one_to_one

GT = [
    make_transform(yaw_rotation(0.3), [1.0, 2.0, 0.0]),
    make_transform(yaw_rotation(-1.2), [4.0, -1.0, 0.0]),
    make_transform(yaw_rotation(2.0), [-3.0, 0.5, 0.1]),
]


def tilt(transform: np.ndarray, degrees: float) -> np.ndarray:
    """``transform`` with its rotation changed by ``degrees`` about x (RE = |degrees|)."""
    angle = np.radians(degrees)
    c, s = np.cos(angle), np.sin(angle)
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return make_transform(transform[:3, :3] @ rx, transform[:3, 3])


def shift(transform: np.ndarray, metres: float, direction=(0.6, 0.8, 0.0)) -> np.ndarray:
    """``transform`` moved by ``metres`` along a unit direction (TE = |metres|)."""
    moved = transform.copy()
    moved[:3, 3] += metres * np.asarray(direction)
    return moved


def predictions(*transforms) -> Registrations:
    j = len(transforms)
    return Registrations(np.array(transforms).reshape(j, 4, 4), np.ones(j), np.ones(j), np.zeros(j),
                         np.zeros(j, np.int64))


def score(preds: Registrations, gt=GT, **config) -> Metrics:
    truth = GroundTruth(np.array(gt).reshape(len(gt), 4, 4), np.ones(len(gt)))
    result = evaluate(EvaluateConfig(**config), registrations=preds, ground_truth=truth)
    assert set(result) == {"metrics"}
    return result["metrics"]


def test_stage_is_registered_with_its_ports():
    spec = REGISTRY.get("evaluate")
    assert spec.func is evaluate
    assert spec.inputs == {"registrations": Registrations, "ground_truth": GroundTruth, "model": TriangleMesh}
    assert spec.fan_in == ("registrations", "model") and spec.optional_inputs == ("model",)
    assert spec.outputs == {"metrics": Metrics}
    defaults = EvaluateConfig()
    assert (defaults.rotation_threshold_deg, defaults.translation_threshold_m) == (15.0, 0.2)
    assert (defaults.strict_rotation_threshold_deg, defaults.strict_translation_threshold_m) == (2.0, 0.02)


def test_perfect_predictions():
    metrics = score(predictions(GT[2], GT[0], GT[1]))
    s = metrics.scalars
    assert s["n_gt"] == 3 and s["n_pred"] == 3
    for mode in ("o2o", "pointclm", "o2o_strict", "pointclm_strict"):
        assert s[f"recall_{mode}"] == s[f"precision_{mode}"] == s[f"f1_{mode}"] == 1.0
        assert s[f"successes_{mode}"] == 3
    np.testing.assert_array_equal(metrics.matched_ground_truth, [2, 0, 1])
    np.testing.assert_allclose(metrics.rotation_error_deg, 0.0, atol=1e-5)
    np.testing.assert_allclose(metrics.translation_error_m, 0.0, atol=1e-12)
    assert s["mean_re_deg"] == pytest.approx(0.0, abs=1e-5) and s["mean_te_m"] == pytest.approx(0.0, abs=1e-12)


def test_duplicate_is_a_false_positive_one_to_one_but_a_pointclm_success():
    # GT[0] found twice (the second copy 5 cm off), GT[1] once, GT[2] missed.
    metrics = score(predictions(shift(GT[0], 0.05), GT[0], GT[1]))
    s = metrics.scalars
    # One-to-one: the exact copy wins GT[0] (smallest TE), the other is a false positive.
    np.testing.assert_array_equal(metrics.matched_ground_truth, [-1, 0, 1])
    assert s["successes_o2o"] == 2
    assert s["precision_o2o"] == pytest.approx(2 / 3) and s["recall_o2o"] == pytest.approx(2 / 3)
    # PointCLM: all three predictions hit some GT; two of the three GTs are recalled.
    assert s["successes_pointclm"] == 3 and s["recalled_pointclm"] == 2
    assert s["precision_pointclm"] == 1.0 and s["recall_pointclm"] == pytest.approx(2 / 3)
    assert s["f1_pointclm"] == pytest.approx(2 * 1.0 * (2 / 3) / (1.0 + 2 / 3))
    # The duplicate's errors are against the nearest GT (by TE).
    assert metrics.translation_error_m[0] == pytest.approx(0.05)
    assert metrics.rotation_error_deg[0] == pytest.approx(0.0, abs=1e-5)


def test_pointclm_recall_never_exceeds_one():
    s = score(predictions(GT[0], GT[0], shift(GT[0], 0.01)), gt=GT[:1]).scalars
    assert s["recall_pointclm"] == 1.0 and s["precision_pointclm"] == 1.0 and s["successes_pointclm"] == 3
    assert s["recall_o2o"] == 1.0 and s["precision_o2o"] == pytest.approx(1 / 3)


def test_a_miss():
    far = make_transform(np.eye(3), [20.0, 20.0, 0.0])
    metrics = score(predictions(GT[0], far))
    s = metrics.scalars
    np.testing.assert_array_equal(metrics.matched_ground_truth, [0, -1])
    assert s["recall_o2o"] == pytest.approx(1 / 3) and s["precision_o2o"] == 0.5
    assert s["recall_pointclm"] == pytest.approx(1 / 3) and s["precision_pointclm"] == 0.5
    nearest = np.linalg.norm(np.array(GT)[:, :3, 3] - far[:3, 3], axis=1).min()
    assert metrics.translation_error_m[1] == pytest.approx(nearest)


def test_rotation_threshold_is_inclusive_and_16_degrees_fails():
    metrics = score(predictions(tilt(GT[0], 16.0), tilt(GT[1], 14.9)))
    s = metrics.scalars
    np.testing.assert_array_equal(metrics.matched_ground_truth, [-1, 1])
    np.testing.assert_allclose(metrics.rotation_error_deg, [16.0, 14.9], atol=1e-6)
    assert s["successes_o2o"] == 1 and s["successes_pointclm"] == 1
    assert s["successes_o2o_strict"] == 0
    # 15 deg exactly (up to arccos rounding) still passes at the 15 deg threshold.
    assert score(predictions(tilt(GT[0], 15.0 - 1e-6))).scalars["successes_o2o"] == 1


def test_translation_thresholds_paper_and_strict():
    metrics = score(predictions(shift(GT[0], 0.015), shift(GT[1], 0.03), shift(GT[2], 0.25)))
    s = metrics.scalars
    np.testing.assert_allclose(metrics.translation_error_m, [0.015, 0.03, 0.25], atol=1e-12)
    # Paper thresholds (0.2 m): 1.5 cm and 3 cm pass, 25 cm fails.
    np.testing.assert_array_equal(metrics.matched_ground_truth, [0, 1, -1])
    assert s["successes_o2o"] == 2 and s["recall_o2o"] == pytest.approx(2 / 3)
    # Strict (2 cm): only the 1.5 cm prediction passes.
    assert s["successes_o2o_strict"] == 1 and s["successes_pointclm_strict"] == 1
    assert s["recall_o2o_strict"] == pytest.approx(1 / 3) and s["precision_o2o_strict"] == pytest.approx(1 / 3)
    # Mean errors over the one-to-one hits at the paper thresholds.
    assert s["mean_te_m"] == pytest.approx((0.015 + 0.03) / 2)


def test_assignment_maximises_hits_before_minimising_error():
    # Greedy nearest matching would give GT[0] to prediction 0 (TE 1 cm) and leave
    # prediction 1 (which only hits GT[0]) unmatched; the optimum matches both.
    near_both = shift(GT[0], 0.01)
    only_first = shift(GT[0], 0.15)
    gt = [GT[0], shift(GT[0], 0.1, direction=(-0.6, -0.8, 0.0))]
    # near_both: TE 0.01 to gt0, 0.11 to gt1 (hits both); only_first: 0.15 to gt0, 0.25 to gt1.
    metrics = score(predictions(near_both, only_first), gt=gt)
    np.testing.assert_array_equal(metrics.matched_ground_truth, [1, 0])
    assert metrics.scalars["successes_o2o"] == 2


def test_one_to_one_tie_break_by_translation_error():
    hits = np.array([[True, True], [True, True]])
    te = np.array([[0.10, 0.01], [0.02, 0.15]])
    np.testing.assert_array_equal(one_to_one(hits, te, 0.2), [1, 0])
    te = np.array([[0.01, 0.10], [0.15, 0.02]])
    np.testing.assert_array_equal(one_to_one(hits, te, 0.2), [0, 1])


def test_empty_set_conventions():
    empty_gt = score(predictions(), gt=[]).scalars
    # No instance to recall: recall and F1 undefined (the scene counts in precision only).
    assert empty_gt["precision_o2o"] == 1.0 and math.isnan(empty_gt["recall_o2o"]) and math.isnan(empty_gt["f1_o2o"])
    no_pred = score(predictions()).scalars
    assert no_pred["precision_o2o"] == 0.0 and no_pred["recall_o2o"] == 0.0 and no_pred["f1_o2o"] == 0.0
    assert math.isnan(no_pred["mean_re_deg"]) and math.isnan(no_pred["mean_te_m"])
    spurious = score(predictions(GT[0]), gt=[])
    assert spurious.scalars["precision_pointclm"] == 0.0 and math.isnan(spurious.scalars["recall_pointclm"])
    np.testing.assert_array_equal(spurious.matched_ground_truth, [-1])
    assert np.isnan(spurious.rotation_error_deg).all() and np.isnan(spurious.translation_error_m).all()


def test_unknown_ground_truth_gives_empty_metrics():
    result = evaluate(EvaluateConfig(), registrations=predictions(GT[0]), ground_truth=GroundTruth.unknown())
    metrics = result["metrics"]
    assert metrics.scalars == {}
    assert len(metrics.rotation_error_deg) == len(metrics.translation_error_m) == len(metrics.matched_ground_truth) == 0


def test_inputs_are_not_modified():
    preds = predictions(GT[0], shift(GT[1], 0.03))
    truth = GroundTruth(np.array(GT), np.ones(3))
    before = preds.transforms.copy(), truth.transforms.copy()
    evaluate(EvaluateConfig(), registrations=preds, ground_truth=truth)
    np.testing.assert_array_equal(preds.transforms, before[0])
    np.testing.assert_array_equal(truth.transforms, before[1])


def test_metrics_survive_the_cache_codec(tmp_path):
    metrics = score(predictions())  # NaN mean errors included
    path = tmp_path / "entry.mcap"
    with open(path, "wb") as stream:
        write_artefacts(stream, {"metrics": metrics}, {"stage": "evaluate"})
    loaded = read_artefacts(path, {"metrics": Metrics})["metrics"]
    assert loaded.scalars.keys() == metrics.scalars.keys()
    assert math.isnan(loaded.scalars["mean_te_m"]) and loaded.scalars["recall_o2o"] == 0.0


def test_aggregate_mf_is_from_the_means_not_the_mean_of_f():
    # Scene A: recall 1, precision 1/3 (two duplicates). Scene B: recall 1/3, precision 1.
    scene_a = score(predictions(GT[0], shift(GT[0], 0.3), shift(GT[0], 0.4)), gt=GT[:1])
    scene_b = score(predictions(GT[1]))
    a, b = scene_a.scalars, scene_b.scalars
    assert (a["recall_o2o"], a["precision_o2o"]) == (1.0, pytest.approx(1 / 3))
    assert (b["recall_o2o"], b["precision_o2o"]) == (pytest.approx(1 / 3), 1.0)
    result = aggregate([scene_a, scene_b, Metrics({}, [], [], [])])  # unknown-GT scene skipped
    assert result["n_scenes"] == 2
    mr, mp = (1 + 1 / 3) / 2, (1 / 3 + 1) / 2
    assert result["MR_o2o"] == pytest.approx(mr) and result["MP_o2o"] == pytest.approx(mp)
    assert result["MF_o2o"] == pytest.approx(2 * mr * mp / (mr + mp))  # = 2/3
    mean_of_f = (a["f1_o2o"] + b["f1_o2o"]) / 2  # = 1/2
    assert abs(result["MF_o2o"] - mean_of_f) > 0.1
    for mode in ("pointclm", "o2o_strict", "pointclm_strict"):
        assert {f"MR_{mode}", f"MP_{mode}", f"MF_{mode}"} <= set(result)
    assert result["n_gt"] == 4 and result["n_pred"] == 4


def test_aggregate_of_nothing_is_nan():
    result = aggregate([])
    assert result["n_scenes"] == 0 and math.isnan(result["MF_o2o"])


def _mesh(name: str) -> TriangleMesh:
    return TriangleMesh(np.eye(3, dtype=np.float32), name=name)


def test_several_models_hit_only_their_own_ground_truth():
    # GT 0 and 2 are ur10s, GT 1 a ur5; a ur5 prediction exactly on a ur10 is a false positive.
    truth = GroundTruth(np.array(GT), np.ones(3), model_names=["ur10", "ur5", "ur10"])
    ur10 = predictions(GT[0], GT[1])
    ur5 = predictions(GT[1], GT[2])
    metrics = evaluate(EvaluateConfig(), registrations=[ur10, ur5], ground_truth=truth,
                       model=[_mesh("ur10"), _mesh("ur5")])["metrics"]
    s = metrics.scalars
    assert s["n_gt"] == 3 and s["n_pred"] == 4
    assert s["successes_o2o"] == 2 and s["recall_o2o"] == pytest.approx(2 / 3)
    # indices refer to the ground truth as given: ur10 on GT 0, ur5 on GT 1
    assert metrics.matched_ground_truth.tolist() == [0, -1, 1, -1]
    # the ur10 prediction on the ur5 is compared with the nearest ur10 (GT 0 or 2), not with the ur5
    assert metrics.translation_error_m[1] > 1.0


def test_ground_truth_of_models_not_looked_for_is_not_counted():
    truth = GroundTruth(np.array(GT), np.ones(3), model_names=["ur10", "ur5", "ur10"])
    metrics = evaluate(EvaluateConfig(), registrations=[predictions(GT[0], GT[2])], ground_truth=truth,
                       model=[_mesh("ur10")])["metrics"]
    assert metrics.scalars["n_gt"] == 2 and metrics.scalars["recall_o2o"] == 1.0
    assert metrics.matched_ground_truth.tolist() == [0, 2]
    with pytest.raises(ValueError, match=r"none of the run's \['panda'\].*input.model_name"):
        evaluate(EvaluateConfig(), registrations=[predictions(GT[0])], ground_truth=truth, model=[_mesh("panda")])
    with pytest.raises(ValueError, match=r"need the model input"):
        evaluate(EvaluateConfig(), registrations=[predictions(GT[0])], ground_truth=truth)
