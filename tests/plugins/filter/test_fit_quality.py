"""A fit's score falls with its residual against the scan's noise (issue 17, case 10)."""

from __future__ import annotations

import numpy as np

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import make_transform
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize
from plugins.lib.explained import fit_quality
from plugins.preprocess.preprocess import PreprocessConfig, preprocess


def _filter(clouds, transforms, **config):
    transforms = np.asarray(transforms).reshape(-1, 4, 4)
    hypotheses = InstanceHypotheses(transforms, np.ones(len(transforms)), np.full(len(transforms), 50))
    return filter_optimize(FilterOptimizeConfig(**config), hypotheses=hypotheses, model=clouds["model_coarse"],
                           scene=clouds["scene_coarse"], model_fine=clouds["model_fine"],
                           scene_fine=clouds["scene_fine"])["registrations"]


def test_fit_quality_is_one_at_the_noise_and_falls_above_it():
    assert fit_quality(0.003, 0.003) == 1.0 and fit_quality(0.002, 0.003) == 1.0
    assert 0.55 < fit_quality(0.006, 0.003) < 0.65
    assert fit_quality(0.03, 0.003) < 1e-10
    assert fit_quality(float("nan"), 0.003) == 0.0


def test_true_fits_score_their_overlap(toy_preprocessed, toy_poses):
    found = _filter(toy_preprocessed, toy_poses)
    assert len(found) == 3
    assert (found.scores >= 0.9 * found.overlap).all() and (found.scores <= found.overlap + 1e-12).all()


def test_a_robot_laid_on_a_coarse_terrain_tile_never_scores_high(toy_mesh):
    """An airborne-like tile (0.4 m spacing, 2 cm noise, rolling ground and sparse vegetation):
    at that spacing any placement "overlaps" (d_th is 0.6 m), but its residual is tens of noise
    levels, so the score stays near 0 whatever the overlap."""
    rng = np.random.default_rng(3)
    x, y = np.meshgrid(np.arange(-10.0, 10.0, 0.4), np.arange(-10.0, 10.0, 0.4))
    ground = np.column_stack([x.ravel(), y.ravel(), 0.3 * np.sin(0.5 * x.ravel()) * np.cos(0.4 * y.ravel())])
    ground += rng.normal(0.0, 0.02, ground.shape)
    vegetation = np.column_stack([rng.uniform(-10, 10, (400, 2)), rng.uniform(0.5, 6.0, 400)])
    points = np.concatenate([ground, vegetation])
    config = PreprocessConfig(remove_floor=False, voxel_size=0.03, fine_voxel_size=0.01)
    clouds = preprocess(config, scene=PointCloud(points, origin=np.zeros(3)), model=toy_mesh)
    found = _filter(clouds, make_transform(np.eye(3), (0.0, 0.0, 0.1)), min_overlap=0.0, min_overlap_explained=0.0,
                    max_shared=1.0)
    assert len(found) == 1
    assert found.overlap[0] > 0.5, "the test needs a placement that overlaps at this spacing"
    assert found.rmse[0] > 0.05 and found.scores[0] < 0.1
