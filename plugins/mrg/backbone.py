"""KPConv-style feature pyramid (Thomas et al. 2019) in pure PyTorch, plus its KD-tree precomputation.

Neighbourhoods are computed once per sample on the CPU (scipy cKDTree) and padded to a fixed
``neighbour_limit`` with a *shadow* index (= number of support points): the shadow row of the
padded support arrays sits far away with zero features, so it has zero kernel influence and
gathers need no masks.

Rigid KPConv: 15 fixed kernel points (centre, 6 on the axes, 8 on the cube diagonals, at 2/3 of
the conv radius), linear influence max(0, 1 - |y - x_k| / sigma), output divided by the number of
real neighbours so sparse and dense regions give comparable responses.

The model and the scene are processed as one stacked batch (GeoTransformer's practice): the group
normalisation then uses statistics shared by both clouds, so the same geometry gives the same
feature in the CAD model and in the scan.

At inference (no autograd) the convolutions, the max-pool and the group norms take chunked forms of
the same computation (``KernelGeometry``, ``INFERENCE_CHUNK``); training runs the whole-level forms.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import nn

from plugins.lib.voxels import majority_labels, voxel_grid, voxel_means

SHADOW_DISTANCE = 1e6
# Rows per chunk of the (M, K, .) work at inference: a (256, 24, 32) gather, the (256, 24, 15)
# influences and the (256, 15, 32) kernel responses stay in the L2 cache; whole-level tensors
# (tens of MB on a scan) stream every intermediate through main memory instead.
INFERENCE_CHUNK = 256


def _chunks(n: int, size: int = INFERENCE_CHUNK):
    return [slice(start, min(start + size, n)) for start in range(0, n, size)]


# ---------------------------------------------------------------------------------------------
# KD-tree precomputation (numpy)
# ---------------------------------------------------------------------------------------------

def grid_subsample(points: np.ndarray, voxel: float, labels: np.ndarray | None = None):
    """Barycentre of the points in each voxel (KPConv grid subsampling).

    points: (N, 3) float; labels: (N,) int or None (majority vote per voxel, ties to the smaller).
    Returns (M, 3) float32 barycentres in a deterministic order (sorted voxel keys), (M,) labels or
    None, and (N,) int64 voxel index of every input point.
    """
    points = np.asarray(points, dtype=np.float64)
    if voxel <= 0:
        raise ValueError(f"grid_subsample voxel must be > 0, got {voxel}")
    if len(points) == 0:
        return np.zeros((0, 3), np.float32), None if labels is None else np.zeros(0, np.int64), np.zeros(0, np.int64)
    inverse, counts = voxel_grid(points, voxel, anchor="origin")
    centres = voxel_means(points, inverse, counts)
    out_labels = None if labels is None else majority_labels(labels, inverse, len(counts)).astype(np.int64)
    return centres.astype(np.float32), out_labels, inverse.astype(np.int64)


def radius_neighbours(queries: np.ndarray, supports: np.ndarray, radius: float, limit: int,
                      workers: int = 1, tree: cKDTree | None = None) -> np.ndarray:
    """(M, limit) int64: the up-to-``limit`` nearest supports within ``radius`` of each query,
    nearest first, padded with the shadow index ``len(supports)``. ``tree``: a cKDTree of
    ``supports`` already built (the same query, without building it again)."""
    if len(supports) == 0:
        return np.zeros((len(queries), limit), np.int64)
    k = min(limit, len(supports))
    tree = cKDTree(supports) if tree is None else tree
    _, index = tree.query(queries, k=k, distance_upper_bound=radius, workers=workers)
    index = np.asarray(index, np.int64).reshape(len(queries), k)
    if k < limit:
        index = np.concatenate([index, np.full((len(queries), limit - k), len(supports), np.int64)], axis=1)
    return index


def build_pyramid(points: np.ndarray, voxel_size: float, num_levels: int, radius_factor: float,
                  neighbour_limit: int, labels: np.ndarray | None = None, workers: int = 1) -> dict:
    """Grid-subsampled pyramid of one cloud with its KPConv neighbourhoods.

    points: (N, 3) input cloud (local frame, metres). Level l has voxel ``voxel_size * 2**l``;
    level 0 is the input itself re-gridded at ``voxel_size``.
    Returns a dict of lists (numpy):
      points[l]      (N_l, 3) float32
      neighbours[l]  (N_l, K) int64 radius neighbours within level l (shadow N_l)
      subsampling[l] (N_{l+1}, K) int64 neighbours in level l of the level-(l+1) points (shadow N_l)
      upsampling[l]  (N_l,) int64 nearest level-(l+1) point of each level-l point
      upsampling_distance[l] (N_l,) float64 its distance
      trees[l]       cKDTree of points[l] (one per level, reused by every query on the level)
      labels0        (N_0,) int64 majority input label per level-0 voxel, or None
      input_index0   (N_0,) int64 input row nearest to each level-0 point (to report correspondences)
    """
    pyramid = {"points": [], "neighbours": [], "subsampling": [], "upsampling": [], "upsampling_distance": []}
    current, labels0, _ = grid_subsample(points, voxel_size, labels)
    _, input_index0 = cKDTree(np.asarray(points, np.float64)).query(current, k=1, workers=workers)
    levels = [current]
    for level in range(1, num_levels):
        coarser, _, _ = grid_subsample(levels[-1], voxel_size * 2**level)
        levels.append(coarser)
    trees = [cKDTree(level_points) for level_points in levels]
    for level, level_points in enumerate(levels):
        radius = radius_factor * voxel_size * 2**level
        pyramid["points"].append(level_points)
        pyramid["neighbours"].append(radius_neighbours(level_points, level_points, radius, neighbour_limit, workers,
                                                       trees[level]))
        if level + 1 < num_levels:
            pyramid["subsampling"].append(radius_neighbours(levels[level + 1], level_points, radius, neighbour_limit,
                                                            workers, trees[level]))
            distance, nearest = trees[level + 1].query(level_points, k=1, workers=workers)
            pyramid["upsampling"].append(np.asarray(nearest, np.int64))
            pyramid["upsampling_distance"].append(np.asarray(distance, np.float64))
    pyramid["trees"] = trees
    pyramid["labels0"] = labels0
    pyramid["input_index0"] = np.asarray(input_index0, np.int64)
    return pyramid


def stack_pyramids(model: dict, scene: dict) -> dict:
    """Stack two pyramids (model rows first) into one batch for the backbone (torch tensors).

    Indices are offset so both clouds share one index space per level; each shadow index becomes
    the stacked count. Adds ``lengths`` (L, 2) int64 = [N_model_l, N_scene_l].
    """
    levels = len(model["points"])
    out = {"points": [], "neighbours": [], "subsampling": [], "upsampling": []}
    lengths = np.array([[len(model["points"][l]), len(scene["points"][l])] for l in range(levels)], np.int64)
    for level in range(levels):
        n_model, n_scene = lengths[level]
        out["points"].append(torch.from_numpy(np.concatenate([model["points"][level], scene["points"][level]])))
        model_nb = np.where(model["neighbours"][level] == n_model, n_model + n_scene, model["neighbours"][level])
        out["neighbours"].append(torch.from_numpy(np.concatenate([model_nb, scene["neighbours"][level] + n_model])))
        if level + 1 < levels:
            model_sub = np.where(model["subsampling"][level] == n_model, n_model + n_scene, model["subsampling"][level])
            out["subsampling"].append(torch.from_numpy(np.concatenate([model_sub,
                                                                        scene["subsampling"][level] + n_model])))
            up_offset = lengths[level + 1][0]
            out["upsampling"].append(torch.from_numpy(np.concatenate(
                [model["upsampling"][level], scene["upsampling"][level] + up_offset])))
    out["lengths"] = torch.from_numpy(lengths)
    return out


# ---------------------------------------------------------------------------------------------
# Modules
# ---------------------------------------------------------------------------------------------

def kernel_points(radius: float) -> torch.Tensor:
    """(15, 3) float32 rigid kernel: centre, 6 axis points and 8 cube diagonals at 2/3 radius.

    A fixed symmetric layout covers the ball evenly (like KPConv's optimised dispositions) and is
    identical on every machine, so no random kernel initialisation enters a checkpoint.
    """
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64) / math.sqrt(3)
    layout = np.concatenate([np.zeros((1, 3)), axes, corners]) * (2.0 / 3.0) * radius
    return torch.tensor(layout, dtype=torch.float32)


class KernelGeometry:
    """Kernel influences of one neighbourhood, computed per row chunk on demand.

    queries (M, 3), supports (N, 3), neighbours (M, K) int64 (shadow N), kernel (Kp, 3).
    ``influence(rows)`` is the (rows, K, Kp) linear influence max(0, 1 - |y - x_k| / sigma) of
    every neighbour y of the query x on every kernel point; ``counts`` (M,) float32 the number of
    real neighbours (>= 1). At inference the convolutions take influences chunk by chunk from
    here, so no whole-level (M, K, Kp) tensor is ever stored (hundreds of MB on a scan, every
    page of it a page fault on first touch, then a trip through main memory).
    """

    def __init__(self, queries: torch.Tensor, supports: torch.Tensor, neighbours: torch.Tensor,
                 kernel: torch.Tensor, sigma: float) -> None:
        self.queries, self.neighbours, self.sigma = queries, neighbours, sigma
        self.padded = torch.cat([supports, supports.new_full((1, 3), SHADOW_DISTANCE)])
        self.kernel_sq = kernel.square().sum(-1)                                     # (Kp,)
        self.twice_kernel_t = (2.0 * kernel).T.contiguous()                          # (3, Kp)
        self.counts = (neighbours < len(supports)).sum(dim=1).clamp_min(1).to(supports.dtype)

    def __len__(self) -> int:
        return len(self.neighbours)

    @torch.no_grad()
    def influence(self, rows: slice = slice(None), out: torch.Tensor | None = None) -> torch.Tensor:
        """(rows, K, Kp) influences; in-place steps, each the same floating-point operation as
        relu(1 - sqrt(clamp(|y - x|^2, 0)) / sigma) written out."""
        relative = self.padded[self.neighbours[rows]] - self.queries[rows, None, :]      # (c, K, 3)
        # |y - x|^2 = |y|^2 + |x|^2 - 2 y.x keeps the largest temporary at (c, K, Kp).
        squared = torch.add(relative.square().sum(-1, keepdim=True), self.kernel_sq, out=out)
        squared.sub_(relative @ self.twice_kernel_t).clamp_min_(0.0).sqrt_().div_(self.sigma)
        return squared.neg_().add_(1.0).relu_()                                      # 1 - d / sigma, floored at 0


def kernel_influence(queries: torch.Tensor, supports: torch.Tensor, neighbours: torch.Tensor,
                     kernel: torch.Tensor, sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Linear kernel influence of every neighbour on every kernel point (KernelGeometry, whole).

    queries (M, 3), supports (N, 3), neighbours (M, K) int64 (shadow N), kernel (Kp, 3).
    Returns influence (M, K, Kp) float32 and (M,) float32 number of real neighbours (>= 1).
    """
    geometry = KernelGeometry(queries, supports, neighbours, kernel, sigma)
    influence = supports.new_empty((len(neighbours), neighbours.shape[1], len(kernel)))
    for rows in _chunks(len(neighbours)):  # cache-sized steps
        geometry.influence(rows, out=influence[rows])
    return influence, geometry.counts


class KPConv(nn.Module):
    """Rigid kernel point convolution on precomputed influences."""

    def __init__(self, in_channels: int, out_channels: int, num_kernel_points: int = 15) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_kernel_points, in_channels, out_channels))
        nn.init.kaiming_uniform_(self.weight.view(num_kernel_points * in_channels, out_channels).T, a=math.sqrt(5))

    def forward(self, support_feats: torch.Tensor, neighbours: torch.Tensor,
                influence: "torch.Tensor | KernelGeometry", counts: torch.Tensor) -> torch.Tensor:
        """support_feats (N, C), neighbours (M, K), influence (M, K, Kp) (or, at inference, the
        KernelGeometry that computes it chunk by chunk), counts (M,) -> (M, C_out)."""
        padded = torch.cat([support_feats, support_feats.new_zeros((1, support_feats.shape[1]))])
        weight = self.weight.reshape(-1, self.weight.shape[-1])                     # (Kp * C, C_out)
        if torch.is_grad_enabled():
            gathered = torch.index_select(padded, 0, neighbours.reshape(-1)).view(*neighbours.shape, -1)  # (M, K, C)
            weighted = influence.transpose(1, 2) @ gathered                        # (M, Kp, C)
            out = weighted.reshape(len(weighted), -1) @ weight
            return out / counts[:, None]
        # Inference: the same per-row computation in cache-sized chunks (no (M, K, C) and
        # (M, Kp, C) whole-level temporaries).
        out = support_feats.new_empty((len(neighbours), weight.shape[1]))
        on_demand = isinstance(influence, KernelGeometry)
        for rows in _chunks(len(neighbours)):
            index = neighbours[rows]
            gathered = torch.index_select(padded, 0, index.reshape(-1)).view(*index.shape, -1)
            weights = influence.influence(rows) if on_demand else influence[rows]      # (c, K, Kp)
            weighted = weights.transpose(1, 2) @ gathered
            torch.mm(weighted.reshape(len(weighted), -1), weight, out=out[rows])
        return out.div_(counts[:, None])


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, channels), channels)


class _Norm(nn.Module):
    """GroupNorm of (N, C) point features, with one of two kinds of statistics.

    batch: the mean and variance of each group over all points of the batch (GeoTransformer's
        practice). A point's feature then depends on everything else in the scan: a cell cropped
        to its robots, or a scan with little clutter, gives every robot other features than the
        crops the network learnt on (docs/training/mrg_default/README.md, "Why fixed norm
        statistics").
    fixed (after ``use_fixed_statistics``): a per-group mean and variance held in buffers,
        measured over training samples by :class:`NormCalibration`, so a feature depends on the
        point's neighbourhood alone, at training and at inference.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = _group_norm(channels)
        self.fixed = False
        self.calibration: "NormCalibration | None" = None

    def use_fixed_statistics(self) -> None:
        self.fixed = True
        channels = self.norm.num_channels
        self.register_buffer("fixed_mean", torch.zeros(channels))
        self.register_buffer("fixed_var", torch.ones(channels))
        # False until a calibration has measured the statistics (a warm start from batch weights)
        self.register_buffer("calibrated", torch.zeros((), dtype=torch.bool))

    def batch_statistics(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(C,) mean and variance of each channel's group over the N points of ``x`` (no autograd)."""
        n, c = x.shape
        groups = self.norm.num_groups
        # Every channel has N values, so a group's mean is the mean of its channel means; the
        # variance is taken about it (two passes, no cancellation).
        mean = x.mean(dim=0).view(groups, -1).mean(dim=1).repeat_interleave(c // groups)     # (C,)
        var = (x - mean).square_().mean(dim=0).view(groups, -1).mean(dim=1).repeat_interleave(c // groups)
        return mean, var

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.calibration is not None:
            self.calibration.record(self, x)
        if self.fixed and bool(self.calibrated) and (self.calibration is None or self.calibration.through_fixed):
            mean, var = self.fixed_mean, self.fixed_var
        elif torch.is_grad_enabled() and self.calibration is None:
            return self.norm(x.T.unsqueeze(0)).squeeze(0).T
        else:
            # Inference: the same statistics on the (N, C) layout (GroupNorm on the transposed view
            # copies the tensor in and out).
            mean, var = self.batch_statistics(x)
        scale = self.norm.weight * torch.rsqrt(var + self.norm.eps)
        return torch.addcmul(self.norm.bias - mean * scale, x, scale)


class NormCalibration:
    """Measures the fixed statistics of a network's norms (``_Norm.use_fixed_statistics``).

    Within the context every fixed norm accumulates its input's group sums over the points of all
    batches run through the network (float64), and normalises as it does outside it: with its
    fixed statistics once calibrated (a recalibration sees the inputs the fixed network makes),
    with the batch's before (a network trained with batch statistics). On exit each norm holds the
    pooled mean and variance and is calibrated. Norms with batch statistics are left alone.
    """

    def __init__(self, module: nn.Module) -> None:
        self.norms = [m for m in module.modules() if isinstance(m, _Norm) and m.fixed]
        self.through_fixed = all(bool(norm.calibrated) for norm in self.norms)
        self.sums: dict[int, list] = {}

    def record(self, norm: _Norm, x: torch.Tensor) -> None:
        if not norm.fixed:
            return
        groups = norm.norm.num_groups
        values = x.detach().double().view(len(x), groups, -1)
        first, second, count = self.sums.setdefault(id(norm), [0.0, 0.0, 0])
        self.sums[id(norm)] = [first + values.sum(dim=(0, 2)), second + values.square().sum(dim=(0, 2)),
                               count + values.shape[0] * values.shape[2]]

    def __enter__(self) -> "NormCalibration":
        for norm in self.norms:
            norm.calibration = self
        return self

    def __exit__(self, *exc) -> None:
        for norm in self.norms:
            norm.calibration = None
        if exc[0] is not None:
            return
        for norm in self.norms:
            if id(norm) not in self.sums:
                raise ValueError("NormCalibration: no batch reached every norm; run the backbone inside the context")
            first, second, count = self.sums[id(norm)]
            mean = first / count
            var = (second / count - mean.square()).clamp_min(0.0)
            width = norm.norm.num_channels // norm.norm.num_groups
            norm.fixed_mean.copy_(mean.repeat_interleave(width).to(norm.fixed_mean.dtype))
            norm.fixed_var.copy_(var.repeat_interleave(width).to(norm.fixed_var.dtype))
            norm.calibrated.fill_(True)


class UnaryBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, activation: bool = True) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels)
        self.norm = _Norm(out_channels)
        self.activation = nn.LeakyReLU(0.1) if activation else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activation(self.norm(self.linear(x)))


class ConvBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = KPConv(in_channels, out_channels)
        self.norm = _Norm(out_channels)
        self.activation = nn.LeakyReLU(0.1)

    def forward(self, feats, neighbours, influence, counts):
        return self.activation(self.norm(self.conv(feats, neighbours, influence, counts)))


class ResidualBlock(nn.Module):
    """Bottleneck KPConv residual block; ``strided`` max-pools the shortcut onto the coarser level."""

    def __init__(self, in_channels: int, out_channels: int, strided: bool = False) -> None:
        super().__init__()
        middle = max(out_channels // 4, 1)
        self.strided = strided
        self.reduce = UnaryBlock(in_channels, middle) if in_channels != middle else nn.Identity()
        self.conv = ConvBlock(middle, middle)
        self.expand = UnaryBlock(middle, out_channels, activation=False)
        self.shortcut = UnaryBlock(in_channels, out_channels, activation=False) if in_channels != out_channels \
            else nn.Identity()
        self.activation = nn.LeakyReLU(0.1)

    def forward(self, feats, neighbours, influence, counts):
        x = self.expand(self.conv(self.reduce(feats), neighbours, influence, counts))
        shortcut = feats
        if self.strided:
            padded = torch.cat([feats, feats.new_full((1, feats.shape[1]), -1e9)])
            if torch.is_grad_enabled():
                gathered = torch.index_select(padded, 0, neighbours.reshape(-1)).view(*neighbours.shape, -1)
                shortcut = gathered.max(dim=1).values
            else:  # the max-pool in cache-sized chunks
                shortcut = feats.new_empty((len(neighbours), feats.shape[1]))
                for rows in _chunks(len(neighbours)):
                    index = neighbours[rows]
                    torch.amax(torch.index_select(padded, 0, index.reshape(-1)).view(*index.shape, -1), dim=1,
                               out=shortcut[rows])
        return self.activation(x + self.shortcut(shortcut))


class KPConvFPN(nn.Module):
    """Encoder (num_levels, channels init_dim * 2**l) and a nearest-upsampling decoder.

    Outputs the decoder features at ``coarse_level`` (superpoints, 2 * channels of that level, or
    the encoder's last width when it is the coarsest) and at level 0 (dense points, 2 * init_dim).
    """

    def __init__(self, num_levels: int, coarse_level: int, init_dim: int, voxel_size: float,
                 radius_factor: float, sigma_factor: float) -> None:
        super().__init__()
        self.num_levels = num_levels
        self.coarse_level = coarse_level
        self.radii = [radius_factor * voxel_size * 2**l for l in range(num_levels)]
        self.sigmas = [sigma_factor * voxel_size * 2**l for l in range(num_levels)]
        for level, radius in enumerate(self.radii):
            self.register_buffer(f"kernel_{level}", kernel_points(radius), persistent=False)
        widths = [init_dim * 2**l for l in range(num_levels)]
        self.stem = ConvBlock(1, widths[0])
        self.encoders = nn.ModuleList()
        for level in range(num_levels):
            blocks = nn.ModuleList()
            if level == 0:
                blocks.append(ResidualBlock(widths[0], widths[0]))
            else:
                blocks.append(ResidualBlock(widths[level - 1], widths[level - 1], strided=True))
                blocks.append(ResidualBlock(widths[level - 1], widths[level]))
            self.encoders.append(blocks)
        # decoder[l] fuses the upsampled level l+1 with the encoder skip of level l
        self.decoders = nn.ModuleDict()
        above = widths[-1]
        for level in range(num_levels - 2, -1, -1):
            out = 2 * widths[level]
            self.decoders[str(level)] = UnaryBlock(above + widths[level], out)
            above = out
        self.coarse_dim = widths[-1] if coarse_level == num_levels - 1 else 2 * widths[coarse_level]
        self.fine_dim = 2 * widths[0]

    def use_fixed_statistics(self) -> None:
        """Every norm of the pyramid with fixed statistics (``_Norm``), to calibrate before use."""
        for module in self.modules():
            if isinstance(module, _Norm):
                module.use_fixed_statistics()

    def forward(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """batch: stacked pyramid (``stack_pyramids``). Returns coarse (N_c, coarse_dim) and fine (N_0, fine_dim)."""
        points, neighbours, subsampling = batch["points"], batch["neighbours"], batch["subsampling"]
        kernels = [getattr(self, f"kernel_{l}") for l in range(self.num_levels)]
        if torch.is_grad_enabled():
            with torch.no_grad():  # geometry only: influences need no gradient and are shared by all convs of a level
                same = [kernel_influence(points[l], points[l], neighbours[l], kernels[l], self.sigmas[l])
                        for l in range(self.num_levels)]
                down = [kernel_influence(points[l + 1], points[l], subsampling[l], kernels[l], self.sigmas[l])
                        for l in range(self.num_levels - 1)]
            feats = torch.ones((len(points[0]), 1), dtype=points[0].dtype)
            feats = self.stem(feats, neighbours[0], *same[0])
        else:
            # Inference: every conv computes its influences chunk by chunk (KernelGeometry).
            same = [(geometry, geometry.counts) for geometry in
                    (KernelGeometry(points[l], points[l], neighbours[l], kernels[l], self.sigmas[l])
                     for l in range(self.num_levels))]
            down = [(geometry, geometry.counts) for geometry in
                    (KernelGeometry(points[l + 1], points[l], subsampling[l], kernels[l], self.sigmas[l])
                     for l in range(self.num_levels - 1))]
            # The stem convolves constant ones: its kernel responses are the influences summed over
            # the neighbours (the shadow neighbour has zero influence and a zero feature).
            geometry, counts = same[0]
            summed = points[0].new_empty((len(geometry), len(kernels[0])))
            for rows in _chunks(len(geometry)):
                torch.sum(geometry.influence(rows), dim=1, out=summed[rows])
            conv = self.stem.conv
            responses = summed @ conv.weight.reshape(-1, conv.weight.shape[-1])      # (N_0, C_0)
            feats = self.stem.activation(self.stem.norm(responses / counts[:, None]))
        skips = []
        for level, blocks in enumerate(self.encoders):
            for index, block in enumerate(blocks):
                if block.strided:
                    feats = block(feats, subsampling[level - 1], *down[level - 1])
                else:
                    feats = block(feats, neighbours[level], *same[level])
            skips.append(feats)
        decoded = {self.num_levels - 1: feats}
        for level in range(self.num_levels - 2, -1, -1):
            decoder, upsampling = self.decoders[str(level)], batch["upsampling"][level]
            if torch.is_grad_enabled():
                up = torch.index_select(feats, 0, upsampling)
                feats = decoder(torch.cat([up, skips[level]], dim=1))
            else:
                # Linear(cat(up, skip)) = (W_up feats)[upsampling] + W_skip skip + b: the upsampled
                # half is projected on the coarser level's (fewer) rows, and no concatenation.
                weight, width = decoder.linear.weight, feats.shape[1]
                up = torch.index_select(F.linear(feats, weight[:, :width], decoder.linear.bias), 0, upsampling)
                feats = decoder.activation(decoder.norm(torch.addmm(up, skips[level], weight[:, width:].T)))
            decoded[level] = feats
        return decoded[self.coarse_level], decoded[0]
