"""Fine matching (paper Section 3.3, Eq. 11 + optimal transport) and per-candidate pose estimation.

Candidate instance point sets (Eq. 11): for a superpoint correspondence (p_a, q_b) (p_a of the
model, q_b of the scene), the model set is the union of the patches of the first ``expand_k``
neighbours of p_a (the model is one instance), the scene set the union of the patches of those of
the first ``expand_k`` neighbours of q_b that the neighbour mask M^Q keeps (same instance as q_b). Patches come from the
point-to-node partition, so the dense points of a kept patch share its superpoint's instance.
With expand_k = 1 this is GeoTransformer's plain patch pair.

Each candidate pair goes through a log-domain Sinkhorn with a learnable slack row and column
(SuperGlue), dense correspondences are the mutual best entries, and a weighted SVD per
candidate gives a pose, refined on the correspondences of all candidates that agree with it
(GeoTransformer's local-to-global registration).
"""

from __future__ import annotations

import math

import torch
from torch import nn

NEG = -1e9


def candidate_sets(coarse: torch.Tensor, cloud: dict, expand_k: int, max_points: int,
                   keep: torch.Tensor | None = None) -> torch.Tensor:
    """Dense point indices of the candidate sets around superpoints ``coarse`` (C,).

    cloud: a side of the batch (knn (N_c, k), patches (N_c, K_p) with shadow N_0).
    keep (N_c, k) bool or None: which neighbours the mask keeps (None keeps all).
    Returns (C, max_points) int64 indices into the cloud's fine points, real entries first (nearest
    neighbours' patches first), padded with the shadow N_0.
    """
    knn, patches = cloud["knn"], cloud["patches"]
    shadow = len(cloud["fine_points"])
    e = min(expand_k, knn.shape[1])
    neighbours = knn[coarse, :e]                                                      # (C, e)
    index = patches[neighbours]                                                       # (C, e, K_p)
    if keep is not None:
        kept = keep[coarse, :e].clone()
        kept[:, 0] = True  # the superpoint's own patch always belongs to its candidate
        index = torch.where(kept[..., None], index, torch.full_like(index, shadow))
    index = index.reshape(len(coarse), -1)
    invalid = (index >= shadow).to(torch.int8)
    order = torch.sort(invalid, dim=1, stable=True).indices                          # real entries first
    index = torch.gather(index, 1, order)[:, :max_points]
    if index.shape[1] < max_points:
        index = torch.cat([index, index.new_full((len(coarse), max_points - index.shape[1]), shadow)], dim=1)
    return index


def gather_padded(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (N, C) gathered at index (...,) with the shadow N -> zeros: (..., C)."""
    padded = torch.cat([values, values.new_zeros((1,) + values.shape[1:])])
    return torch.index_select(padded, 0, index.reshape(-1)).view(*index.shape, *values.shape[1:])


def _logsumexp(x: torch.Tensor, dim: int) -> torch.Tensor:
    """logsumexp with a detached max: mathematically exact, ~4x faster than torch.logsumexp on CPU
    (no inf handling; the inputs here are finite by construction)."""
    peak = x.detach().amax(dim, keepdim=True)
    return (x - peak).exp().sum(dim).log() + peak.squeeze(dim)


def log_optimal_transport(scores: torch.Tensor, slack: torch.Tensor, iterations: int,
                          row_valid: torch.Tensor, col_valid: torch.Tensor) -> torch.Tensor:
    """Log-domain Sinkhorn with a slack row and column (SuperGlue's dustbins).

    scores (B, n, m); slack scalar tensor (the dustbin score); row_valid (B, n), col_valid (B, m).
    Marginals: 1 for every valid row/column, m_valid for the slack row, n_valid for the slack
    column, 0 for padding. Returns (B, n + 1, m + 1) log assignment: after convergence the real
    valid rows and columns each sum to 1; padded rows/columns are ~NEG.
    """
    b, n, m = scores.shape
    couplings = torch.cat([
        torch.cat([scores, slack.expand(b, n, 1)], dim=2),
        slack.expand(b, 1, m + 1),
    ], dim=1)
    valid = torch.cat([row_valid, row_valid.new_ones((b, 1))], 1)[:, :, None] \
        & torch.cat([col_valid, col_valid.new_ones((b, 1))], 1)[:, None, :]
    couplings = torch.where(valid, couplings, couplings.new_full((), NEG))
    n_valid = row_valid.sum(1).clamp_min(1).to(scores.dtype)
    m_valid = col_valid.sum(1).clamp_min(1).to(scores.dtype)
    norm = -torch.log(n_valid + m_valid)                                                 # (B,)
    zero, neg = scores.new_zeros(()), scores.new_full((), NEG)
    log_mu = torch.cat([torch.where(row_valid, zero, neg), torch.log(m_valid)[:, None]], 1) + norm[:, None]
    log_nu = torch.cat([torch.where(col_valid, zero, neg), torch.log(n_valid)[:, None]], 1) + norm[:, None]
    scaled = None if torch.is_grad_enabled() else _sinkhorn_scaling(couplings, log_mu, log_nu, iterations)
    if scaled is None:
        u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
        for _ in range(iterations):
            u = log_mu - _logsumexp(couplings + v[:, None, :], dim=2)
            v = log_nu - _logsumexp(couplings + u[:, :, None], dim=1)
    else:
        u, v = scaled
    return couplings + u[:, :, None] + v[:, None, :] - norm[:, None, None]


# Below this, a row or column sum of the scaling iteration has left float32's normal range (or is
# about to): its log would lose precision or be -inf, so the log-domain iteration takes over.
_SCALING_FLOOR = 1e-30


def _sinkhorn_scaling(couplings: torch.Tensor, log_mu: torch.Tensor, log_nu: torch.Tensor,
                      iterations: int) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The log-domain Sinkhorn updates of ``log_optimal_transport`` as batched matrix-vector
    products (inference). couplings (B, n', m'), log_mu (B, n'), log_nu (B, m') -> u, v or None.

    logsumexp_j(C_ij + v_j) = a_i + b + log(sum_j exp(C_ij - a_i) exp(v_j - b)) with a_i the
    row's largest coupling (fixed, so exp(C - a) is computed once) and b = max_j v_j per
    iteration: both factors are <= 1 and the sum holds at least one term exp(v_j* - b) of the
    row's best column, so the identity is exact in real arithmetic; each iteration then costs
    two (B, n', m') bmv instead of the add/max/sub/exp/sum passes of the log-domain form.
    Returns None when a sum gets so small that float32 would lose it (couplings or potentials
    spread by more than ~70 nats); the caller then runs the log-domain iteration.
    """
    row_peak = couplings.amax(dim=2)                                                   # (B, n')
    col_peak = couplings.amax(dim=1)                                                   # (B, m')
    rows = (couplings - row_peak[:, :, None]).exp()                                    # (B, n', m')
    cols = (couplings - col_peak[:, None, :]).exp().transpose(1, 2).contiguous()       # (B, m', n')
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    smallest = couplings.new_ones(())
    for _ in range(iterations):
        v_peak = v.amax(dim=1, keepdim=True)
        row_sums = torch.bmm(rows, (v - v_peak).exp_().unsqueeze(2)).squeeze(2)
        u = log_mu - (row_sums.log() + row_peak + v_peak)
        u_peak = u.amax(dim=1, keepdim=True)
        col_sums = torch.bmm(cols, (u - u_peak).exp_().unsqueeze(2)).squeeze(2)
        v = log_nu - (col_sums.log() + col_peak + u_peak)
        smallest = torch.minimum(smallest, torch.minimum(row_sums.amin(), col_sums.amin()))
    if not bool(smallest >= _SCALING_FLOOR) or not (bool(torch.isfinite(u).all()) and bool(torch.isfinite(v).all())):
        return None
    return u, v


class OptimalTransportMatching(nn.Module):
    """Scores <f_x, f_y> / sqrt(c) of the candidate points -> log assignment with slack."""

    def __init__(self) -> None:
        super().__init__()
        self.slack = nn.Parameter(torch.tensor(1.0))

    def forward(self, model_feats: torch.Tensor, scene_feats: torch.Tensor, row_valid: torch.Tensor,
                col_valid: torch.Tensor, iterations: int) -> torch.Tensor:
        """feats (B, n, c) model, (B, m, c) scene; valid (B, n), (B, m) -> (B, n + 1, m + 1) log assignment."""
        scores = model_feats @ scene_feats.transpose(1, 2) / math.sqrt(model_feats.shape[-1])
        return log_optimal_transport(scores, self.slack, iterations, row_valid, col_valid)


def mutual_correspondences(log_assignment: torch.Tensor, row_valid: torch.Tensor, col_valid: torch.Tensor,
                           threshold: float):
    """Mutual best real entries of (B, n + 1, m + 1) above ``threshold`` probability.

    Returns scene column (B, n) int64 per model row, and (B, n) float weight (0 = no match).
    """
    probability = log_assignment[:, :-1, :-1].exp()
    probability = probability * row_valid[:, :, None] * col_valid[:, None, :]
    row_best, column = probability.max(dim=2)                                            # (B, n)
    col_best = probability.max(dim=1).values                                             # (B, m)
    mutual = row_best >= torch.gather(col_best, 1, column)
    weight = torch.where(mutual & (row_best > threshold) & row_valid, row_best, torch.zeros_like(row_best))
    return column, weight


def weighted_svd(model: torch.Tensor, scene: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Batched weighted Kabsch: (B, n, 3) model, (B, n, 3) scene points, (B, n) weights -> (B, 4, 4)
    rigid transforms taking model onto scene (reflections corrected). All-zero weights give identity."""
    weight = weight.to(model.dtype)
    total = weight.sum(1, keepdim=True)
    w = weight / total.clamp_min(1e-12)
    model_centre = (w[..., None] * model).sum(1)
    scene_centre = (w[..., None] * scene).sum(1)
    covariance = ((model - model_centre[:, None]) * w[..., None]).transpose(1, 2) @ (scene - scene_centre[:, None])
    u, _, vt = torch.linalg.svd(covariance)
    sign = torch.sign(torch.det(vt.transpose(1, 2) @ u.transpose(1, 2)))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    correction = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], -1))
    rotation = vt.transpose(1, 2) @ correction @ u.transpose(1, 2)
    translation = scene_centre - (rotation @ model_centre[..., None]).squeeze(-1)
    out = torch.eye(4, dtype=model.dtype, device=model.device).repeat(len(model), 1, 1)
    degenerate = total.squeeze(1) <= 0
    out[:, :3, :3] = torch.where(degenerate[:, None, None], out[:, :3, :3], rotation)
    out[:, :3, 3] = torch.where(degenerate[:, None], out[:, :3, 3], translation)
    return out


def apply_transform(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) transforms applied to (B, n, 3) or (n, 3) points -> (B, n, 3)."""
    return points @ transform[:, :3, :3].transpose(1, 2) + transform[:, None, :3, 3]


def estimate_poses(model_points: torch.Tensor, scene_points: torch.Tensor, weight: torch.Tensor,
                   inlier_threshold: float, refine_iterations: int, min_correspondences: int) -> dict:
    """One pose per candidate from its dense correspondences, then local-to-global refinement.

    model_points, scene_points (B, n, 3): corresponding points per candidate (weight 0 = none).
    Returns transforms (H, 4, 4), scores (H,) (sum of confidences of the correspondences of all
    candidates within inlier_threshold), inlier_counts (H,), candidate (H,) index of the
    candidate it came from; candidates with fewer than min_correspondences correspondences are dropped.
    """
    count = (weight > 0).sum(1)
    usable = count >= min_correspondences
    transforms = weighted_svd(model_points[usable], scene_points[usable], weight[usable])
    real = weight > 0
    all_model, all_scene, all_w = model_points[real], scene_points[real], weight[real]  # (C, 3), (C,)
    inliers = torch.zeros((len(transforms), len(all_w)), dtype=torch.bool, device=weight.device)
    for step in range(refine_iterations + 1):
        if len(transforms) == 0 or len(all_w) == 0:
            break
        residual = (apply_transform(transforms, all_model) - all_scene).norm(dim=-1)     # (H, C)
        inliers = residual < inlier_threshold
        if step == refine_iterations:
            break
        enough = inliers.sum(1) >= min_correspondences
        refit = weighted_svd(all_model.expand(len(transforms), -1, -1), all_scene.expand(len(transforms), -1, -1),
                             all_w * inliers)
        transforms = torch.where(enough[:, None, None], refit, transforms)
    scores = (inliers * all_w).sum(1)
    return {"transforms": transforms, "scores": scores, "inlier_counts": inliers.sum(1),
            "candidate": usable.nonzero().squeeze(1)}


class FineMatching(nn.Module):
    """Candidate sets -> optimal transport -> (inference) dense correspondences and hypotheses."""

    def __init__(self, cfg) -> None:
        super().__init__()
        self.cfg = cfg
        self.transport = OptimalTransportMatching()

    def match(self, model_index_coarse: torch.Tensor, scene_index_coarse: torch.Tensor,
              model_feats_fine: torch.Tensor, scene_feats_fine: torch.Tensor, model: dict, scene: dict,
              scene_keep: torch.Tensor | None, cfg=None) -> dict:
        """Candidate sets of the superpoint correspondences (C,) model, (C,) scene and their log
        assignments.

        model_feats_fine (N_0^model, c), scene_feats_fine (N_0^scene, c) dense features; scene_keep
        (N_c^scene, k) bool the scene neighbours the mask keeps, or None. Returns model_index_fine
        (C, n), scene_index_fine (C, m) (shadow-padded), row_valid, col_valid and log_assignment
        (C, n + 1, m + 1).
        """
        cfg = cfg or self.cfg
        model_index = candidate_sets(model_index_coarse, model, cfg.expand_k, cfg.max_candidate_points, None)
        scene_index = candidate_sets(scene_index_coarse, scene, cfg.expand_k, cfg.max_candidate_points, scene_keep)
        row_valid = model_index < len(model["fine_points"])
        col_valid = scene_index < len(scene["fine_points"])
        log_assignment = self.transport(gather_padded(model_feats_fine, model_index),
                                        gather_padded(scene_feats_fine, scene_index),
                                        row_valid, col_valid, cfg.sinkhorn_iterations)
        return {"model_index_fine": model_index, "scene_index_fine": scene_index, "row_valid": row_valid,
                "col_valid": col_valid, "log_assignment": log_assignment}

    def hypotheses(self, matched: dict, model: dict, scene: dict, cfg=None) -> dict:
        """Dense correspondences and one pose per candidate (inference).

        Returns transforms (H, 4, 4) (model -> scene, the batch's local frames), scores (H,),
        inlier_counts (H,), and correspondences: model (C,), scene (C,) fine point indices, score (C,)
        (union over candidates, duplicates merged with their best confidence).
        """
        cfg = cfg or self.cfg
        column, weight = mutual_correspondences(matched["log_assignment"], matched["row_valid"], matched["col_valid"],
                                                cfg.correspondence_threshold)
        model_fine = matched["model_index_fine"]                                          # (B, n)
        scene_fine = torch.gather(matched["scene_index_fine"], 1, column)                 # (B, n)
        model_xyz = gather_padded(model["fine_points"], model_fine)
        scene_xyz = gather_padded(scene["fine_points"], scene_fine)
        poses = estimate_poses(model_xyz, scene_xyz, weight, cfg.inlier_threshold, cfg.refine_iterations,
                               cfg.min_correspondences)
        real = weight > 0
        pair_model, pair_scene, pair_w = model_fine[real], scene_fine[real], weight[real]
        key = pair_model * (len(scene["fine_points"]) + 1) + pair_scene
        unique, inverse = torch.unique(key, return_inverse=True)
        best = torch.zeros(len(unique), dtype=pair_w.dtype, device=pair_w.device).scatter_reduce(
            0, inverse, pair_w, reduce="amax", include_self=False)
        poses["correspondences"] = {
            "model": unique // (len(scene["fine_points"]) + 1), "scene": unique % (len(scene["fine_points"]) + 1),
            "score": best,
        }
        return poses
