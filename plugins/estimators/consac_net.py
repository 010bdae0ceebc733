"""CONSAC's conditional sampling network and the rollout it drives (after Kluger et al., CVPR 2020).

The network maps every correspondence, together with the *state* (how well the instances found so
far already explain it), to a sampling weight; instances are found one after the other, each from
minimal samples drawn with the weights conditioned on the previous ones. As published it is a
PointNet-like stack of 1x1 convolutions with instance normalisation in residual blocks (the
"learning to find good correspondences" network), ending in log-sigmoid weights normalised to a
log-distribution over the correspondences.

Inputs per correspondence (``features``, (C, 8) float32, then the state): the model and scene
positions (each centred on its mean, divided by the model diameter), the matching score, and the
share of the scene's correspondences spatially compatible with it (the side information a 3D
matcher has; CONSAC's homography net gets SIFT ratios), then the state: the soft inlier score of
the correspondence under the instances found so far (max over them, 0 at the start).

Minimal samples: CONSAC draws its minimal sets from the weights. A rigid motion needs three
correspondences of the *same* instance, which three independent draws among tens of instances
and clutter almost never give, so here the weights draw the *anchor* and its two partners come
from the anchor's compatible scene neighbourhood (``sampling.local_triplets``, as every estimator
of this project samples). The policy gradient goes through the anchors' log-probabilities.

A rollout (``rollout``) for P outer runs, M steps each: weights from the network; ``hypotheses``
samples; the one maximising the *joint* soft inlier count (sum over correspondences of
max(state, inlier score)) wins; the state becomes max(state, its inlier scores). The outer run
with the largest joint count is the result; its instances are kept in order while each adds at
least ``min_gain`` inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn
from torch.nn import functional as F

from . import checkpoint_io
from . import multi_common as common
from . import sampling

FEATURES = 8  # + 1 state column


@dataclass
class SamplerConfig:
    """Architecture of the sampling network (stored in the checkpoint)."""

    channels: int = 32
    blocks: int = 3


class SamplerNet(nn.Module):
    """(B, C, FEATURES + 1) -> (B, C) log sampling weights (each row a log-distribution)."""

    def __init__(self, config: SamplerConfig) -> None:
        super().__init__()
        self.config = config
        self.input = nn.Conv1d(FEATURES + 1, config.channels, 1)
        self.blocks = nn.ModuleList(
            nn.ModuleList([nn.Conv1d(config.channels, config.channels, 1), nn.BatchNorm1d(config.channels),
                           nn.Conv1d(config.channels, config.channels, 1), nn.BatchNorm1d(config.channels)])
            for _ in range(config.blocks))
        self.output = nn.Conv1d(config.channels, 1, 1)

    def forward(self, data: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.input(data.transpose(1, 2)))
        for conv_a, norm_a, conv_b, norm_b in self.blocks:
            residual = x
            x = F.relu(norm_a(F.instance_norm(conv_a(x))))
            x = F.relu(norm_b(F.instance_norm(conv_b(x))))
            x = x + residual
        log_weights = F.logsigmoid(self.output(x))[:, 0]
        return log_weights - torch.logsumexp(log_weights, dim=1, keepdim=True)


@dataclass
class Scene:
    """One scene's correspondences as the sampler sees them (local frames, float64 positions)."""

    model_corr: np.ndarray        # (C, 3)
    scene_corr: np.ndarray        # (C, 3)
    features: np.ndarray   # (C, FEATURES) float32
    threshold: float       # metres: inlier distance
    radius: float          # metres: partner search radius around an anchor
    tolerance: float       # metres: edge-length consistency of a minimal sample
    min_edge: float        # metres
    tree: cKDTree


def scene_of(model_corr: np.ndarray, scene_corr: np.ndarray, score: np.ndarray, resolution: float, diameter: float,
             inlier_factor: float = 2.0, compat_factor: float = 1.5, near_factor: float = 2.0,
             sample_radius_factor: float = 0.5, edge_tolerance_factor: float = 1.0,
             min_edge_factor: float = 0.08) -> Scene:
    threshold = inlier_factor * resolution
    sigma = compat_factor * resolution
    compat = common.compatibility(model_corr, scene_corr, sigma, diameter + sigma, near_factor * resolution)
    degree = (compat > 0).sum(axis=1) / max(len(model_corr), 1)
    features = np.concatenate([(model_corr - model_corr.mean(axis=0)) / diameter,
                               (scene_corr - scene_corr.mean(axis=0)) / diameter,
                               score[:, None], degree[:, None] * 10.0], axis=1).astype(np.float32)
    return Scene(model_corr, scene_corr, features, threshold, sample_radius_factor * diameter, edge_tolerance_factor * threshold,
                 min_edge_factor * diameter, cKDTree(scene_corr))


def soft_inliers(transforms: np.ndarray, scene: Scene) -> np.ndarray:
    """(H, C) float32 CONSAC's soft inlier score 1 - sigmoid(beta (d - tau)), tau = threshold, beta = 5 / tau."""
    moved = np.matmul(transforms[:, :3, :3].astype(np.float32), scene.model_corr.T.astype(np.float32))
    moved += transforms[:, :3, 3, None].astype(np.float32)
    distance = np.sqrt(((moved - scene.scene_corr.T.astype(np.float32)[None]) ** 2).sum(axis=1))
    beta = 5.0 / scene.threshold
    return (1.0 / (1.0 + np.exp(np.clip(beta * (distance - scene.threshold), -50, 50)))).astype(np.float32)


def step_hypotheses(rng: np.random.Generator, scene: Scene, weights: np.ndarray, count: int):
    """(transforms (H, 4, 4), anchors (H,)) from ``count`` minimal samples with anchors drawn by ``weights``."""
    triplets = sampling.local_triplets(rng, scene.scene_corr, count, scene.radius, scene.tree, weights, scene.model_corr,
                                       scene.tolerance, scene.min_edge)
    triplets = triplets[sampling.consistent_triplets(triplets, scene.model_corr, scene.scene_corr, scene.tolerance,
                                                     scene.min_edge)]
    return sampling.hypotheses_from_triplets(triplets, scene.model_corr, scene.scene_corr), triplets[:, 0]


@dataclass
class Rollout:
    transforms: np.ndarray   # (P, M, 4, 4) the instance chosen at each step of each outer run
    gains: np.ndarray        # (P, M) joint soft inlier count added by each step
    states: np.ndarray       # (P, M, C) float32 the state each step's weights were computed from
    anchors: np.ndarray      # (P, M, C) float32 how often each correspondence anchored a sample
    coverage: np.ndarray     # (P, M, C) float32 the state after each step


def rollout(net: SamplerNet, scene: Scene, rng: np.random.Generator, outer: int, steps: int, hypotheses: int,
            min_prob: float = 1e-8) -> Rollout:
    """P = ``outer`` independent runs of ``steps`` sequential instance searches (no gradient)."""
    count = len(scene.model_corr)
    state = np.zeros((outer, count), np.float32)
    transforms = np.tile(np.eye(4), (outer, steps, 1, 1))
    gains = np.zeros((outer, steps))
    states = np.zeros((outer, steps, count), np.float32)
    anchors = np.zeros((outer, steps, count), np.float32)
    coverage = np.zeros((outer, steps, count), np.float32)
    features = torch.from_numpy(scene.features)
    for step in range(steps):
        states[:, step] = state
        data = torch.cat([features[None].expand(outer, -1, -1), torch.from_numpy(state)[:, :, None]], dim=2)
        with torch.no_grad():
            weights = net(data).exp().numpy().astype(np.float64) + min_prob
        for run in range(outer):
            candidates, drawn = step_hypotheses(rng, scene, weights[run], hypotheses)
            if len(candidates) == 0:
                coverage[run, step] = state[run]
                continue
            np.add.at(anchors[run, step], drawn, 1.0)
            inliers = soft_inliers(candidates, scene)
            joint = np.maximum(inliers, state[run][None]).sum(axis=1)
            best = int(np.argmax(joint))
            gains[run, step] = joint[best] - state[run].sum()
            transforms[run, step] = candidates[best]
            state[run] = np.maximum(state[run], inliers[best])
            coverage[run, step] = state[run]
    return Rollout(transforms, gains, states, anchors, coverage)


def save_checkpoint(path, net: SamplerNet, extra: dict) -> None:
    checkpoint_io.save(path, "consac_sampler", net, extra)


def load_checkpoint(path: str, field: str) -> tuple[SamplerNet, dict]:
    """(SamplerNet in eval mode, the checkpoint dict). Fails with the field's name on a bad file."""
    return checkpoint_io.load(path, field, "consac_sampler", lambda architecture: SamplerNet(SamplerConfig(**architecture)),
                              "CONSAC sampler", "plugins.estimators.train_consac")
