"""resolve_models: several models' instances in one list, a look-alike on another model's points dropped."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.filter.resolve_models import ResolveModelsConfig, resolve_models


def _grid_box(size, spacing=0.02) -> np.ndarray:
    """Points on the surface of an axis-aligned box with one corner at the origin, (N, 3) float64."""
    axes = [np.arange(0.0, s + 1e-9, spacing) for s in size]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    on_face = np.isclose(points, 0).any(1) | np.isclose(points, size).any(1)
    return points[on_face]


# "big" is a tall column with a cube on top; "small" is the cube alone: it fits inside big's points.
SMALL = _grid_box((0.3, 0.3, 0.3))
BIG = np.concatenate([_grid_box((0.3, 0.3, 0.9)), SMALL + [0, 0, 0.9]])
BIG_POSE = make_transform(yaw_rotation(0.4), [1.0, 1.0, 0.0])
SMALL_POSE = make_transform(yaw_rotation(-0.2), [3.0, 0.5, 0.0])
# the small model on the cube of the big one: a look-alike false positive
ON_BIG = BIG_POSE @ make_transform(np.eye(3), [0, 0, 0.9])


def _placed(points, pose):
    return points @ pose[:3, :3].T + pose[:3, 3]


def _registrations(*poses, score=0.9, count=100):
    n = len(poses)
    return Registrations(np.array(poses).reshape(n, 4, 4), np.full(n, score), np.full(n, score), np.full(n, 0.003),
                         np.full(n, count))


def _scene():
    return PointCloud(np.concatenate([_placed(BIG, BIG_POSE), _placed(SMALL, SMALL_POSE)]).astype(np.float32))


def test_a_look_alike_on_a_larger_models_points_is_dropped():
    result = resolve_models(ResolveModelsConfig(), registrations=[_registrations(BIG_POSE),
                                                                   _registrations(SMALL_POSE, ON_BIG)],
                            model=[PointCloud(BIG.astype(np.float32)), PointCloud(SMALL.astype(np.float32))],
                            scene=[_scene(), _scene()])["registrations"]
    assert result.model_index.tolist() == [0, 1]
    np.testing.assert_allclose(result.transforms, [BIG_POSE, SMALL_POSE])


def test_separate_instances_of_every_model_are_all_kept_in_model_order():
    result = resolve_models(ResolveModelsConfig(), registrations=[_registrations(SMALL_POSE), _registrations(BIG_POSE)],
                            model=[PointCloud(SMALL.astype(np.float32)), PointCloud(BIG.astype(np.float32))],
                            scene=[_scene(), _scene()])["registrations"]
    assert result.model_index.tolist() == [0, 1]
    # max_shared=1 keeps even the look-alike (nothing is ever "more than all" shared)
    everything = resolve_models(ResolveModelsConfig(max_shared=1.0),
                                registrations=[_registrations(BIG_POSE), _registrations(SMALL_POSE, ON_BIG)],
                                model=[PointCloud(BIG.astype(np.float32)), PointCloud(SMALL.astype(np.float32))],
                                scene=[_scene(), _scene()])["registrations"]
    assert everything.model_index.tolist() == [0, 1, 1]


def test_no_instances_and_bad_wiring():
    empty = resolve_models(ResolveModelsConfig(), registrations=[Registrations.empty(), Registrations.empty()],
                           model=[PointCloud(BIG.astype(np.float32))] * 2, scene=[_scene()] * 2)["registrations"]
    assert len(empty) == 0 and empty.model_index.tolist() == []
    with pytest.raises(ValueError, match=r"2 registrations, 1 model and 2 scene inputs"):
        resolve_models(ResolveModelsConfig(), registrations=[Registrations.empty()] * 2,
                       model=[PointCloud(BIG.astype(np.float32))], scene=[_scene()] * 2)


def test_model_index_survives_the_cache_codec(tmp_path):
    plain = _registrations(BIG_POSE, SMALL_POSE)
    registrations = Registrations(plain.transforms, plain.scores, plain.overlap, plain.rmse, plain.inlier_counts,
                                  model_index=[1, 0])
    with open(tmp_path / "entry.mcap", "wb") as stream:
        write_artefacts(stream, {"registrations": registrations}, {})
    loaded = read_artefacts(tmp_path / "entry.mcap")["registrations"]
    assert loaded.model_index.tolist() == [1, 0] and loaded.model_index.dtype == np.int64
    with pytest.raises(ValueError, match=r"model_index"):
        Registrations(registrations.transforms, registrations.scores, registrations.overlap, registrations.rmse,
                      registrations.inlier_counts, model_index=[0])
