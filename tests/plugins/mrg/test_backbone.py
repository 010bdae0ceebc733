"""KPConv pyramid: grid subsampling, padded radius neighbourhoods, kernel influence, stacked batches, shapes."""

from __future__ import annotations

import numpy as np
import torch

from plugins.mrg.backbone import (
    KPConvFPN, build_pyramid, grid_subsample, kernel_influence, kernel_points, radius_neighbours, stack_pyramids,
)


def test_grid_subsample_barycentres_and_majority_labels():
    points = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.04, 0.01, 0.02], [0.26, 0.0, 0.0]])
    labels = np.array([2, 1, 1, -1])
    centres, out_labels, inverse = grid_subsample(points, 0.05, labels)
    assert centres.shape == (2, 3) and centres.dtype == np.float32
    assert np.allclose(centres[0], points[:3].mean(0), atol=1e-6)
    assert np.allclose(centres[1], points[3], atol=1e-6)
    assert out_labels.tolist() == [1, -1]
    assert inverse.tolist() == [0, 0, 0, 1]


def test_radius_neighbours_pad_with_the_shadow_index_nearest_first():
    supports = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.25, 0, 0], [2.0, 0, 0]])
    index = radius_neighbours(supports[:1], supports, radius=0.3, limit=5)
    assert index.tolist() == [[0, 1, 2, 4, 4]]  # 3 is out of the radius; 4 = len(supports) is the shadow


def test_shadow_neighbours_have_no_influence():
    supports = torch.tensor([[0.0, 0, 0], [0.05, 0, 0]])
    neighbours = torch.tensor([[0, 1, 2, 2]])  # two real, two shadow
    influence, counts = kernel_influence(supports[:1], supports, neighbours, kernel_points(0.125), sigma=0.1)
    assert influence.shape == (1, 4, 15)
    assert influence[0, 2:].abs().max() == 0
    assert influence[0, 0, 0] == 1.0  # the centre kernel point sits on the query itself
    assert counts.tolist() == [2.0]


def test_stacked_pyramid_offsets_and_backbone_shapes():
    rng = np.random.default_rng(0)
    model = rng.random((300, 3)) * [1.0, 1.0, 0.3]
    scene = rng.random((500, 3)) * [2.0, 1.0, 0.3]
    levels, voxel = 3, 0.05
    model_pyramid = build_pyramid(model, voxel, levels, 2.5, 12)
    scene_pyramid = build_pyramid(scene, voxel, levels, 2.5, 12)
    batch = stack_pyramids(model_pyramid, scene_pyramid)
    for level in range(levels):
        n_model, n_scene = batch["lengths"][level].tolist()
        assert n_model == len(model_pyramid["points"][level]) and n_scene == len(scene_pyramid["points"][level])
        neighbours = batch["neighbours"][level]
        assert neighbours.shape == (n_model + n_scene, 12)
        # model rows only point at model rows (or the shadow), scene rows at scene rows
        model_nb, scene_nb = neighbours[:n_model], neighbours[n_model:]
        assert bool(((model_nb < n_model) | (model_nb == n_model + n_scene)).all())
        assert bool(((scene_nb >= n_model) & (scene_nb <= n_model + n_scene)).all())
    fpn = KPConvFPN(levels, coarse_level=1, init_dim=8, voxel_size=voxel, radius_factor=2.5, sigma_factor=2.0)
    coarse, fine = fpn(batch)
    assert coarse.shape == (int(batch["lengths"][1].sum()), fpn.coarse_dim) and fpn.coarse_dim == 32
    assert fine.shape == (int(batch["lengths"][0].sum()), fpn.fine_dim) and fpn.fine_dim == 16
    assert torch.isfinite(coarse).all() and torch.isfinite(fine).all()


def test_model_features_do_not_depend_on_scene_geometry_through_convolutions():
    # Convolutions never mix the two clouds (only the shared group norm statistics do): moving the
    # scene far away leaves every neighbourhood, hence every influence, unchanged.
    rng = np.random.default_rng(1)
    model, scene = rng.random((200, 3)) * 0.6, rng.random((200, 3)) * 0.6
    a = stack_pyramids(build_pyramid(model, 0.05, 2, 2.5, 10), build_pyramid(scene, 0.05, 2, 2.5, 10))
    b = stack_pyramids(build_pyramid(model, 0.05, 2, 2.5, 10), build_pyramid(scene + 0.05 * 400, 0.05, 2, 2.5, 10))
    for level in range(2):
        assert torch.equal(a["neighbours"][level], b["neighbours"][level])


def _clouds_far_apart(rng):
    """(robot-sized cloud, the same cloud beside 600 far points of other stuff)."""
    robot = rng.random((250, 3)) * [0.5, 0.5, 1.0]
    clutter = rng.random((600, 3)) * [3.0, 3.0, 0.4] + [20.0, 0.0, 0.0]
    return robot, np.concatenate([robot, clutter])


def test_fixed_statistics_make_features_independent_of_the_rest_of_the_scan():
    """Batch statistics: the robot's features change when far clutter joins the scan (no
    convolution reaches it; only the norms' statistics do). Fixed statistics: they stay the same."""
    from plugins.mrg.backbone import NormCalibration

    rng = np.random.default_rng(4)
    robot, scan = _clouds_far_apart(rng)
    model = rng.random((200, 3)) * [0.5, 0.5, 1.0]
    alone = stack_pyramids(build_pyramid(model, 0.05, 2, 2.5, 10), build_pyramid(robot, 0.05, 2, 2.5, 10))
    among = stack_pyramids(build_pyramid(model, 0.05, 2, 2.5, 10), build_pyramid(scan, 0.05, 2, 2.5, 10))
    torch.manual_seed(0)
    fpn = KPConvFPN(2, coarse_level=1, init_dim=8, voxel_size=0.05, radius_factor=2.5, sigma_factor=2.0)
    rows = int(alone["lengths"][0].sum())                    # model + robot rows come first in both
    with torch.no_grad():
        batch_alone, batch_among = fpn(alone)[1][:rows], fpn(among)[1][:rows]
    assert (batch_alone - batch_among).abs().max() > 1e-2
    fpn.use_fixed_statistics()
    with torch.no_grad(), NormCalibration(fpn):
        fpn(among)
    with torch.no_grad():
        fixed_alone, fixed_among = fpn(alone)[1][:rows], fpn(among)[1][:rows]
    assert torch.allclose(fixed_alone, fixed_among, atol=1e-5)
    with torch.enable_grad():                                # the training path normalises alike
        assert torch.allclose(fpn(alone)[1][:rows], fixed_alone, atol=1e-4)


def test_calibration_pools_the_statistics_of_every_batch():
    from plugins.mrg.backbone import NormCalibration, _Norm

    torch.manual_seed(2)
    norm = _Norm(16)
    norm.use_fixed_statistics()
    assert not bool(norm.calibrated)
    first, second = torch.randn(300, 16) * 2.0 + 1.0, torch.randn(100, 16) * 0.5 - 3.0
    with torch.no_grad(), NormCalibration(norm):
        norm(first)
        norm(second)
    pooled = torch.cat([first, second]).double().view(400, 8, 2)            # 8 groups of 2 channels
    mean = pooled.mean(dim=(0, 2)).repeat_interleave(2)
    var = pooled.var(dim=(0, 2), unbiased=False).repeat_interleave(2)
    assert bool(norm.calibrated)
    assert torch.allclose(norm.fixed_mean.double(), mean, atol=1e-5)
    assert torch.allclose(norm.fixed_var.double(), var, atol=1e-4)
    x = torch.randn(50, 16)
    expected = (x - norm.fixed_mean) / torch.sqrt(norm.fixed_var + norm.norm.eps) * norm.norm.weight + norm.norm.bias
    assert torch.allclose(norm(x), expected, atol=1e-5)
    assert torch.allclose(norm(x[:5]), expected[:5], atol=1e-5)            # no dependence on the other rows
