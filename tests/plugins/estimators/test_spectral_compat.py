"""spectral_compat (learning-free PointCLM): the eigengap counts planted motions; deterministic; clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences
from plugins.estimators.spectral_compat import SpectralCompatConfig as Config
from plugins.estimators.spectral_compat import spectral_compat, spectral_embedding


def test_eigengap_counts_the_blocks_of_a_block_diagonal_similarity():
    rng = np.random.default_rng(0)
    sizes = (30, 20, 25)
    weights = np.zeros((75, 75))
    start = 0
    for size in sizes:
        block = rng.uniform(0.5, 1.0, (size, size))
        weights[start:start + size, start:start + size] = (block + block.T) / 2
        start += size
    weights += 0.01 * rng.random((75, 75))     # weak links between the blocks
    weights = (weights + weights.T) / 2
    np.fill_diagonal(weights, 0.0)
    k, embedding, laplacian = spectral_embedding(weights, max_clusters=10)
    assert k == 3 and embedding.shape == (75, 3)
    assert laplacian[0] == pytest.approx(0.0, abs=1e-8) and laplacian[3] - laplacian[2] > 0.5
    np.testing.assert_allclose(np.linalg.norm(embedding, axis=1), 1.0)


def test_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, scene, truth = planted_motions
    hypotheses = spectral_compat(Config(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    assert_recovers(hypotheses, truth, top=3)
    assert (hypotheses.inlier_counts[:3] >= 120).all()


def test_same_seed_same_hypotheses(planted_motions):
    correspondences, model, scene, _ = planted_motions
    config = Config(ransac_samples=500)
    first = spectral_compat(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    second = spectral_compat(config, correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    np.testing.assert_array_equal(first.transforms, second.transforms)


def test_noise_and_empty_input_give_no_instances(planted_motions, noise_only):
    _, model, scene, _ = planted_motions
    noise = spectral_compat(Config(), correspondences=noise_only, model=model, scene=scene)["hypotheses"]
    assert (noise.inlier_counts < 20).all()
    empty = Correspondences(np.zeros(0), np.zeros(0), np.zeros(0))
    assert len(spectral_compat(Config(), correspondences=empty, model=model, scene=scene)["hypotheses"]) == 0


def test_bad_input_raises_a_clear_error(planted_motions):
    correspondences, model, scene, _ = planted_motions
    with pytest.raises(ValueError, match="max_clusters"):
        spectral_compat(Config(max_clusters=0), correspondences=correspondences, model=model, scene=scene)
    with pytest.raises(ValueError, match="spectral_compat: correspondences.scene_rows"):
        spectral_compat(Config(), correspondences=Correspondences([0], [len(scene) + 1], [1.0]), model=model,
                        scene=scene)
