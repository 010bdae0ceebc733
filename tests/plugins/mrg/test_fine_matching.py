"""Optimal transport, candidate sets, weighted SVD and pose estimation."""

from __future__ import annotations

import numpy as np
import torch

from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.mrg.fine_matching import (
    candidate_sets, estimate_poses, log_optimal_transport, mutual_correspondences, weighted_svd,
)


def _rotation(angle_z: float, angle_x: float) -> torch.Tensor:
    cz, sz, cx, sx = np.cos(angle_z), np.sin(angle_z), np.cos(angle_x), np.sin(angle_x)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return torch.tensor(rz @ rx, dtype=torch.float64)


def test_sinkhorn_marginals_with_slack():
    torch.manual_seed(0)
    scores = torch.randn(3, 5, 7)
    row_valid = torch.ones(3, 5, dtype=torch.bool)
    col_valid = torch.ones(3, 7, dtype=torch.bool)
    row_valid[1, 3:] = False   # padded rows/columns of a smaller candidate
    col_valid[2, 4:] = False
    log_p = log_optimal_transport(scores, torch.tensor(0.5), 200, row_valid, col_valid)
    p = log_p.exp()
    assert p.shape == (3, 6, 8)
    assert torch.allclose(p[:, :-1].sum(2)[row_valid], torch.ones(int(row_valid.sum())), atol=1e-4)
    assert torch.allclose(p[:, :, :-1].sum(1)[col_valid], torch.ones(int(col_valid.sum())), atol=1e-4)
    assert p[:, :-1][~row_valid].max() < 1e-6 and p[:, :, :-1].transpose(1, 2)[~col_valid].max() < 1e-6
    # slack marginals: m_valid and n_valid
    assert torch.allclose(p[:, -1].sum(1), col_valid.sum(1).float(), atol=1e-3)
    assert torch.allclose(p[:, :, -1].sum(1), row_valid.sum(1).float(), atol=1e-3)


def test_sinkhorn_recovers_a_permutation():
    generator = torch.Generator().manual_seed(1)
    permutation = torch.randperm(10, generator=generator)
    scores = torch.full((1, 10, 10), -10.0)
    scores[0, torch.arange(10), permutation] = 10.0
    log_p = log_optimal_transport(scores, torch.tensor(0.0), 100, torch.ones(1, 10, dtype=torch.bool),
                                  torch.ones(1, 10, dtype=torch.bool))
    assert torch.equal(log_p[0, :-1, :-1].argmax(1), permutation)
    assert log_p[0, torch.arange(10), permutation].exp().min() > 0.9
    column, weight = mutual_correspondences(log_p, torch.ones(1, 10, dtype=torch.bool),
                                            torch.ones(1, 10, dtype=torch.bool), 0.5)
    assert torch.equal(column[0], permutation) and bool((weight > 0.9).all())


def test_unmatched_rows_go_to_the_slack():
    scores = torch.full((1, 3, 2), -10.0)
    scores[0, 0, 0] = scores[0, 1, 1] = 10.0       # row 2 matches nothing
    log_p = log_optimal_transport(scores, torch.tensor(0.0), 100, torch.ones(1, 3, dtype=torch.bool),
                                  torch.ones(1, 2, dtype=torch.bool))
    assert log_p[0, 2, -1].exp() > 0.99


def test_weighted_svd_recovers_a_known_transform():
    generator = torch.Generator().manual_seed(2)
    model = torch.randn(4, 30, 3, generator=generator, dtype=torch.float64)
    rotation, translation = _rotation(0.8, -0.4), torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    scene = model @ rotation.T + translation
    weight = torch.rand(4, 30, generator=generator, dtype=torch.float64)
    weight[1, 10:] = 0.0                            # fewer correspondences still determine the pose
    scene[2, 20:] += 5.0                               # outliers with zero weight do not matter
    weight[2, 20:] = 0.0
    transform = weighted_svd(model, scene, weight)
    assert torch.allclose(transform[:, :3, :3], rotation.expand(4, 3, 3), atol=1e-9)
    assert torch.allclose(transform[:, :3, 3], translation.expand(4, 3), atol=1e-9)
    assert torch.allclose(torch.det(transform[:, :3, :3]), torch.ones(4, dtype=torch.float64))


def test_weighted_svd_never_returns_a_reflection():
    model = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=torch.float64)
    mirrored = model * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    transform = weighted_svd(model, mirrored, torch.ones(1, 4, dtype=torch.float64))
    assert torch.det(transform[0, :3, :3]) > 0


def test_estimate_poses_refines_on_global_inliers():
    generator = torch.Generator().manual_seed(3)
    pose = torch.tensor(make_transform(yaw_rotation(1.1), [2.0, 0.5, 0.0]), dtype=torch.float32)
    model = torch.rand(2, 40, 3, generator=generator)
    scene = model @ pose[:3, :3].T + pose[:3, 3]
    scene[0, :4] += torch.tensor([0.4, 0.0, 0.0])      # candidate 0 has 10 % outliers: its own SVD is off
    weight = torch.ones(2, 40)
    weight[1, 3:] = 0.0                               # candidate 1 has only 3 correspondences (kept)
    unrefined = estimate_poses(model, scene, weight, inlier_threshold=0.1, refine_iterations=0, min_correspondences=3)
    assert not torch.allclose(unrefined["transforms"][0], pose, atol=1e-3)
    out = estimate_poses(model, scene, weight, inlier_threshold=0.1, refine_iterations=2, min_correspondences=3)
    assert out["transforms"].shape == (2, 4, 4)
    for transform in out["transforms"]:
        assert torch.allclose(transform, pose, atol=1e-4)   # refit on the agreeing correspondences of both
    assert out["inlier_counts"].tolist() == [36 + 3, 36 + 3]
    dropped = estimate_poses(model, scene, weight, 0.1, 2, min_correspondences=4)
    assert dropped["candidate"].tolist() == [0]


def test_candidate_sets_follow_the_mask():
    cloud = {
        "knn": torch.tensor([[0, 1, 2], [1, 0, 2], [2, 1, 0]]),
        "patches": torch.tensor([[0, 1], [2, 6], [3, 4]]),   # shadow = 6 fine points
        "fine_points": torch.zeros(6, 3),
    }
    keep = torch.tensor([[True, False, True], [True, True, True], [True, True, True]])
    index = candidate_sets(torch.tensor([0, 1]), cloud, expand_k=3, max_points=6, keep=keep)
    assert index[0].tolist() == [0, 1, 3, 4, 6, 6]           # patch of neighbour 1 removed by the mask
    assert index[1].tolist() == [2, 0, 1, 3, 4, 6]           # real entries first, nearest patches first
    capped = candidate_sets(torch.tensor([1]), cloud, expand_k=3, max_points=3, keep=None)
    assert capped[0].tolist() == [2, 0, 1]
