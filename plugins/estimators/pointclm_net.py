"""PointCLM's correspondence embedding network and its contrastive loss (after Yuan et al., ECCV 2022).

The network maps each putative correspondence (its model and scene positions, 6 numbers) to a
unit vector, so that the correspondences of one instance end up close together and every other
correspondence (other instances, outliers) far away. Its layers alternate a shared per-
correspondence MLP (1x1 convolution, batch norm, ReLU) with a non-local block whose attention is
the feature similarity *multiplied by the spatial compatibility* of the two correspondences
(softmax over (compatibility x q.k / sqrt(C))), the construction of the published network.

Published: 12 layers of 128 channels; shipped here: ``layers`` x ``channels`` as the checkpoint
says (smaller, to train in minutes on two CPU cores). The loss is the published hardest-triplet
contrastive loss: for every instance with >= ``min_members`` correspondences, positive pairs
further than ``margin_positive`` apart and the hardest negative closer than ``margin_negative``
are penalised quadratically.

Inputs are normalised as the stage and the training see them: model positions minus their mean,
scene positions minus their mean, both divided by the model's diameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from . import checkpoint_io


@dataclass
class EmbeddingConfig:
    """Architecture of the embedding network (stored in the checkpoint)."""

    channels: int = 64
    layers: int = 4
    heads: int = 1


class NonLocalBlock(nn.Module):
    """feat (B, C, N) + compatibility (B, N, N) -> feat + message; attention = softmax(compat * q.k / sqrt(C))."""

    def __init__(self, channels: int, heads: int = 1) -> None:
        super().__init__()
        half = channels // 2
        self.message = nn.Sequential(
            nn.Conv1d(channels, half, 1), nn.BatchNorm1d(half), nn.ReLU(inplace=True),
            nn.Conv1d(half, half, 1), nn.BatchNorm1d(half), nn.ReLU(inplace=True),
            nn.Conv1d(half, channels, 1))
        self.query, self.key, self.value = (nn.Conv1d(channels, channels, 1) for _ in range(3))
        self.channels, self.heads = channels, heads

    def forward(self, feat: torch.Tensor, compatibility: torch.Tensor) -> torch.Tensor:
        batch, count = feat.shape[0], feat.shape[-1]
        width = self.channels // self.heads
        q = self.query(feat).view(batch, self.heads, width, count)
        k = self.key(feat).view(batch, self.heads, width, count)
        v = self.value(feat).view(batch, self.heads, width, count)
        similarity = torch.einsum("bhco,bhci->bhoi", q, k) / width ** 0.5
        weight = torch.softmax(compatibility[:, None] * similarity, dim=-1)
        message = torch.einsum("bhoi,bhci->bhco", weight, v).reshape(batch, -1, count)
        return feat + self.message(message)


class EmbeddingNet(nn.Module):
    """(B, N, 6) normalised correspondences + (B, N, N) compatibility -> (B, N, C) unit embeddings."""

    def __init__(self, config: EmbeddingConfig) -> None:
        super().__init__()
        self.config = config
        self.input = nn.Conv1d(6, config.channels, 1)
        self.mlps = nn.ModuleList(
            nn.Sequential(nn.Conv1d(config.channels, config.channels, 1), nn.BatchNorm1d(config.channels),
                          nn.ReLU(inplace=True)) for _ in range(config.layers))
        self.blocks = nn.ModuleList(NonLocalBlock(config.channels, config.heads) for _ in range(config.layers))
        for module in self.modules():
            if isinstance(module, nn.Conv1d):
                nn.init.xavier_normal_(module.weight)

    def forward(self, positions: torch.Tensor, compatibility: torch.Tensor) -> torch.Tensor:
        feat = self.input(positions.transpose(1, 2))
        for mlp, block in zip(self.mlps, self.blocks):
            feat = block(mlp(feat), compatibility)
        return F.normalize(feat.transpose(1, 2), dim=-1)


def normalised_positions(model_corr: np.ndarray, scene_corr: np.ndarray, diameter: float) -> np.ndarray:
    """(C, 6) float32: model and scene positions, each centred on its mean, divided by the model diameter."""
    return np.concatenate([(model_corr - model_corr.mean(axis=0)) / diameter, (scene_corr - scene_corr.mean(axis=0)) / diameter],
                          axis=1).astype(np.float32)


def hardest_triplet_loss(embedding: torch.Tensor, labels: torch.Tensor, margin_positive: float = 0.1,
                         margin_negative: float = 1.4, min_members: int = 10) -> torch.Tensor:
    """The contrastive loss of one problem: embedding (N, C) unit rows, labels (N,) instance or -1.

    Per instance with >= min_members members: mean of relu(d_pos - margin_positive)^2 over its
    positive pairs further apart than the margin, plus mean of relu(margin_negative - d_hardest)^2
    over its members whose hardest (nearest) non-member is closer than margin_negative.
    """
    distance = torch.cdist(embedding, embedding)
    positive_terms, negative_terms = [], []
    for instance in torch.unique(labels[labels >= 0]):
        members = labels == instance
        if int(members.sum()) < min_members or bool(members.all()):
            continue
        positive = distance[members][:, members]
        hardest = distance[members][:, ~members].min(dim=1).values
        positive_terms.append(F.relu(positive[positive > margin_positive] - margin_positive).pow(2))
        negative_terms.append(F.relu(margin_negative - hardest[hardest < margin_negative]).pow(2))
    zero = embedding.sum() * 0.0
    positive = torch.cat(positive_terms) if positive_terms else zero[None]
    negative = torch.cat(negative_terms) if negative_terms else zero[None]
    return (positive.mean() if len(positive) else zero) + (negative.mean() if len(negative) else zero)


def save_checkpoint(path, net: EmbeddingNet, extra: dict) -> None:
    checkpoint_io.save(path, "pointclm_embedding", net, extra)


def load_checkpoint(path: str, field: str) -> tuple[EmbeddingNet, dict]:
    """(EmbeddingNet in eval mode, the checkpoint dict). Fails with the field's name on a bad file."""
    return checkpoint_io.load(path, field, "pointclm_embedding", lambda architecture: EmbeddingNet(EmbeddingConfig(**architecture)),
                              "PointCLM embedding", "plugins.estimators.train_pointclm")
