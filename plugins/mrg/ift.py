"""Instance-focused transformer (paper Section 3.2): regional association module (Eqs. 2-5),
cross-attention (Eqs. 6-7) and neighbour mask module (Eqs. 8-10).

One block = RAM on P and Q (shared weights; on Q the scores carry the additive mask m_ij of the
previous block's neighbour mask) -> cross-attention both ways -> NMM on Q, which predicts the
confidences A and, through tau, the mask M^Q for the next block, IHG and fine matching.

Pair embeddings (for every superpoint i and each of its k-NN j), switchable per place:
  none: no geometric term;
  geo:  GeoTransformer's geometric structure embedding (pair distance + max-pooled angles to the
        angle_k nearest neighbours of i);
  gde:  geodesic distance along the superpoint graph;
  age:  aggregated geometric embedding MLP_2(cat(f_normal, f_curve, f_gde)) (Eq. 8).
Normal features use |cos| of PCA normals: PCA signs are arbitrary and the model and scan normals
need not be oriented alike.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import MRGConfig

NEG = -1e9           # additive mask value for "other instance": exp() underflows to 0 without inf - inf NaNs
ROW_CHUNK = 4096     # k-NN attention runs over row chunks: peak memory stays bounded on large scans


def sinusoid(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sinusoidal embedding of a scalar: (...,) -> (..., dim) (sines, then cosines:
    a linear layer always follows, so the channel order is immaterial)."""
    half = dim // 2
    omega = torch.exp(torch.arange(half, dtype=x.dtype, device=x.device) * (-math.log(10000.0) / max(half, 1)))
    angles = x[..., None] * omega
    parts = [angles.sin(), angles.cos()]
    if dim % 2:
        parts.append(torch.zeros_like(x)[..., None])
    return torch.cat(parts, dim=-1)


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (N, ...) rows at index (...) -> (index..., ...). index_select's backward (index_add_) is
    about twice as fast on CPU as advanced indexing's (index_put_ with accumulate)."""
    return torch.index_select(x, 0, index.reshape(-1)).view(*index.shape, *x.shape[1:])


class PairEmbedding(nn.Module):
    """Embedding of every (superpoint, k-NN neighbour) pair: (N, k, E) or None for ``none``."""

    def __init__(self, kind: str, cfg: MRGConfig) -> None:
        super().__init__()
        self.kind = kind
        self.dim = cfg.embedding_dim
        self.sigma_d, self.sigma_a, self.sigma_c = cfg.sigma_d, cfg.sigma_a, cfg.sigma_c
        self.angle_k = cfg.angle_k
        e = cfg.embedding_dim
        if kind == "geo":
            self.distance = nn.Linear(e, e)
            self.angle = nn.Linear(e, e)
        elif kind == "gde":
            self.geodesic = nn.Linear(e, e)
        elif kind == "age":
            self.normal = nn.Linear(3 * e, e)
            self.curve = nn.Linear(2 * e, e)
            self.geodesic = nn.Linear(e, e)
            self.mlp = nn.Sequential(nn.Linear(3 * e, e), nn.LeakyReLU(0.1), nn.Linear(e, e))

    def forward(self, cloud: dict) -> torch.Tensor | None:
        if self.kind == "none":
            return None
        points, knn = cloud["coarse_points"], cloud["knn"]
        e = self.dim
        if self.kind == "gde":
            return self.geodesic(sinusoid(cloud["geodesic"] / self.sigma_d, e))
        offsets = gather_rows(points, knn) - points[:, None, :]                                  # (N, k, 3)
        if self.kind == "geo":
            distance = self.distance(sinusoid(offsets.norm(dim=-1) / self.sigma_d, e))
            refs = offsets[:, 1:1 + self.angle_k]                                    # (N, a, 3), self excluded
            if refs.shape[1] == 0:
                return distance
            cross = torch.linalg.cross(refs[:, None, :, :].expand(-1, knn.shape[1], -1, -1),
                                       offsets[:, :, None, :].expand(-1, -1, refs.shape[1], -1), dim=-1)
            dot = (refs[:, None, :, :] * offsets[:, :, None, :]).sum(-1)
            angle = torch.rad2deg(torch.atan2(cross.norm(dim=-1), dot))             # (N, k, a)
            angular = self.angle(sinusoid(angle / self.sigma_a, e)).max(dim=2).values
            return distance + angular
        # age: normals, curvature and geodesic distance, each embedded, then fused (Eq. 8)
        normals = cloud["normals"]
        direction = offsets / offsets.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        n_i, n_j = normals[:, None, :], gather_rows(normals, knn)
        cosines = torch.stack([(n_i * n_j).sum(-1), (n_i * direction).sum(-1), (n_j * direction).sum(-1)], -1).abs()
        angles = torch.rad2deg(torch.acos(cosines.clamp(0.0, 1.0)))                # (N, k, 3) in [0, 90]
        f_normal = self.normal(sinusoid(angles / self.sigma_a, e).flatten(-2))
        curvature = cloud["curvature"]
        pair_curvature = torch.stack([curvature[:, None].expand_as(knn), gather_rows(curvature, knn)], -1).to(points.dtype)
        f_curve = self.curve(sinusoid(pair_curvature / self.sigma_c, e).flatten(-2))
        f_gde = self.geodesic(sinusoid(cloud["geodesic"] / self.sigma_d, e))
        return self.mlp(torch.cat([f_normal, f_curve, f_gde], dim=-1))


class KnnAttention(nn.Module):
    """Multi-head attention of each point over its k-NN (Eqs. 2-3).

    e_ij = (f_i W^Q)(f_ij W^K + g_ij W^R)^T / sqrt(d_h) + m_ij ; f1_i = sum_j softmax_j(e_ij) f_ij W^V.
    The g_ij W^R term is evaluated as ((f_i W^Q) W^R^T) . g_ij, which never materialises the
    (N, k, d) projected embedding.
    """

    def __init__(self, d: int, heads: int, embedding_dim: int | None) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, d // heads
        self.query, self.key, self.value = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.relation = nn.Linear(embedding_dim, d, bias=False) if embedding_dim else None

    def forward(self, x: torch.Tensor, knn: torch.Tensor, embedding: torch.Tensor | None,
                mask: torch.Tensor | None) -> torch.Tensor:
        """x (N, d), knn (N, k), embedding (N, k, E) or None, mask (N, k) additive or None -> (N, d)."""
        n, k = knn.shape
        h, dh = self.heads, self.head_dim
        keys, values = self.key(x), self.value(x)
        out = []
        for start in range(0, n, ROW_CHUNK):
            rows = slice(start, min(start + ROW_CHUNK, n))
            index = knn[rows]
            q = self.query(x[rows]).view(-1, h, dh)                                  # (n', h, dh)
            kk = gather_rows(keys, index).view(-1, k, h, dh)                              # (n', k, h, dh)
            scores = torch.einsum("nhd,nkhd->nhk", q, kk)
            if self.relation is not None and embedding is not None:
                weight = self.relation.weight.view(h, dh, -1)                         # (h, dh, E)
                projected = torch.einsum("nhd,hde->nhe", q, weight)
                scores = scores + torch.einsum("nhe,nke->nhk", projected, embedding[rows])
            scores = scores / math.sqrt(dh)
            if mask is not None:
                scores = scores + mask[rows][:, None, :]
            attention = torch.softmax(scores, dim=-1)
            vv = gather_rows(values, index).view(-1, k, h, dh)
            out.append(torch.einsum("nhk,nkhd->nhd", attention, vv).reshape(-1, h * dh))
        return torch.cat(out) if out else x.new_zeros((0, h * dh))


class FeedForward(nn.Module):
    """x -> LN(x + W2 relu(W1 x)): the transformer's position-wise MLP with residual."""

    def __init__(self, d: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, d))
        self.norm = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.mlp(x))


class RegionalAssociation(nn.Module):
    """RAM (Eqs. 2-5). ``plain=True``: standard k-NN self-attention (the ablation without RAM)."""

    def __init__(self, d: int, heads: int, embedding_dim: int | None, plain: bool = False) -> None:
        super().__init__()
        self.plain = plain
        self.attention = KnnAttention(d, heads, embedding_dim)
        if plain:
            self.output = nn.Linear(d, d)
        else:
            self.mlp1 = nn.Sequential(nn.Linear(2 * d, d), nn.LeakyReLU(0.1), nn.Linear(d, d))
        self.norm = nn.LayerNorm(d)
        self.ffn = FeedForward(d)

    def forward(self, x, knn, embedding=None, mask=None):
        """x (N, d), knn (N, k), embedding (N, k, E)/None, mask (N, k) additive/None -> (N, d)."""
        if self.plain:
            return self.ffn(self.norm(x + self.output(self.attention(x, knn, embedding, None))))
        f1 = self.attention(x, knn, embedding, mask)
        # Eqs. 4-5: f2 = cat(repeat(f1, k), f3); h = MLP_1(sum_j f2_j * softmax_j(f2_j)). The repeated
        # half is constant over j, so its softmax-weighted sum is f1 itself; only the f3 half (the
        # neighbours kept by M^Q, others excluded from the softmax) needs pooling.
        out = []
        for start in range(0, len(x), ROW_CHUNK):
            rows = slice(start, min(start + ROW_CHUNK, len(x)))
            f3 = gather_rows(x, knn[rows])                                                         # (n', k, d)
            logits = f3 if mask is None else f3 + mask[rows][..., None]
            pooled = (f3 * torch.softmax(logits, dim=1)).sum(dim=1)
            out.append(self.mlp1(torch.cat([f1[rows], pooled], dim=-1)))
        return self.ffn(self.norm(x + torch.cat(out)))


class CrossAttention(nn.Module):
    """Eqs. 6-7: every superpoint of one cloud attends to all superpoints of the other."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, d // heads
        self.query, self.key, self.value = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.output = nn.Linear(d, d)
        self.norm = nn.LayerNorm(d)
        self.ffn = FeedForward(d)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x (N, d) queries, y (M, d) keys/values -> (N, d)."""
        h, dh = self.heads, self.head_dim
        q = self.query(x).view(-1, h, dh).transpose(0, 1)                              # (h, N, dh)
        k = self.key(y).view(-1, h, dh).transpose(0, 1)
        v = self.value(y).view(-1, h, dh).transpose(0, 1)
        attention = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(dh), dim=-1)       # (h, N, M)
        message = (attention @ v).transpose(0, 1).reshape(-1, h * dh)
        return self.ffn(self.norm(x + self.output(message)))


class NeighbourMask(nn.Module):
    """NMM (Eqs. 8-10): k-NN self-attention with the NMM embedding, then
    a_ij = sigmoid(MLP_3(cat(y_ij - y_i, o_ij))). Returns (N, k) logits of a."""

    def __init__(self, d: int, heads: int, embedding_dim: int | None) -> None:
        super().__init__()
        self.attention = KnnAttention(d, heads, embedding_dim)
        self.output = nn.Linear(d, d)
        self.norm = nn.LayerNorm(d)
        self.ffn = FeedForward(d)
        hidden = d // 2
        # MLP_3's first layer is linear in the concatenation, so it splits into a part applied per
        # point before the gather (no (N, k, d) difference tensor) and a part on o_ij.
        self.point_proj = nn.Linear(d, hidden)
        self.pair_proj = nn.Linear(embedding_dim, hidden, bias=False) if embedding_dim else None
        self.head = nn.Sequential(nn.LeakyReLU(0.1), nn.Linear(hidden, 1))

    def forward(self, x, knn, embedding=None):
        y = self.ffn(self.norm(x + self.output(self.attention(x, knn, embedding, None))))
        z = self.point_proj(y)
        pre = gather_rows(z, knn) - z[:, None, :] + self.point_proj.bias
        if self.pair_proj is not None and embedding is not None:
            pre = pre + self.pair_proj(embedding)
        return self.head(pre).squeeze(-1)


def mask_from_confidence(confidence: torch.Tensor, tau: float) -> torch.Tensor:
    """Eq. 10 as an additive attention mask: 0 where a_ij >= tau, NEG otherwise; the self entry
    (column 0 of a self-first k-NN) always stays 0 so every softmax keeps one term."""
    mask = torch.where(confidence >= tau, 0.0, NEG).to(confidence.dtype)
    mask[:, 0] = 0.0
    return mask


class InstanceFocusedTransformer(nn.Module):
    """Blocks of RAM -> cross-attention -> NMM on the superpoint features of P and Q."""

    def __init__(self, cfg: MRGConfig, in_dim: int) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.cfg = cfg
        self.input = nn.Linear(in_dim, d)
        self.output = nn.Linear(d, d)
        self.enabled = cfg.use_ift
        if not self.enabled:
            return
        ram_dim = None if cfg.embedding_ram == "none" else cfg.embedding_dim
        nmm_dim = None if cfg.embedding_nmm == "none" else cfg.embedding_dim
        self.embed_ram = PairEmbedding(cfg.embedding_ram, cfg)
        self.embed_nmm = PairEmbedding(cfg.embedding_nmm, cfg) if cfg.use_nmm else None
        self.ram = nn.ModuleList(RegionalAssociation(d, cfg.num_heads, ram_dim, plain=not cfg.use_ram)
                                 for _ in range(cfg.num_blocks))
        self.cross = nn.ModuleList(CrossAttention(d, cfg.num_heads) for _ in range(cfg.num_blocks))
        self.nmm = nn.ModuleList(NeighbourMask(d, cfg.num_heads, nmm_dim) for _ in range(cfg.num_blocks)) \
            if cfg.use_nmm else None

    def forward(self, feats_p: torch.Tensor, feats_q: torch.Tensor, src: dict, tgt: dict, tau: float) -> dict:
        """feats_p (N_P, C), feats_q (N_Q, C) backbone superpoint features.

        Returns feats_p (N_P, d), feats_q (N_Q, d) L2-normalised, mask_logits: list (one per block)
        of (N_Q, k) logits of A, confidence (N_Q, k) = A of the last block, mask (N_Q, k) bool
        M^Q (a_ij >= tau; None without the NMM).
        """
        x, y = self.input(feats_p), self.input(feats_q)
        logits = []
        mask = None
        if self.enabled:
            g_p, g_q = self.embed_ram(src), self.embed_ram(tgt)
            o_q = self.embed_nmm(tgt) if self.embed_nmm is not None else None
            for block in range(self.cfg.num_blocks):
                x = self.ram[block](x, src["knn"], g_p, None)       # the source is one instance: no mask
                y = self.ram[block](y, tgt["knn"], g_q, mask)
                x, y = self.cross[block](x, y), self.cross[block](y, x)
                if self.nmm is not None:
                    logits.append(self.nmm[block](y, tgt["knn"], o_q))
                    mask = mask_from_confidence(torch.sigmoid(logits[-1]).detach(), tau)
        out = {
            "feats_p": F.normalize(self.output(x), dim=-1),
            "feats_q": F.normalize(self.output(y), dim=-1),
            "mask_logits": logits,
            "confidence": torch.sigmoid(logits[-1]) if logits else None,
            "mask": (torch.sigmoid(logits[-1]) >= tau) if logits else None,
        }
        return out
