"""End to end on the toy scene: preprocess -> fpfh_matching -> sequential_ransac -> filter_optimize."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.registry import REGISTRY, key_fields, load_plugins
from plugins.estimators.sequential_ransac import SequentialRansacConfig, sequential_ransac
from plugins.features.fpfh import FpfhConfig, fpfh_matching
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize


def _pipeline(pre):
    matches = fpfh_matching(FpfhConfig(), model=pre["model_coarse"], scene=pre["scene_coarse"])
    hypotheses = sequential_ransac(SequentialRansacConfig(), correspondences=matches["correspondences"],
                                   model=pre["model_coarse"], scene=pre["scene_coarse"])["hypotheses"]
    return filter_optimize(FilterOptimizeConfig(), hypotheses=hypotheses, model=pre["model_coarse"],
                           scene=pre["scene_coarse"], model_fine=pre["model_fine"],
                           scene_fine=pre["scene_fine"])["registrations"]


@pytest.fixture(scope="module")
def registrations(toy_preprocessed):
    return _pipeline(toy_preprocessed)


def test_recovers_all_three_instances_without_false_positives(registrations, toy_poses, pose_errors):
    assert len(registrations) == 3
    te, re = pose_errors(registrations.transforms, toy_poses)
    match = te.argmin(axis=1)
    assert sorted(match) == [0, 1, 2]
    assert te.min(axis=1).max() < 0.02
    assert re[np.arange(3), match].max() < 2.0


def test_two_runs_are_identical(registrations, toy_preprocessed):
    first, second = registrations, _pipeline(toy_preprocessed)
    np.testing.assert_array_equal(first.transforms, second.transforms)
    np.testing.assert_array_equal(first.scores, second.scores)


EXPECTED_PORTS = {
    "preprocess": ({"scene": PointCloud, "model": TriangleMesh},
                   {"scene_coarse": PointCloud, "scene_fine": PointCloud, "model_coarse": PointCloud,
                    "model_fine": PointCloud}),
    "fpfh_matching": ({"model": PointCloud, "scene": PointCloud},
                      {"correspondences": Correspondences, "model_features": None, "scene_features": None}),
    "sequential_ransac": ({"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
                          {"hypotheses": InstanceHypotheses}),
    "filter_optimize": ({"hypotheses": InstanceHypotheses, "model": PointCloud, "scene": PointCloud,
                         "model_fine": PointCloud, "scene_fine": PointCloud}, {"registrations": Registrations, "candidates": Registrations}),
}


@pytest.mark.parametrize("name", sorted(EXPECTED_PORTS))
def test_stage_is_registered_with_its_ports_and_a_structured_config(name):
    load_plugins()
    spec = REGISTRY.get(name)
    inputs, outputs = EXPECTED_PORTS[name]
    assert spec.inputs == inputs
    assert set(spec.outputs) == set(outputs)
    assert all(kind is None or spec.outputs[port] is kind for port, kind in outputs.items())
    for field in dataclasses.fields(spec.config):
        assert field.default is not dataclasses.MISSING, field.name
        assert isinstance(field.default, (bool, int, float, str)), field.name
    # workers cannot change results: it stays out of the cache key.
    assert "workers" not in key_fields(spec.config)
