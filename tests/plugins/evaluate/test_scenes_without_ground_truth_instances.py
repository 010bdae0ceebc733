"""Scenes whose ground truth is known but holds no instance (a scan of distractors only): they count
in precision only, as in PointCLM's and MIRETR's evaluation, never as free recall (issue 17)."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from mrg_pipeline.artefacts import GroundTruth, Registrations
from plugins.benchmark.benchmark import _strict, markdown_table, summarise
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.evaluate.metrics import MODES, EvaluateConfig, aggregate, evaluate

ROBOT = make_transform(yaw_rotation(0.3), [1.0, 2.0, 0.0])


def _predictions(count: int) -> Registrations:
    transforms = np.repeat(ROBOT[None], count, axis=0)
    return Registrations(transforms, np.ones(count), np.ones(count), np.zeros(count), np.zeros(count, np.int64))


def _score(n_pred: int, n_gt: int):
    truth = GroundTruth(np.repeat(ROBOT[None], n_gt, axis=0), np.ones(n_gt))
    return evaluate(EvaluateConfig(), registrations=_predictions(n_pred), ground_truth=truth)["metrics"]


def test_no_instance_and_no_prediction_has_undefined_recall():
    s = _score(0, 0).scalars
    for mode in MODES:
        assert math.isnan(s[f"recall_{mode}"]) and math.isnan(s[f"f1_{mode}"])
        assert s[f"precision_{mode}"] == 1.0  # nothing claimed, nothing wrong


def test_predictions_on_a_scene_without_instances_cost_precision_and_give_no_recall():
    s = _score(2, 0).scalars
    for mode in MODES:
        assert s[f"precision_{mode}"] == 0.0 and math.isnan(s[f"recall_{mode}"]) and math.isnan(s[f"f1_{mode}"])


def test_aggregate_leaves_such_scenes_out_of_the_recall_mean_only():
    found = _score(1, 1)           # recall 1, precision 1
    distractors = _score(1, 0)     # recall undefined, precision 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" on the way
        result = aggregate([found, distractors])
    for mode in MODES:
        assert result[f"MR_{mode}"] == 1.0 and result[f"MP_{mode}"] == 0.5
        assert result[f"MF_{mode}"] == pytest.approx(2 * 0.5 / 1.5)
    assert result["n_scenes"] == 2 and result["n_scenes_recall"] == 1 and result["n_gt"] == 1


def test_only_scenes_without_instances_give_an_undefined_recall_mean():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = aggregate([_score(0, 0), _score(1, 0)])
    assert math.isnan(result["MR_o2o"]) and math.isnan(result["MF_o2o"]) and result["MP_o2o"] == 0.5
    assert result["n_scenes_recall"] == 0


def test_benchmark_summary_and_its_json_handle_the_undefined_recall():
    entries = [{"metrics": _score(1, 1), "seconds": 1.0, "status": "ok"},
               {"metrics": _score(0, 0), "seconds": 3.0, "status": "ok"}]
    summary = summarise(entries)
    assert summary["MR_o2o"] == 1.0 and summary["MP_o2o"] == 1.0 and summary["MF_o2o"] == 1.0
    assert summary["seconds_per_scene"] == 2.0
    scene = _strict(_score(0, 0).scalars)
    assert scene["recall_o2o"] is None and scene["precision_o2o"] == 1.0  # strict JSON: null, not NaN
    json.dumps(scene, allow_nan=False)
    only_empty = summarise(entries[1:])
    assert "| all | 1 | 0 | 0 | - |" in markdown_table({"all": only_empty})
