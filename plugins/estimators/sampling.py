"""Batched minimal-sample hypothesis generation and scoring, shared by the learning-free estimators.

Correspondences are given as two aligned arrays ``model_corr`` (C, 3) and ``scene_corr`` (C, 3)
float64 (model and scene positions of each correspondence, in the clouds' local frames). Hypotheses are
(H, 4, 4) float64 local transforms with ``scene_corr ~ R @ model_corr + t``.

With several instances and clutter, a correspondence drawn uniformly from the whole scene shares
an instance with another one only rarely, so minimal samples are drawn *locally*: the 2nd and 3rd
correspondence come from the scene-space neighbourhood of the 1st (within about the model size).
Samples whose three pairwise distances disagree between model and scene are rejected before any
alignment is computed (a rigid motion preserves distances).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.geometry import kabsch

# Residual arrays are computed for this many (hypothesis x correspondence) pairs at a time:
# ~100 MB of float64 temporaries, whatever the number of hypotheses.
CHUNK_PAIRS = 4_000_000


def local_triplets(
    rng: np.random.Generator,
    scene_corr: np.ndarray,
    count: int,
    radius: float,
    tree: cKDTree | None = None,
    anchor_weights: np.ndarray | None = None,
    model_corr: np.ndarray | None = None,
    tolerance: float | None = None,
    min_edge: float = 0.0,
    chunk: int = 512,
) -> np.ndarray:
    """(S, 3) int64 correspondence indices: an anchor and two partners within ``radius`` of it in scene space.

    With ``model_corr`` and ``tolerance`` given, partners are drawn only among the anchor's
    *compatible* neighbours (|p_a - p_b| within ``tolerance`` of |q_a - q_b|, |q_a - q_b| >=
    ``min_edge``): an inlier anchor's compatible set is dominated by its instance's inliers, so
    the all-inlier rate of a sample rises from (inlier fraction)^2 to a sizeable fraction.

    S <= count: anchors with fewer than two usable partners are dropped, as are samples that
    repeat an index. ``anchor_weights`` (C,) non-negative or None (uniform) biases the anchors.
    Ball queries run once per distinct anchor, ``chunk`` anchors at a time (bounded memory).
    """
    total = len(scene_corr)
    if total < 3 or count <= 0:
        return np.zeros((0, 3), np.int64)
    tree = cKDTree(scene_corr) if tree is None else tree
    p = None
    if anchor_weights is not None:
        w = np.asarray(anchor_weights, np.float64)
        p = w / w.sum() if w.sum() > 0 else None
    anchors = rng.choice(total, size=count, p=p)
    unique, inverse = np.unique(anchors, return_inverse=True)
    flats, lengths = [], np.zeros(len(unique), np.int64)
    for start in range(0, len(unique), chunk):
        block = unique[start:start + chunk]
        balls = tree.query_ball_point(scene_corr[block], r=radius, return_sorted=True)
        sizes = np.fromiter(map(len, balls), dtype=np.int64, count=len(block))
        flat = np.concatenate(balls).astype(np.int64) if sizes.sum() else np.zeros(0, np.int64)
        owner = np.repeat(block, sizes)
        keep = flat != owner
        if model_corr is not None and tolerance is not None:
            edge_q = np.linalg.norm(scene_corr[flat] - scene_corr[owner], axis=1)
            edge_p = np.linalg.norm(model_corr[flat] - model_corr[owner], axis=1)
            keep &= (np.abs(edge_p - edge_q) <= tolerance) & (edge_q >= min_edge)
        flats.append(flat[keep])
        lengths[start:start + len(block)] = np.bincount(np.repeat(np.arange(len(block)), sizes)[keep], minlength=len(block))
    flat = np.concatenate(flats) if flats else np.zeros(0, np.int64)
    offsets = np.r_[0, np.cumsum(lengths)[:-1]]
    sample_length, sample_offset = lengths[inverse], offsets[inverse]
    usable = sample_length >= 2
    anchors, sample_length, sample_offset = anchors[usable], sample_length[usable], sample_offset[usable]
    picks = sample_offset[:, None] + np.floor(rng.random((len(anchors), 2)) * sample_length[:, None]).astype(np.int64)
    triplets = np.concatenate([anchors[:, None], flat[picks]], axis=1)
    return triplets[triplets[:, 1] != triplets[:, 2]]


def consistent_triplets(
    triplets: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray, tolerance: float, min_edge: float
) -> np.ndarray:
    """(S,) bool: all three edge lengths agree within ``tolerance`` metres and are >= ``min_edge``.

    Short edges make the rotation ill-conditioned (noise of a voxel over a short lever arm).
    """
    p, q = model_corr[triplets], scene_corr[triplets]
    edges_p = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2)
    edges_q = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2)
    return (np.abs(edges_p - edges_q) <= tolerance).all(axis=1) & (edges_q >= min_edge).all(axis=1)


def hypotheses_from_triplets(triplets: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray) -> np.ndarray:
    """(S, 4, 4) rigid transforms, one batched Kabsch per triplet."""
    if len(triplets) == 0:
        return np.zeros((0, 4, 4))
    return kabsch(model_corr[triplets], scene_corr[triplets])


def generate_hypotheses(
    rng: np.random.Generator,
    model_corr: np.ndarray,
    scene_corr: np.ndarray,
    count: int,
    radius: float,
    tolerance: float,
    min_edge: float,
    tree: cKDTree | None = None,
    anchor_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` local, compatibility-guided triplets, keep the edge-consistent ones, align each.

    Returns (transforms (H, 4, 4), triplets (H, 3) int64).
    """
    triplets = local_triplets(rng, scene_corr, count, radius, tree, anchor_weights, model_corr, tolerance, min_edge)
    triplets = triplets[consistent_triplets(triplets, model_corr, scene_corr, tolerance, min_edge)]
    return hypotheses_from_triplets(triplets, model_corr, scene_corr), triplets


def residuals_squared(transforms: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray) -> np.ndarray:
    """(H, C) squared distances |R_h p_c + t_h - q_c|^2 (metres^2). Use on small H x C only."""
    moved = np.einsum("hij,cj->hci", transforms[:, :3, :3], model_corr) + transforms[:, None, :3, 3]
    return ((moved - scene_corr[None]) ** 2).sum(axis=2)


def score_hypotheses(
    transforms: np.ndarray,
    model_corr: np.ndarray,
    scene_corr: np.ndarray,
    threshold: float,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """(H,) float64 support: number (or ``weights`` (C,) sum) of correspondences within ``threshold``.

    |R p + t - q|^2 = |p|^2 + |q|^2 + |t|^2 - 2 t.q + 2 (R^T t).p - 2 vec(R).vec(p q^T): three
    matrix products over (H, 9) x (9, C) instead of an (H, C, 3) temporary, ~20x faster. Points
    are centred first so that the expansion does not cancel catastrophically far from the origin.
    Memory stays bounded by evaluating CHUNK_PAIRS hypothesis-correspondence pairs at a time.
    """
    count = len(transforms)
    support = np.zeros(count)
    if count == 0 or len(model_corr) == 0:
        return support
    model_centre, scene_centre = model_corr.mean(axis=0), scene_corr.mean(axis=0)
    p, q = model_corr - model_centre, scene_corr - scene_centre
    rotation = transforms[:, :3, :3]
    # Translation of each hypothesis between the centred frames.
    t = np.einsum("hij,j->hi", rotation, model_centre) + transforms[:, :3, 3] - scene_centre
    outer = (p[:, None, :] * q[:, :, None]).reshape(len(p), 9)  # [c, 3 j + i] = q_j p_i
    constant = (p * p).sum(axis=1) + (q * q).sum(axis=1)
    rt = np.einsum("hji,hj->hi", rotation, t)
    rotation_flat = rotation.reshape(count, 9)  # [h, 3 j + i] = R_ji
    step = max(1, CHUNK_PAIRS // len(model_corr))
    limit = threshold * threshold
    for start in range(0, count, step):
        block = slice(start, start + step)
        squared = (constant[None] + (t[block] * t[block]).sum(axis=1)[:, None] - 2.0 * t[block] @ q.T
                   + 2.0 * rt[block] @ p.T - 2.0 * rotation_flat[block] @ outer.T)
        inside = squared <= limit
        support[block] = inside.sum(axis=1) if weights is None else inside @ weights
    return support


def inlier_mask(transform: np.ndarray, model_corr: np.ndarray, scene_corr: np.ndarray, threshold: float) -> np.ndarray:
    """(C,) bool correspondences within ``threshold`` of one (4, 4) transform."""
    return residuals_squared(transform[None], model_corr, scene_corr)[0] <= threshold * threshold


def refine_on_inliers(
    transform: np.ndarray,
    model_corr: np.ndarray,
    scene_corr: np.ndarray,
    threshold: float,
    iterations: int = 5,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Alternate inlier selection and (weighted) Kabsch until the inlier set stops changing.

    The least-squares fit is always taken, even when it keeps a few fewer inliers than the
    minimal sample did: a triplet pose is off by noise over a short lever arm, the fit is not.
    Returns (transform (4, 4), inlier mask (C,)). Keeps the input when it has < 3 inliers.
    """
    mask = inlier_mask(transform, model_corr, scene_corr, threshold)
    for _ in range(iterations):
        if mask.sum() < 3:
            break
        w = None if weights is None else weights[mask]
        transform = kabsch(model_corr[mask], scene_corr[mask], w)
        new_mask = inlier_mask(transform, model_corr, scene_corr, threshold)
        if np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return transform, mask


def leading_hypotheses(
    transforms: np.ndarray,
    model_corr: np.ndarray,
    scene_corr: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    probe: int = 4000,
    top: int = 16,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (K,) of the ``top`` best-supported hypotheses and their full support (K,), best first."""
    if len(transforms) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    if len(model_corr) > probe and len(transforms) > top:
        subset = rng.choice(len(model_corr), size=probe, replace=False)
        rough = score_hypotheses(transforms, model_corr[subset], scene_corr[subset], threshold,
                                 None if weights is None else weights[subset])
        leaders = np.argsort(-rough, kind="stable")[:top]
    else:
        leaders = np.arange(len(transforms))
    full = score_hypotheses(transforms[leaders], model_corr, scene_corr, threshold, weights)
    order = np.argsort(-full, kind="stable")
    return leaders[order], full[order]


def geometric_overlap(
    transforms: np.ndarray, model_points: np.ndarray, scene_tree: cKDTree, threshold: float, workers: int = 1
) -> np.ndarray:
    """(H,) fraction of the model's points that land within ``threshold`` of the scene under each transform.

    A verification that does not trust the correspondences: on self-similar models (flat links,
    boxes) a wrong pose can collect as many consistent matches as the right one, but it does not
    put the model on the scan's surface.
    """
    if len(transforms) == 0:
        return np.zeros(0)
    moved = np.einsum("hij,nj->hni", transforms[:, :3, :3], model_points) + transforms[:, None, :3, 3]
    distance, _ = scene_tree.query(moved.reshape(-1, 3), k=1, distance_upper_bound=threshold, workers=workers)
    return np.isfinite(distance).reshape(len(transforms), -1).mean(axis=1)
