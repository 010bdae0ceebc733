"""The training-sample loader: aligned numpy arrays, voxel downsampling, the derived cache."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dataset.loader import SceneDataset, iter_samples, sample_mesh_surface, voxel_downsample
from plugins.dataset.synthetic.generate import generate_dataset, tiny_dataset_config


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return generate_dataset(tiny_dataset_config(), cache_dir=tmp_path_factory.mktemp("cache"))


def test_samples_are_aligned_arrays(root):
    dataset = SceneDataset(root, "test", voxel_size=0.05, model_samples=5000)
    assert len(dataset) == 3
    for sample, tier in zip(dataset, ["easy", "medium", "hard"]):
        n = len(sample.scene_points)
        assert sample.scene_points.dtype == np.float32 and sample.scene_points.shape == (n, 3)
        assert sample.labels.dtype == np.int32 and sample.labels.shape == (n,)
        assert sample.model_points.dtype == np.float32 and sample.model_points.shape[1] == 3
        assert sample.gt_poses.shape == (len(sample.visible_fraction), 4, 4)
        instances = set(np.unique(sample.labels[sample.labels >= 0]))
        assert instances <= set(range(len(sample.gt_poses)))
        assert sample.tier == tier
        # downsampled: at most one point per 5 cm voxel
        cells = np.floor(sample.scene_points / 0.05).astype(np.int64)
        assert len(np.unique(cells, axis=0)) == n


def test_derived_cache_gives_the_same_sample(root):
    first = SceneDataset(root, "test", voxel_size=0.05, model_samples=5000)[2]
    assert list((root / "derived").rglob("test_00002.npz"))
    again = SceneDataset(root, "test", voxel_size=0.05, model_samples=5000)[2]
    for name in ("scene_points", "labels", "model_points", "gt_poses", "visible_fraction"):
        assert np.array_equal(getattr(first, name), getattr(again, name)), name


def test_full_resolution_and_tier_filter(root):
    samples = list(iter_samples(root, "test", voxel_size=0.0, model_samples=2000, tiers=["hard"]))
    assert [s.scene_id for s in samples] == ["test_00002"]
    assert len(samples[0].model_points) == 2000


def test_missing_split_says_how_to_generate(root):
    with pytest.raises(ValueError, match="no 'train' scenes.*splits=\\['train'\\]"):
        SceneDataset(root, "train")


def test_voxel_downsample_keeps_real_points_and_their_columns():
    rng = np.random.default_rng(0)
    points = rng.random((1000, 3)).astype(np.float32)
    labels = np.arange(1000)
    kept, kept_labels = voxel_downsample(points, 0.25, labels)
    assert len(kept) <= 64 and np.array_equal(points[kept_labels], kept)


def test_mesh_sampling_is_on_the_surface():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    samples = sample_mesh_surface(vertices, np.array([[0, 1, 2]]), 500, seed=1)
    assert np.allclose(samples[:, 2], 0) and np.all(samples[:, :2].sum(axis=1) <= 1 + 1e-9)
    assert np.all(samples >= -1e-12)
