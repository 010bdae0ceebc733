"""Losses: each term behaves on hand-made inputs, and all three decrease when overfitting one batch."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from plugins.mrg.loss import MRGLoss, circle_loss, mask_loss, nll_loss
from plugins.mrg.model import MRGNet

from .conftest import tiny_config


def test_circle_loss_prefers_matching_features():
    generator = torch.Generator().manual_seed(0)
    feats = F.normalize(torch.randn(6, 16, generator=generator), dim=1)
    overlap = torch.zeros(6, 6)
    overlap[torch.arange(6), torch.arange(6)] = 0.8        # scene superpoint i overlaps model superpoint i
    aligned = circle_loss(feats.clone(), feats, overlap, 0.1, 0.1, 1.4, 24.0)
    shuffled = circle_loss(feats[torch.tensor([1, 2, 3, 4, 5, 0])], feats, overlap, 0.1, 0.1, 1.4, 24.0)
    assert aligned < shuffled
    # no positive pair at all: zero loss with a gradient path
    empty = circle_loss(feats, feats, torch.zeros(6, 6), 0.1, 0.1, 1.4, 24.0)
    assert empty.item() == 0.0


def test_nll_is_small_for_a_confident_correct_assignment():
    labels = torch.zeros(1, 3, 3, dtype=torch.bool)
    labels[0, 0, 0] = labels[0, 1, 1] = True
    good = torch.full((1, 3, 3), -20.0)
    good[0, 0, 0] = good[0, 1, 1] = 0.0
    bad = torch.full((1, 3, 3), -20.0)
    bad[0, 0, 1] = bad[0, 1, 0] = 0.0
    assert nll_loss(good, labels) < 1e-6 < nll_loss(bad, labels)


def test_mask_loss_is_zero_for_a_perfect_mask_and_counts_dice():
    gt = torch.tensor([[True, True, False, False], [False, False, False, False]])
    perfect = torch.where(gt, 30.0, -30.0)
    assert mask_loss([perfect], gt) < 1e-6
    wrong = -perfect
    assert mask_loss([wrong], gt) > 1.0
    # averaged over blocks
    assert torch.isclose(mask_loss([perfect, wrong], gt), (mask_loss([perfect], gt) + mask_loss([wrong], gt)) / 2)


def test_mask_loss_does_not_reward_an_empty_mask_on_a_mostly_background_scan():
    # 1 instance row among 99 background rows (all "other instance"): predicting every entry
    # negative must cost about as much as missing the instance alone would, not 1 % of it
    # (a per-row Dice averaged over rows gives ~0.01 here and the trained mask collapsed to empty).
    gt = torch.zeros(100, 8, dtype=torch.bool)
    gt[0, :6] = True
    empty = torch.full((100, 8), -30.0)
    assert mask_loss([empty], gt) > 0.8
    perfect = torch.where(gt, 30.0, -30.0)
    assert mask_loss([perfect], gt) < 1e-6


def _losses(model, criterion, batch, seed=123):
    torch.manual_seed(seed)  # the same GT superpoint pairs for the NLL before and after
    with torch.no_grad():
        return {name: value.item() for name, value in criterion(model(batch), batch).items()}


def test_overfitting_one_batch_lowers_every_loss(toy_batch):
    cfg = tiny_config()
    torch.manual_seed(0)
    model, criterion = MRGNet(cfg), MRGLoss(cfg)
    model.train()
    before = _losses(model, criterion, toy_batch)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for step in range(20):
        torch.manual_seed(step)
        loss = criterion(model(toy_batch), toy_batch)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = _losses(model, criterion, toy_batch)
    assert after["circle"] < 0.9 * before["circle"]
    assert after["nll"] < 0.95 * before["nll"]
    assert after["mask"] < 0.98 * before["mask"]
    assert after["total"] < before["total"]


@pytest.mark.parametrize("switches", [{}, {"use_ift": False}, {"use_nmm": False}, {"use_ram": False},
                                      {"use_ihg": False}, {"expand_k": 1}])
def test_model_outputs_in_both_modes(toy_batch, switches):
    cfg = tiny_config(**switches)
    torch.manual_seed(0)
    model = MRGNet(cfg)
    model.train()
    out = model(toy_batch)
    c = min(cfg.num_fine_samples, int((toy_batch["gt"]["overlap"] > cfg.positive_overlap).sum()))
    assert out["fine"]["log_assignment"].shape == (c, cfg.max_candidate_points + 1, cfg.max_candidate_points + 1)
    assert out["fine_instance"].shape == (c,) and bool((out["fine_instance"] >= 0).all())
    loss = MRGLoss(cfg)(out, toy_batch)
    assert all(torch.isfinite(value) for value in loss.values())
    assert (loss["mask"].item() == 0.0) == (not (cfg.use_ift and cfg.use_nmm))
    model.eval()
    with torch.no_grad():
        out = model(toy_batch)
    h = len(out["transforms"])
    assert out["transforms"].shape == (h, 4, 4) and out["scores"].shape == (h,) and out["inlier_counts"].shape == (h,)
    assert len(out["coarse"]["model"]) == cfg.num_correspondences
    corr = out["correspondences"]
    assert corr["model"].shape == corr["scene"].shape == corr["score"].shape
    if len(corr["score"]):
        assert float(corr["score"].min()) > 0 and float(corr["score"].max()) <= 1
        assert int(corr["model"].max()) < len(toy_batch["model"]["fine_points"])
        assert int(corr["scene"].max()) < len(toy_batch["scene"]["fine_points"])
