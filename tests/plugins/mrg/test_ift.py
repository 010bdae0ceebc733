"""Instance-focused transformer: shapes for every switch, the mask's effect on attention."""

from __future__ import annotations

import pytest
import torch

from plugins.mrg.config import EMBEDDINGS
from plugins.mrg.ift import (
    InstanceFocusedTransformer, NeighbourMask, PairEmbedding, RegionalAssociation, mask_from_confidence,
)

from .conftest import tiny_config


def _features(batch, dim=24, seed=0):
    generator = torch.Generator().manual_seed(seed)
    n_model, n_scene = len(batch["model"]["coarse_points"]), len(batch["scene"]["coarse_points"])
    return torch.randn(n_model, dim, generator=generator), torch.randn(n_scene, dim, generator=generator)


@pytest.mark.parametrize("kind", EMBEDDINGS)
def test_pair_embedding_shapes(toy_batch, kind):
    cfg = tiny_config()
    out = PairEmbedding(kind, cfg)(toy_batch["scene"])
    if kind == "none":
        assert out is None
    else:
        n, k = toy_batch["scene"]["knn"].shape
        assert out.shape == (n, k, cfg.embedding_dim) and torch.isfinite(out).all()


@pytest.mark.parametrize("switches", [
    {}, {"use_ram": False}, {"use_nmm": False}, {"use_ift": False},
    {"embedding_ram": "none", "embedding_nmm": "none"}, {"embedding_ram": "age", "embedding_nmm": "gde"},
])
def test_transformer_shapes(toy_batch, switches):
    cfg = tiny_config(**switches)
    model_feats, scene_feats = _features(toy_batch)
    torch.manual_seed(0)
    out = InstanceFocusedTransformer(cfg, 24)(model_feats, scene_feats, toy_batch["model"], toy_batch["scene"], cfg.tau)
    n_scene, k = toy_batch["scene"]["knn"].shape
    assert out["model_feats_coarse"].shape == (len(model_feats), cfg.hidden_dim)
    assert out["scene_feats_coarse"].shape == (n_scene, cfg.hidden_dim)
    assert torch.allclose(out["scene_feats_coarse"].norm(dim=1), torch.ones(n_scene), atol=1e-5)
    if cfg.use_ift and cfg.use_nmm:
        assert len(out["mask_logits"]) == cfg.num_blocks
        assert out["confidence"].shape == (n_scene, k) and out["mask"].dtype == torch.bool
        assert bool(((out["confidence"] >= cfg.tau) == out["mask"]).all())
    else:
        assert out["mask"] is None and out["mask_logits"] == []


def _perturbed_output(module, x, knn, mask, row, column):
    base = module(x, knn, None, mask)
    moved = x.clone()
    moved[knn[row, column]] += 10.0
    return base[row], module(moved, knn, None, mask)[row]


def test_masked_neighbours_are_ignored_by_the_regional_association():
    torch.manual_seed(0)
    n, k, d = 6, 4, 16
    x = torch.randn(n, d)
    # point 0's neighbours are 1..3 plus itself; points 4 and 5 are nobody's neighbours but their own
    knn = torch.tensor([[0, 1, 2, 3], [1, 0, 2, 3], [2, 1, 0, 3], [3, 2, 1, 0], [4, 5, 0, 1], [5, 4, 0, 1]])
    confidence = torch.ones(n, k)
    confidence[0, 2] = 0.1  # point 0 believes neighbour 2 (point 2) is another instance
    mask = mask_from_confidence(confidence, 0.5)
    module = RegionalAssociation(d, 2, None).eval()
    with torch.no_grad():
        before, after = _perturbed_output(module, x, knn, mask, row=0, column=2)
        assert torch.allclose(before, after, atol=1e-5)        # masked neighbour: no influence
        before, after = _perturbed_output(module, x, knn, mask, row=0, column=1)
        assert not torch.allclose(before, after, atol=1e-3)    # kept neighbour: influence
        before, after = _perturbed_output(module, x, knn, None, row=0, column=2)
        assert not torch.allclose(before, after, atol=1e-3)    # without the mask it does matter


def test_mask_keeps_the_self_entry():
    mask = mask_from_confidence(torch.zeros(3, 4), 0.5)
    assert torch.all(mask[:, 0] == 0) and torch.all(mask[:, 1:] < -1e8)


def test_neighbour_mask_logits_shape(toy_batch):
    cfg = tiny_config()
    module = NeighbourMask(16, 2, cfg.embedding_dim)
    emb = PairEmbedding("age", cfg)(toy_batch["scene"])
    n, k = toy_batch["scene"]["knn"].shape
    logits = module(torch.randn(n, 16), toy_batch["scene"]["knn"], emb)
    assert logits.shape == (n, k) and torch.isfinite(logits).all()
