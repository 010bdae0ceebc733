"""Instance hypothesis generation (paper Section 3.3, Algorithm 1); the paper's P is the model, Q the scene.

1. E = Euclidean distance between the fused features V^P, V^Q; S = exp(-E).
2. Seeds: the top-N_l entries of S.
3. Region growing over the neighbour mask M^Q from the scene superpoints of the seeds: a
   superpoint d joins L_Q when sum(M^Q[d]) == K (all its k neighbours predicted "same instance";
   ``grow_fraction`` < 1 relaxes this to a fraction), and then all its neighbours are visited.
   Implemented as iterated boolean frontier propagation on the k-NN graph (one vectorised step
   per graph hop) instead of the algorithm's explicit stack: both compute the set of passing
   superpoints reachable from a passing seed through passing superpoints.
4. L_Q <- Unique(L_Q); L_P[j] = the model superpoint with the best score for L_Q[j] (the
   algorithm's "argmin" is over the distance E, i.e. the argmax of S).
5. len(L_Q) < N_l: return the top-N_l seeds; otherwise farthest point sampling of N_l entries
   of (L_P, L_Q) over the scene superpoint positions.
"""

from __future__ import annotations

import torch


def matching_scores(model_feats: torch.Tensor, scene_feats: torch.Tensor) -> torch.Tensor:
    """S = exp(-||v_p - v_q||): (N_model, d), (N_scene, d) -> (N_model, N_scene)."""
    return torch.exp(-torch.cdist(model_feats, scene_feats))


def top_k_correspondences(scores: torch.Tensor, count: int):
    """The ``count`` best entries of (N_model, N_scene) ``scores`` -> (C,) model, (C,) scene, (C,) score."""
    count = min(count, scores.numel())
    values, flat = torch.topk(scores.flatten(), count)
    return flat // scores.shape[1], flat % scores.shape[1], values


def grow_regions(seeds: torch.Tensor, knn: torch.Tensor, mask: torch.Tensor, grow_fraction: float = 1.0):
    """Region growing of Algorithm 1 over the neighbour mask.

    seeds (S,) int64 scene superpoints; knn (N, k) int64; mask (N, k) bool, True = same instance.
    A superpoint passes when at least ceil(grow_fraction * k) of its mask entries are True (k of k
    for grow_fraction = 1, Algorithm 1). Growth goes from a passing superpoint to every neighbour
    its mask keeps (for grow_fraction = 1 that is every neighbour, as in the algorithm).
    Returns (N,) bool: the superpoints in L_Q.
    """
    n, k = knn.shape
    needed = min(k, int(torch.ceil(torch.tensor(grow_fraction * k - 1e-9)).item()))
    passing = mask.sum(dim=1) >= needed
    reached = torch.zeros(n, dtype=torch.bool, device=knn.device)
    reached[seeds] = True
    reached &= passing
    frontier = reached.clone()
    while bool(frontier.any()):
        rows = frontier.nonzero().squeeze(1)
        candidates = knn[rows][mask[rows]]
        new = torch.zeros_like(reached)
        new[candidates] = True
        new &= passing & ~reached
        reached |= new
        frontier = new
    return reached


def farthest_point_sampling(points: torch.Tensor, count: int, start: int = 0) -> torch.Tensor:
    """(count,) int64 indices of ``points`` (N, 3) chosen greedily farthest from those chosen so far,
    beginning at ``start``; deterministic."""
    count = min(count, len(points))
    chosen = torch.empty(count, dtype=torch.long, device=points.device)
    distance = torch.full((len(points),), float("inf"), device=points.device)
    current = start
    for step in range(count):
        chosen[step] = current
        distance = torch.minimum(distance, (points - points[current]).square().sum(-1))
        current = int(torch.argmax(distance))
    return chosen


def generate_hypotheses(model_feats: torch.Tensor, scene_feats: torch.Tensor, scene_points: torch.Tensor,
                        scene_knn: torch.Tensor, scene_mask: torch.Tensor | None, num_correspondences: int,
                        use_ihg: bool = True, grow_fraction: float = 1.0) -> dict:
    """Algorithm 1. model_feats (N_model, d), scene_feats (N_scene, d); the scene superpoints'
    scene_points (N_scene, 3), scene_knn (N_scene, k) and scene_mask (N_scene, k) bool.

    Returns model (C,), scene (C,) int64 superpoint correspondences, score (C,) float, grown (bool:
    the region-growing branch was taken). Without a mask or with ``use_ihg`` False: plain top-N_l.
    """
    scores = matching_scores(model_feats, scene_feats)
    model, scene, score = top_k_correspondences(scores, num_correspondences)
    plain = {"model": model, "scene": scene, "score": score, "grown": False}
    if not use_ihg or scene_mask is None:
        return plain
    region = grow_regions(scene, scene_knn, scene_mask, grow_fraction)
    members = region.nonzero().squeeze(1)                                  # Unique(L_Q), sorted
    if len(members) < num_correspondences:
        return plain
    best_score, best_model = scores[:, members].max(dim=0)
    start = int(torch.argmax(best_score))
    picked = farthest_point_sampling(scene_points[members], num_correspondences, start)
    return {"model": best_model[picked], "scene": members[picked], "score": best_score[picked], "grown": True}
