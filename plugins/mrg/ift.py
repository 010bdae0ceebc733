"""Instance-focused transformer (paper Section 3.2): regional association module (Eqs. 2-5),
cross-attention (Eqs. 6-7) and neighbour mask module (Eqs. 8-10).

One block = RAM on P (the model) and Q (the scene) (shared weights; on Q the scores carry the additive mask m_ij of the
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

Two forms of each module's forward: with autograd (training) the straightforward one, which is
the reference; without (inference, the stage) the same computation in cache-sized row chunks with
fused attention and folded linear layers (plugins/mrg/README.md, "Inference paths";
tests/plugins/mrg/test_inference_equivalence.py keeps the two in agreement).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import MRGConfig

NEG = -1e9           # additive mask value for "other instance": exp() underflows to 0 without inf - inf NaNs
ROW_CHUNK = 4096     # k-NN attention runs over row chunks: peak memory stays bounded on large scans
# Inference (no autograd) runs the (N, k, .) work in much smaller row chunks: a (128, 16, 256)
# gather is 2 MB and stays in the L2 cache for the ops that follow it, where 4096-row chunks
# stream every intermediate through main memory (several times slower per k-NN layer on a large
# scan). The pair embeddings do more arithmetic per row, so a larger chunk amortises more calls.
INFERENCE_CHUNK = 128
EMBEDDING_CHUNK = 256


def row_chunks(n: int, size: int) -> list[slice]:
    """Row slices of at most ``size`` rows covering range(n)."""
    return [slice(start, min(start + size, n)) for start in range(0, n, size)]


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
        """(N, k, E) embedding of every (superpoint, neighbour) pair of ``cloud``, or None."""
        if self.kind == "none":
            return None
        n = len(cloud["knn"])
        if torch.is_grad_enabled():
            return self._rows(cloud, slice(0, n))
        # Inference: every pair is independent, so row chunks give the same values while the
        # (N, k, angle_k, E) sinusoid temporaries stay in the cache.
        layers = self._inference_layers()
        out = cloud["coarse_points"].new_empty((n, cloud["knn"].shape[1], self.dim))
        for rows in row_chunks(n, EMBEDDING_CHUNK):
            out[rows] = self._rows_inference(cloud, rows, layers)
        return out

    def paired_with(self, other: "PairEmbedding", cloud: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(this embedding, ``other``'s) of ``cloud``'s pairs, each (N, k, E), at inference.

        Two geo embeddings (the RAM's and the NMM's on the scan) differ only in their linear
        layers, so the pair geometry and its sinusoids are computed once and one layer of both
        layers' rows gives both embeddings (the same values as two calls)."""
        if torch.is_grad_enabled() or not self.kind == other.kind == "geo":
            return self(cloud), other(cloud)
        layers = {name: _stacked(getattr(self, name), getattr(other, name), self.dim) for name in ("distance", "angle")}
        n, k, e = len(cloud["knn"]), cloud["knn"].shape[1], self.dim
        first = cloud["coarse_points"].new_empty((n, k, e))
        second = cloud["coarse_points"].new_empty((n, k, e))
        for rows in row_chunks(n, EMBEDDING_CHUNK):
            both = self._rows_inference(cloud, rows, layers)                            # (n', k, 2E)
            first[rows], second[rows] = both[..., :e], both[..., e:]
        return first, second

    def _rows(self, cloud: dict, rows: slice) -> torch.Tensor:
        """The embedding of the pairs of superpoints ``rows``, layer by layer: (n, k, E)."""
        points, knn = cloud["coarse_points"], cloud["knn"][rows]
        e = self.dim
        if self.kind == "gde":
            return self.geodesic(sinusoid(cloud["geodesic"][rows] / self.sigma_d, e))
        offsets = gather_rows(points, knn) - points[rows, None, :]                               # (n, k, 3)
        if self.kind == "geo":
            distance, angle = self._geo_scalars(offsets)
            if angle is None:
                return self.distance(sinusoid(distance, e))
            waves = sinusoid(torch.cat([distance[None], angle]), e)                   # one call: (1 + a, n, k, E)
            return self.distance(waves[0]) + self.angle(waves[1:]).amax(dim=0)
        # age: normals, curvature and geodesic distance, each embedded, then fused (Eq. 8)
        scalars = self._age_scalars(cloud, rows, offsets)                             # (n, k, 6)
        f_normal = self.normal(sinusoid(scalars[..., :3], e).flatten(-2))
        f_curve = self.curve(sinusoid(scalars[..., 3:5], e).flatten(-2))
        f_gde = self.geodesic(sinusoid(scalars[..., 5], e))
        return self.mlp(torch.cat([f_normal, f_curve, f_gde], dim=-1))

    def _geo_scalars(self, offsets: torch.Tensor):
        """distance / sigma_d (n, k) and the angles / sigma_a (a, n, k) to the angle_k nearest
        neighbours (None without any), from the pair offsets (n, k, 3)."""
        distance = offsets.norm(dim=-1) / self.sigma_d
        refs = offsets[:, 1:1 + self.angle_k].transpose(0, 1)[:, :, None, :]         # (a, n, 1, 3), self excluded
        if refs.shape[0] == 0:
            return distance, None
        # Reference-major (a, n, k) layout: the max over the references is then an elementwise
        # maximum of contiguous (n, k, E) slices (a max over an inner size-a dimension is several
        # times slower on CPU); cross and dot broadcast, no expand copies.
        cross = torch.linalg.cross(refs, offsets[None], dim=-1)                       # (a, n, k, 3)
        dot = (refs * offsets[None]).sum(-1)
        return distance, torch.rad2deg(torch.atan2(cross.norm(dim=-1), dot)) / self.sigma_a

    def _age_scalars(self, cloud: dict, rows: slice, offsets: torch.Tensor) -> torch.Tensor:
        """(n, k, 6) scaled pair scalars of the age embedding: 3 normal angles / sigma_a, the two
        curvatures / sigma_c, the geodesic distance / sigma_d (written into one buffer)."""
        knn = cloud["knn"][rows]
        normals, curvature = cloud["normals"], cloud["curvature"]
        direction = offsets / offsets.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        n_i, n_j = normals[rows, None, :], gather_rows(normals, knn)
        scalars = offsets.new_empty((*knn.shape, 6))
        for column, (a, b) in enumerate(((n_i, n_j), (n_i, direction), (n_j, direction))):
            torch.sum(a * b, dim=-1, out=scalars[..., column])
        angles = scalars[..., :3]
        angles.abs_().clamp_(0.0, 1.0).acos_().rad2deg_().div_(self.sigma_a)          # in [0, 90] / sigma_a
        torch.div(curvature[rows, None].expand_as(knn), self.sigma_c, out=scalars[..., 3])
        torch.div(gather_rows(curvature, knn), self.sigma_c, out=scalars[..., 4])
        torch.div(cloud["geodesic"][rows], self.sigma_d, out=scalars[..., 5])
        return scalars

    def _inference_layers(self) -> dict:
        """The layers applied to sinusoids, as SinusoidLinear (no concatenated sinusoid inputs).

        age: the normal, curve and geodesic layers composed with the first layer of its MLP (all
        linear, no activation between them) into one (6E -> E) layer on the sinusoids of the six
        pair scalars, in place of three layers, a concatenation and MLP_2's first layer.
        """
        e = self.dim
        if self.kind == "gde":
            return {"geodesic": SinusoidLinear(self.geodesic.weight, self.geodesic.bias, 1, e)}
        if self.kind == "geo":
            return {"distance": SinusoidLinear(self.distance.weight, self.distance.bias, 1, e),
                    "angle": SinusoidLinear(self.angle.weight, self.angle.bias, 1, e)}
        first = self.mlp[0]
        blocks = [first.weight[:, i * e:(i + 1) * e] for i in range(3)]
        layers = (self.normal, self.curve, self.geodesic)
        weight = torch.cat([block @ layer.weight for block, layer in zip(blocks, layers)], dim=1)
        bias = first.bias + sum(block @ layer.bias for block, layer in zip(blocks, layers))
        return {"age": SinusoidLinear(weight, bias, 6, e)}

    def _rows_inference(self, cloud: dict, rows: slice, layers: dict) -> torch.Tensor:
        """``_rows`` at inference, with the layers of ``_inference_layers``: (n, k, E)."""
        points, knn = cloud["coarse_points"], cloud["knn"][rows]
        if self.kind == "gde":
            return layers["geodesic"](cloud["geodesic"][rows, :, None] / self.sigma_d)
        offsets = gather_rows(points, knn) - points[rows, None, :]
        if self.kind == "geo":
            distance, angle = self._geo_scalars(offsets)
            out = layers["distance"](distance[..., None])
            if angle is not None:
                out += layers["angle"](angle[..., None]).amax(dim=0)
            return out
        hidden = layers["age"](self._age_scalars(cloud, rows, offsets))
        return self.mlp[2](self.mlp[1](hidden))


def _stacked(first: nn.Linear, second: nn.Linear, dim: int) -> "SinusoidLinear":
    """One SinusoidLinear whose outputs are ``first``'s then ``second``'s (both fed one scalar)."""
    return SinusoidLinear(torch.cat([first.weight, second.weight]), torch.cat([first.bias, second.bias]), 1, dim)


class SinusoidLinear:
    """``F.linear(sinusoid(x, dim).flatten(-2), weight, bias)`` for x (..., s), without building
    the (..., s * dim) sinusoid input: the weight is split once into the columns that multiply
    the sines and those that multiply the cosines, and two matmuls accumulate into the output
    (a concatenation along a 16-float inner dimension is a slow copy on CPU). Inference only.
    """

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, scalars: int, dim: int) -> None:
        out, half = weight.shape[0], dim // 2
        columns = weight.view(out, scalars, dim)          # an odd dim's zero channel multiplies nothing
        self.sin_t = columns[:, :, :half].reshape(out, -1).T.contiguous()              # (s * half, out)
        self.cos_t = columns[:, :, half:2 * half].reshape(out, -1).T.contiguous()
        self.bias, self.half = bias, half

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """x (..., s) -> (..., out)."""
        half = self.half
        omega = torch.exp(torch.arange(half, dtype=x.dtype, device=x.device) * (-math.log(10000.0) / max(half, 1)))
        angles = (x[..., None] * omega).reshape(-1, self.sin_t.shape[0])               # (M, s * half)
        out = torch.addmm(self.bias, angles.sin(), self.sin_t)
        return out.addmm_(angles.cos(), self.cos_t).view(*x.shape[:-1], -1)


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
        if not torch.is_grad_enabled():
            return self._forward_inference(x, knn, embedding, mask)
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

    def _forward_inference(self, x, knn, embedding, mask):
        """The same attention without autograd (the training path above is the reference).

        Keys and values come from one (N, 2d) projection, so each chunk does one gather; the
        relation term and the mask form SDPA's additive bias (chunk, h, 1, k); the fused CPU
        scaled_dot_product_attention then does scores, softmax and the weighted sum without the
        einsum permute-copies of the (chunk, k, h, dh) tensors.
        """
        n, k = knn.shape
        h, dh = self.heads, self.head_dim
        q = self.query(x)                                                             # (N, d)
        kv = F.linear(x, torch.cat([self.key.weight, self.value.weight]),
                      torch.cat([self.key.bias, self.value.bias]))                    # (N, 2d)
        projected = None
        if self.relation is not None and embedding is not None:
            # ((f_i W^Q) W^R^T) / sqrt(d_h): the bias is added after SDPA's own 1/sqrt(d_h) scaling
            projected = torch.einsum("nhd,hde->nhe", q.view(-1, h, dh),
                                     self.relation.weight.view(h, dh, -1)) / math.sqrt(dh)  # (N, h, E)
        out = []
        scratch = kv.new_empty((min(n, INFERENCE_CHUNK) * k, 2 * h * dh))  # one gather buffer for all chunks
        for rows in row_chunks(n, INFERENCE_CHUNK):
            c = rows.stop - rows.start
            index = knn[rows].reshape(-1)
            gathered = torch.index_select(kv, 0, index, out=scratch[:len(index)]).view(c, k, 2, h, dh)
            bias = None
            if projected is not None:
                bias = torch.bmm(projected[rows], embedding[rows].transpose(1, 2))     # (c, h, k)
            if mask is not None:
                bias = mask[rows][:, None, :] if bias is None else bias + mask[rows][:, None, :]
            attention = F.scaled_dot_product_attention(
                q[rows].view(c, h, 1, dh), gathered[:, :, 0].transpose(1, 2), gathered[:, :, 1].transpose(1, 2),
                attn_mask=None if bias is None else bias.unsqueeze(2))                  # (c, h, 1, dh)
            out.append(attention.reshape(c, h * dh))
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
        if torch.is_grad_enabled():
            out = []
            for rows in row_chunks(len(x), ROW_CHUNK):
                f3 = gather_rows(x, knn[rows])                                                     # (n', k, d)
                logits = f3 if mask is None else f3 + mask[rows][..., None]
                pooled = (f3 * torch.softmax(logits, dim=1)).sum(dim=1)
                out.append(self.mlp1(torch.cat([f1[rows], pooled], dim=-1)))
            return self.ffn(self.norm(x + torch.cat(out)))
        # Inference: the pooling in cache-sized chunks, vecdot fusing the product and the sum over
        # neighbours (one pass, no (n', k, d) product tensor); MLP_1 once over all rows.
        pooled = []
        for rows in row_chunks(len(x), INFERENCE_CHUNK):
            f3 = gather_rows(x, knn[rows])
            logits = f3 if mask is None else f3 + mask[rows][..., None]
            pooled.append(torch.linalg.vecdot(torch.softmax(logits, dim=1), f3, dim=1))
        pooled = torch.cat(pooled) if pooled else x.new_zeros((0, x.shape[1]))
        # MLP_1's first layer on cat(f1, pooled) as two accumulated matmuls (no (N, 2d) copy)
        first, d = self.mlp1[0], x.shape[1]
        hidden = torch.addmm(F.linear(f1, first.weight[:, :d], first.bias), pooled, first.weight[:, d:].T)
        return self.ffn(self.norm(x + self.mlp1[2](self.mlp1[1](hidden))))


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
        if torch.is_grad_enabled():
            attention = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(dh), dim=-1)   # (h, N, M)
            message = (attention @ v).transpose(0, 1).reshape(-1, h * dh)
        else:  # inference: fused attention, no (h, N, M) score and probability tensors
            message = F.scaled_dot_product_attention(q[None], k[None], v[None])[0].transpose(0, 1).reshape(-1, h * dh)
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
        out = []
        # One chunk while training; cache-sized chunks at inference (the (n', k, d/2) temporaries).
        for rows in [slice(0, len(x))] if torch.is_grad_enabled() else row_chunks(len(x), INFERENCE_CHUNK):
            pre = gather_rows(z, knn[rows]) - z[rows, None, :] + self.point_proj.bias
            if self.pair_proj is not None and embedding is not None:
                pre = pre + self.pair_proj(embedding[rows])
            out.append(self.head(pre).squeeze(-1))
        return torch.cat(out) if out else z.new_zeros(knn.shape)


def mask_from_confidence(confidence: torch.Tensor, tau: float) -> torch.Tensor:
    """Eq. 10 as an additive attention mask: 0 where a_ij >= tau, NEG otherwise; the self entry
    (column 0 of a self-first k-NN) always stays 0 so every softmax keeps one term."""
    mask = torch.where(confidence >= tau, 0.0, NEG).to(confidence.dtype)
    mask[:, 0] = 0.0
    return mask


class InstanceFocusedTransformer(nn.Module):
    """Blocks of RAM -> cross-attention -> NMM on the superpoint features of the model (x) and the scene (y)."""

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

    def forward(self, model_feats: torch.Tensor, scene_feats: torch.Tensor, model: dict, scene: dict,
                tau: float) -> dict:
        """model_feats (N_model, C), scene_feats (N_scene, C) backbone superpoint features; model,
        scene: the batch's sides.

        Returns model_feats_coarse (N_model, d), scene_feats_coarse (N_scene, d) L2-normalised,
        mask_logits: list (one per block) of (N_scene, k) logits of A, confidence (N_scene, k) = A of
        the last block, mask (N_scene, k) bool M^Q (a_ij >= tau; None without the NMM).
        """
        x, y = self.input(model_feats), self.input(scene_feats)
        logits = []
        mask = None
        if self.enabled:
            # The blocks compute in their parameters' dtype: float32, or bfloat16 for a copy made by
            # ``blocks_in_dtype`` (inference on a CPU with native bfloat16). The pair embeddings stay
            # float32 (sines of angles of several radians need its mantissa) and are cast after.
            dtype = self.ram[0].norm.weight.dtype
            model_pairs = _cast(self.embed_ram(model), dtype)
            if self.embed_nmm is not None:
                scene_pairs, scene_mask_pairs = (_cast(embedding, dtype) for embedding
                                                 in self.embed_ram.paired_with(self.embed_nmm, scene))
            else:
                scene_pairs, scene_mask_pairs = _cast(self.embed_ram(scene), dtype), None
            x, y = x.to(dtype), y.to(dtype)
            for block in range(self.cfg.num_blocks):
                x = self.ram[block](x, model["knn"], model_pairs, None)  # the model is one instance: no mask
                y = self.ram[block](y, scene["knn"], scene_pairs, mask)
                x, y = self.cross[block](x, y), self.cross[block](y, x)
                if self.nmm is not None:
                    logits.append(self.nmm[block](y, scene["knn"], scene_mask_pairs).float())
                    mask = mask_from_confidence(torch.sigmoid(logits[-1]).detach(), tau).to(dtype)
            x, y = x.float(), y.float()
        out = {
            "model_feats_coarse": F.normalize(self.output(x), dim=-1),
            "scene_feats_coarse": F.normalize(self.output(y), dim=-1),
            "mask_logits": logits,
            "confidence": torch.sigmoid(logits[-1]) if logits else None,
            "mask": (torch.sigmoid(logits[-1]) >= tau) if logits else None,
        }
        return out


def _cast(embedding: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor | None:
    return None if embedding is None else embedding.to(dtype)


def blocks_in_dtype(transformer: InstanceFocusedTransformer, dtype: torch.dtype) -> InstanceFocusedTransformer:
    """A copy of ``transformer`` whose blocks (RAM, cross-attention, NMM) hold ``dtype`` parameters
    (for inference only; the input, output and pair-embedding layers stay float32)."""
    import copy

    converted = copy.deepcopy(transformer)
    if converted.enabled:
        for blocks in (converted.ram, converted.cross, converted.nmm):
            if blocks is not None:
                blocks.to(dtype)
    return converted
