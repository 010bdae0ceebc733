"""Planted multi-instance correspondence problems for the comparison estimators' tests."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mrg_pipeline.artefacts import Correspondences, PointCloud
from mrg_pipeline.geometry import local_to_world, make_transform, transform_points

PLANTED_MOTIONS = (((20, 0, 0), (0, 0, 0)), ((150, 10, 5), (3, 0, 0)), ((-80, -5, 0), (0, 3, 0)))


def planted_problem(model: PointCloud, seed: int = 5, per_instance: int = 150, outlier_fraction: float = 0.6,
                    noise: float = 0.003):
    """Three copies of ``model`` 3 m apart plus clutter; ``per_instance`` true pairs each, the rest
    (``outlier_fraction`` of all correspondences) random pairs. Returns (correspondences, model,
    scene, world-frame truth (3, 4, 4))."""
    rng = np.random.default_rng(seed)
    motions = np.stack([make_transform(Rotation.from_euler("zyx", angles, degrees=True).as_matrix(), offset)
                        for angles, offset in PLANTED_MOTIONS])
    copies = [transform_points(m, model.points) + rng.normal(0, noise, (len(model), 3)) for m in motions]
    clutter = rng.random((1500, 3)) * [5, 5, 1.5] - [1, 1, 0]
    scene = PointCloud(np.concatenate(copies + [clutter]), origin=np.array([100.0, 200.0, 0.0]))
    model_rows, scene_rows = [], []
    for j in range(len(motions)):
        rows = rng.choice(len(model), per_instance, replace=False)
        model_rows.append(rows)
        scene_rows.append(rows + j * len(model))
    inliers = per_instance * len(motions)
    outliers = int(round(inliers / (1.0 - outlier_fraction))) - inliers
    model_rows.append(rng.integers(0, len(model), outliers))
    scene_rows.append(rng.integers(0, len(scene), outliers))
    order = rng.permutation(inliers + outliers)  # no method may rely on the inliers coming first
    correspondences = Correspondences(np.concatenate(model_rows)[order], np.concatenate(scene_rows)[order],
                                      rng.random(inliers + outliers))
    return correspondences, model, scene, local_to_world(motions, model.origin, scene.origin)


@pytest.fixture(scope="session")
def planted_motions(toy_preprocessed):
    """Three planted rigid motions among 60 % outlier correspondences (toy model, coarse cloud)."""
    return planted_problem(toy_preprocessed["model_coarse"])


@pytest.fixture(scope="session")
def noise_only(planted_motions):
    """300 random correspondences between the planted problem's clouds: no motion has support."""
    _, model, scene, _ = planted_motions
    rng = np.random.default_rng(0)
    return Correspondences(rng.integers(0, len(model), 300), rng.integers(0, len(scene), 300), np.ones(300))


@pytest.fixture(scope="session")
def assert_recovers(pose_errors):
    """assert_recovers(hypotheses, truth, te=0.02, re=1.0, top=None): every planted motion is among the
    hypotheses (or among the first ``top``) within te metres and re degrees."""

    def check(hypotheses, truth, te_max=0.02, re_max=1.0, top=None):
        transforms = hypotheses.transforms if top is None else hypotheses.transforms[:top]
        assert len(transforms) >= len(truth), f"{len(transforms)} hypotheses for {len(truth)} instances"
        te, re = pose_errors(transforms, truth)
        for j in range(len(truth)):
            close = (te[:, j] < te_max) & (re[:, j] < re_max)
            assert close.any(), (f"instance {j}: nearest hypothesis TE {te[:, j].min():.4f} m, "
                                 f"RE {re[np.argmin(te[:, j]), j]:.3f} deg")

    return check
