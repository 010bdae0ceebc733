"""Losses of MRG (paper Section 3.5): L = L_circle + L_nll + L_mask (weights in the config, 1 each).

* Overlap-aware circle loss on the superpoint features (GeoTransformer): positives share >= 10 %
  overlap, negatives none; positives are weighted by sqrt(overlap). The per-pair weights
  beta = gamma * [.]_+ are clamped at zero and detached, as in the circle loss, and the loss is
  divided by gamma (GeoTransformer's scale), which keeps it commensurate with the other two terms.
* Negative log-likelihood on the optimal-transport assignment of each sampled GT superpoint
  correspondence: GT point pairs (within matching_radius under the instance with the best patch
  overlap), unmatched rows to the slack column, unmatched columns to the slack row. Averaged over
  the terms of a pair, then over pairs, so candidates of different sizes weigh the same.
* Neighbour mask loss: BCE + Dice with Laplace smoothing, 1 - (2 m.g + 1) / (|m| + |g| + 1) (the
  smoothed Dice of V-Net; 0 for a perfect mask), averaged over the IFT blocks (every block's mask
  feeds the next block). The Dice is taken over the whole (N_scene, k) mask of a sample, not per
  superpoint row: in a scan most superpoints are background, whose rows are all "other instance",
  and a per-row Dice (0 for an empty row predicted empty) then rewards the all-empty mask as much
  as BCE does. That collapse was measured: a network trained 25 epochs with the per-row Dice
  predicted 0.0 % positive entries where the ground truth has 1-4 %, so region growing never ran.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import MRGConfig
from .fine_matching import NEG, apply_transform, gather_padded


def circle_loss(scene_feats: torch.Tensor, model_feats: torch.Tensor, overlap: torch.Tensor, positive_overlap: float,
                pos_margin: float, neg_margin: float, log_scale: float) -> torch.Tensor:
    """scene_feats (N_scene, d), model_feats (N_model, d) normalised; overlap (N_scene, N_model) in
    [0, 1] -> scalar."""
    distance = torch.cdist(scene_feats, model_feats)
    positive = overlap > positive_overlap
    negative = overlap == 0
    with torch.no_grad():
        beta_p = log_scale * torch.relu(distance - pos_margin) * overlap.clamp_min(0).sqrt()
        beta_n = log_scale * torch.relu(neg_margin - distance)
    pos_logits = torch.where(positive, beta_p * (distance - pos_margin), distance.new_full((), NEG))
    neg_logits = torch.where(negative, beta_n * (neg_margin - distance), distance.new_full((), NEG))

    def side(dim: int) -> torch.Tensor:
        valid = positive.any(dim) & negative.any(dim)
        if not bool(valid.any()):
            return distance.sum() * 0.0
        loss = F.softplus(torch.logsumexp(pos_logits, dim) + torch.logsumexp(neg_logits, dim)) / log_scale
        return loss[valid].mean()

    return (side(1) + side(0)) / 2.0


def fine_ground_truth(matched: dict, instance: torch.Tensor, transforms: torch.Tensor, model: dict, scene: dict,
                      radius: float) -> torch.Tensor:
    """(C, n + 1, m + 1) bool labels of the assignment of each candidate pair.

    instance (C,) GT instance of each superpoint correspondence; transforms (J, 4, 4) local frames.
    A (model, scene) point pair is positive when the scene point carries that instance's label
    and lies within ``radius`` of the model point moved by the instance's pose.
    """
    model_xyz = gather_padded(model["fine_points"], matched["model_index_fine"])       # (C, n, 3)
    scene_xyz = gather_padded(scene["fine_points"], matched["scene_index_fine"])
    scene_label = gather_padded(scene["fine_labels"][:, None], matched["scene_index_fine"]).squeeze(-1)
    moved = apply_transform(transforms[instance], model_xyz)
    close = torch.cdist(moved, scene_xyz) < radius
    row_valid, col_valid = matched["row_valid"], matched["col_valid"]
    on_instance = scene_label == instance[:, None]
    positive = close & row_valid[:, :, None] & (col_valid & on_instance)[:, None, :]
    c, n, m = positive.shape
    labels = torch.zeros((c, n + 1, m + 1), dtype=torch.bool, device=positive.device)
    labels[:, :n, :m] = positive
    labels[:, :n, m] = row_valid & ~positive.any(2)
    labels[:, n, :m] = col_valid & ~positive.any(1)
    return labels


def nll_loss(log_assignment: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean over pairs of the mean -log assignment over each pair's label entries."""
    counts = labels.flatten(1).sum(1)
    per_pair = -(log_assignment * labels).flatten(1).sum(1) / counts.clamp_min(1)
    used = counts > 0
    return per_pair[used].mean() if bool(used.any()) else log_assignment.sum() * 0.0


def mask_loss(logits: list[torch.Tensor], gt_mask: torch.Tensor) -> torch.Tensor:
    """BCE (mean over entries) + smoothed Dice over all entries, averaged over blocks.

    logits: list of (N_scene, k) float per block; gt_mask (N_scene, k) bool -> scalar."""
    target = gt_mask.to(torch.float32)
    losses = []
    for block_logits in logits:
        bce = F.binary_cross_entropy_with_logits(block_logits, target)
        probability = torch.sigmoid(block_logits)
        dice = 1.0 - (2.0 * (probability * target).sum() + 1.0) / (probability.sum() + target.sum() + 1.0)
        losses.append(bce + dice)
    return torch.stack(losses).mean()


class MRGLoss(nn.Module):
    """Total loss from the model's training outputs and the batch's ground truth."""

    def __init__(self, cfg: MRGConfig) -> None:
        super().__init__()
        self.cfg = cfg

    def forward(self, output: dict, batch: dict) -> dict:
        cfg = self.cfg
        gt = batch["gt"]
        zero = output["scene_feats_coarse"].sum() * 0.0
        circle = circle_loss(output["scene_feats_coarse"], output["model_feats_coarse"], gt["overlap"],
                             cfg.positive_overlap, cfg.circle_pos_margin, cfg.circle_neg_margin, cfg.circle_log_scale)
        nll = zero
        if output.get("fine") is not None:
            with torch.no_grad():
                labels = fine_ground_truth(output["fine"], output["fine_instance"], gt["transforms"],
                                           batch["model"], batch["scene"], cfg.matching_radius)
            nll = nll_loss(output["fine"]["log_assignment"], labels)
        mask = mask_loss(output["mask_logits"], batch["scene"]["gt_mask"]) if output["mask_logits"] else zero
        total = cfg.weight_circle * circle + cfg.weight_nll * nll + cfg.weight_mask * mask
        return {"circle": circle, "nll": nll, "mask": mask, "total": total}
