"""ppf: point pair feature voting finds the three instances of an asymmetric mesh; deterministic; clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mrg_pipeline.artefacts import PointCloud
from mrg_pipeline.geometry import make_transform
from plugins.estimators.ppf import PPFConfig, align_to_x, grid_subsample, pair_features, ppf


def test_align_to_x_maps_every_normal_onto_x():
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(50, 3))
    normals = np.concatenate([normals / np.linalg.norm(normals, axis=1, keepdims=True), [[1, 0, 0], [-1, 0, 0]]])
    rotations = align_to_x(normals)
    np.testing.assert_allclose(np.einsum("pij,pj->pi", rotations, normals), np.tile([1.0, 0, 0], (52, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-9)


def test_features_are_invariant_and_alpha_is_the_angle_difference():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(40, 3))
    normals = rng.normal(size=(40, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    motion = make_transform(Rotation.random(random_state=3).as_matrix(), [1.0, -2.0, 0.5])
    moved, moved_normals = points @ motion[:3, :3].T + motion[:3, 3], normals @ motion[:3, :3].T
    ref, other = np.repeat(np.arange(40), 40), np.tile(np.arange(40), 40)
    keep = ref != other
    step, angle = 0.05, 2 * np.pi / 30
    key, alpha = pair_features(points, normals, align_to_x(normals), ref[keep], other[keep], step, angle, 16)
    key_moved, alpha_moved = pair_features(moved, moved_normals, align_to_x(moved_normals), ref[keep], other[keep],
                                           step, angle, 16)
    # Quantisation boundaries may flip a handful of keys under float noise; nearly all must agree.
    assert (key == key_moved).mean() > 0.97
    # Per reference point, alpha_s - alpha_m is one constant angle (the rotation about x between frames).
    difference = np.mod(alpha_moved - alpha, 2 * np.pi).reshape(40, 39)
    spread = np.abs(np.angle(np.exp(1j * (difference - difference[:, :1]))))
    assert spread.max() < 1e-6


def test_grid_subsample_keeps_one_point_per_cell():
    points = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.5, 0.5, 0.5], [0.51, 0.5, 0.5]])
    assert grid_subsample(points, 0.1).tolist() == [1, 3] or len(grid_subsample(points, 0.1)) == 2


@pytest.fixture(scope="module")
def ppf_result(toy_preprocessed):
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    return ppf(PPFConfig(), model=model, scene=scene)["hypotheses"]


def test_finds_the_three_instances_of_an_asymmetric_mesh(ppf_result, toy_poses, assert_recovers):
    # Raw PPF poses carry the quantisation (4 % of the diameter, 12 degree bins), averaged over a
    # cluster: within one step of the truth; filter_optimize makes them tight (next test).
    assert_recovers(ppf_result, toy_poses, te_max=0.05, re_max=12.0, top=3)
    assert ((ppf_result.scores >= 0) & (ppf_result.scores <= 1)).all()


def test_refined_by_the_filter_the_poses_are_tight(ppf_result, toy_preprocessed, toy_poses, assert_recovers):
    from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize

    pre = toy_preprocessed
    registrations = filter_optimize(FilterOptimizeConfig(), hypotheses=ppf_result, model=pre["model_coarse"],
                                    scene=pre["scene_coarse"], model_fine=pre["model_fine"],
                                    scene_fine=pre["scene_fine"])["registrations"]
    assert len(registrations) == 3
    assert_recovers(registrations, toy_poses, te_max=0.01, re_max=1.0)


def test_same_input_same_hypotheses(toy_preprocessed, ppf_result):
    again = ppf(PPFConfig(), model=toy_preprocessed["model_coarse"], scene=toy_preprocessed["scene_coarse"])
    np.testing.assert_array_equal(again["hypotheses"].transforms, ppf_result.transforms)


def test_needs_normals_and_points(toy_preprocessed):
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    with pytest.raises(ValueError, match="normals"):
        ppf(PPFConfig(), model=PointCloud(model.points), scene=scene)
    with pytest.raises(ValueError, match=">= 3 points"):
        ppf(PPFConfig(), model=model, scene=scene.subset(np.arange(2)))
    with pytest.raises(ValueError, match="angle_bins"):
        ppf(PPFConfig(angle_bins=2), model=model, scene=scene)


def test_a_scene_without_the_model_gathers_few_votes(toy_preprocessed, ppf_result):
    model = toy_preprocessed["model_coarse"]
    rng = np.random.default_rng(0)
    # A bare floor: a model face may lie on it, but no pose explains the arm's pairs.
    flat = PointCloud(np.column_stack([rng.random((4000, 2)) * 4, np.zeros(4000)]),
                      normals=np.tile([0.0, 0.0, 1.0], (4000, 1)))
    hypotheses = ppf(PPFConfig(), model=model, scene=flat)["hypotheses"]
    assert hypotheses.inlier_counts.max() < 0.2 * np.sort(ppf_result.inlier_counts)[-3]
