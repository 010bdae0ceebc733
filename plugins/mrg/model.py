"""The MRG network as a chain of named stage modules (GeoTransformer experiments/*/model.py style).

    backbone        KPConvFPN: stacked P and Q -> superpoint features (coarse level), dense features (level 0)
    transformer     InstanceFocusedTransformer: fused V^P, V^Q (L2-normalised), neighbour mask A / M^Q
    hypothesis      IHG (Algorithm 1), inference only; training samples GT superpoint correspondences
    fine_matching   candidate sets (Eq. 11) -> optimal transport -> dense correspondences -> poses

``forward(batch)`` in training mode returns what the losses need; in eval mode it returns the
hypotheses. All poses are source -> target in the batch's local frames.
"""

from __future__ import annotations

import torch
from torch import nn

from .backbone import KPConvFPN
from .config import MRGConfig, check_config
from .fine_matching import FineMatching
from .ift import InstanceFocusedTransformer
from .ihg import generate_hypotheses


def sample_gt_correspondences(overlap: torch.Tensor, threshold: float, count: int):
    """GT superpoint correspondences for the fine-matching loss: up to ``count`` (target, source)
    pairs with overlap > threshold, drawn without replacement with probability ~ overlap (torch
    RNG, so a seeded run draws the same pairs). Returns (C,) target, (C,) source indices."""
    tgt, src = (overlap > threshold).nonzero(as_tuple=True)
    if len(tgt) > count:
        pick = torch.multinomial(overlap[tgt, src], count, replacement=False)
        tgt, src = tgt[pick], src[pick]
    return tgt, src


class MRGNet(nn.Module):
    def __init__(self, cfg: MRGConfig) -> None:
        super().__init__()
        check_config(cfg)
        self.cfg = cfg
        self.backbone = KPConvFPN(cfg.num_levels, cfg.coarse_level, cfg.init_dim, cfg.voxel_size,
                                  cfg.radius_factor, cfg.sigma_factor)
        self.transformer = InstanceFocusedTransformer(cfg, self.backbone.coarse_dim)
        self.fine_matching = FineMatching(cfg)

    def forward(self, batch: dict, cfg: MRGConfig | None = None) -> dict:
        """``cfg`` replaces the model's config for inference-time settings (k is baked into the
        batch, tau, IHG, fine matching); architecture fields must equal the model's."""
        cfg = cfg or self.cfg
        src, tgt = batch["src"], batch["tgt"]
        lengths = batch["backbone"]["lengths"]

        # stage: backbone
        coarse, fine = self.backbone(batch["backbone"])
        n_p_coarse, n_p_fine = int(lengths[cfg.coarse_level, 0]), int(lengths[0, 0])
        fine_p, fine_q = fine[:n_p_fine], fine[n_p_fine:]

        # stage: instance-focused transformer
        out = self.transformer(coarse[:n_p_coarse], coarse[n_p_coarse:], src, tgt, cfg.tau)

        if self.training:
            # stage: fine matching on sampled GT superpoint correspondences (the NLL's pairs)
            gt = batch["gt"]
            tgt_idx, src_idx = sample_gt_correspondences(gt["overlap"], cfg.positive_overlap, cfg.num_fine_samples)
            out["fine"], out["fine_instance"] = None, None
            if len(tgt_idx):
                # A model without a neighbour mask expands candidates over every neighbour, in
                # training as at inference; with one, teacher forcing uses the GT mask.
                keep = None
                if cfg.use_ift and cfg.use_nmm:
                    keep = tgt["gt_mask"] if cfg.train_with_gt_mask else out["mask"]
                out["fine"] = self.fine_matching.match(src_idx, tgt_idx, fine_p, fine_q, src, tgt, keep, cfg)
                out["fine_instance"] = gt["instance"][tgt_idx, src_idx].long()
            return out

        # stage: instance hypothesis generation (Algorithm 1)
        coarse_corr = generate_hypotheses(out["feats_p"], out["feats_q"], tgt["coarse_points"], tgt["knn"],
                                          out["mask"], cfg.num_correspondences, cfg.use_ihg, cfg.grow_fraction)
        out["coarse"] = coarse_corr
        # stage: fine matching + pose per candidate
        matched = self.fine_matching.match(coarse_corr["src"], coarse_corr["tgt"], fine_p, fine_q, src, tgt,
                                           out["mask"], cfg)
        out.update(self.fine_matching.hypotheses(matched, src, tgt, cfg))
        return out


def create_model(cfg: MRGConfig) -> MRGNet:
    return MRGNet(cfg)
