"""The ``ppf`` stage: point pair feature voting (Drost, Ulrich, Navab & Ilic, CVPR 2010).

The industrial classic (what Halcon's surface-based matching and OpenCV's ``ppf_match_3d`` do);
it needs no correspondences, only the two clouds with normals (``preprocess`` estimates them).

1. Both clouds are subsampled on a grid of ``distance_step`` = distance_step_factor x model
   diameter (one real point and its normal per cell, Drost's tau_d).
2. Model: every ordered pair (m_r, m_i) gets its feature F = (|d|, angle(n_r, d), angle(n_i, d),
   angle(n_r, n_i)), d = m_i - m_r, quantised (distance_step, 2 pi / angle_bins), hashed into a
   sorted table with the pair's reference point and its angle alpha_m about the reference frame's
   x axis (the frame that moves m_r to the origin and n_r onto +x).
3. Scene: every ``reference_stride``-th grid point s_r is paired with every grid point within
   the model diameter; each pair's quantised feature looks up the model pairs with the same key,
   and each match votes for (model point m_r, alpha = alpha_s - alpha_m) in s_r's local
   accumulator (model points x angle_bins). The accumulator's peak is s_r's pose:
   x_scene = R_s^T R_x(alpha) R_m (x - m_r) + s_r.
4. Pose clustering: poses in order of votes; each cluster takes every pose whose placed model
   centre lies within cluster_distance_factor x diameter and whose rotation is within
   cluster_angle_deg of its best pose; a cluster's pose is the vote-weighted mean (rotation
   projected back onto SO(3)), its score the sum of its votes.

Everything is vectorised over pairs and votes (numpy ``searchsorted`` / ``bincount``); the loops
run over chunks of reference points and over clusters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import make_transform, model_diameter, rotation_error_deg
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops

from . import multi_common as common

NAME = "ppf"


@dataclass
class PPFConfig:
    # Point spacing (metres) of the scene for the returned scores; 0 = measured median NN spacing.
    resolution: float = 0.0
    # A placed model point "overlaps" the scan within inlier_factor x resolution (the score).
    inlier_factor: float = 2.0
    # Grid step and feature distance step tau_d = distance_step_factor x model diameter (Drost: 0.05).
    distance_step_factor: float = 0.04
    # Angle quantisation: 2 pi / angle_bins (Drost: 30, i.e. 12 degrees).
    angle_bins: int = 30
    # Every reference_stride-th scene grid point is a reference point (Drost: 1 in 5) ...
    reference_stride: int = 5
    # ... at most this many (evenly strided), bounding the time on large scans.
    max_reference_points: int = 4000
    # Reference points processed per vectorised chunk (bounds memory).
    chunk: int = 64
    # Pose clustering thresholds (Drost: translation and rotation thresholds of a pose cluster).
    cluster_distance_factor: float = 0.1
    cluster_angle_deg: float = 20.0
    # Clusters with fewer votes than this are dropped; at most max_instances are returned.
    min_votes: int = 10
    max_instances: int = 32
    seed: int = 0  # PPF voting is deterministic; kept for the common estimator interface
    workers: int = non_key(2)


def _check(config: PPFConfig, model: PointCloud, scene: PointCloud) -> None:
    common.check_clouds(NAME, model, scene)
    if model.normals is None or scene.normals is None:
        raise ValueError(f"{NAME}: point pair features need normals on model and scene; wire the clouds of "
                         "preprocess (preprocess.model_coarse / preprocess.scene_coarse), which estimates them")
    for name in ("distance_step_factor", "cluster_distance_factor", "cluster_angle_deg"):
        common.require(NAME, getattr(config, name) > 0, f"{name} must be > 0, got {getattr(config, name)}")
    common.require(NAME, config.angle_bins >= 4, f"angle_bins must be >= 4, got {config.angle_bins}")
    common.require(NAME, config.reference_stride >= 1 and config.chunk >= 1 and config.max_instances >= 1,
                   "reference_stride, chunk and max_instances must be >= 1")


def grid_subsample(points: np.ndarray, step: float) -> np.ndarray:
    """Indices of one point per occupied grid cell (the one nearest the cell's centroid), sorted."""
    cells = np.floor(points / step).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroid = np.zeros((len(counts), 3))
    np.add.at(centroid, inverse, points)
    centroid /= counts[:, None]
    distance = np.linalg.norm(points - centroid[inverse], axis=1)
    order = np.lexsort((distance, inverse))
    first = np.r_[True, inverse[order][1:] != inverse[order][:-1]]
    return np.sort(order[first])


def align_to_x(normals: np.ndarray) -> np.ndarray:
    """(P, 3, 3) rotations taking each unit normal onto +x (Rodrigues; exact at n = +-x)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    x = np.array([1.0, 0.0, 0.0])
    v = np.cross(n, x)
    c = n @ x
    s2 = (v * v).sum(axis=1)
    skew = np.zeros((len(n), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    factor = np.where(s2 > 1e-12, (1.0 - c) / np.where(s2 > 1e-12, s2, 1.0), 0.0)
    rotation = np.eye(3)[None] + skew + factor[:, None, None] * (skew @ skew)
    flipped = (s2 <= 1e-12) & (c < 0)
    rotation[flipped] = np.diag([-1.0, -1.0, 1.0])
    return rotation


def pair_features(points: np.ndarray, normals: np.ndarray, frames: np.ndarray, ref: np.ndarray, other: np.ndarray,
                  distance_step: float, angle_step: float, angle_levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Quantised feature keys (P,) int64 and angles alpha (P,) about the reference frame's x axis."""
    d = points[other] - points[ref]
    length = np.linalg.norm(d, axis=1)
    unit = d / np.maximum(length, 1e-12)[:, None]
    n_r, n_i = normals[ref], normals[other]
    f2 = np.arccos(np.clip((n_r * unit).sum(axis=1), -1.0, 1.0))
    f3 = np.arccos(np.clip((n_i * unit).sum(axis=1), -1.0, 1.0))
    f4 = np.arccos(np.clip((n_r * n_i).sum(axis=1), -1.0, 1.0))
    q1 = np.floor(length / distance_step).astype(np.int64)
    q = [np.minimum(np.floor(f / angle_step).astype(np.int64), angle_levels - 1) for f in (f2, f3, f4)]
    key = ((q1 * angle_levels + q[0]) * angle_levels + q[1]) * angle_levels + q[2]
    local = np.einsum("pij,pj->pi", frames[ref], d)
    alpha = np.arctan2(local[:, 2], local[:, 1])
    return key, alpha


class ModelTable:
    """The model's hashed point pair features: keys sorted, with each pair's reference point and alpha_m."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, distance_step: float, angle_step: float,
                 angle_levels: int) -> None:
        count = len(points)
        ref, other = np.divmod(np.arange(count * count, dtype=np.int64), count)
        keep = ref != other
        ref, other = ref[keep], other[keep]
        self.points, self.normals = points, normals
        self.frames = align_to_x(normals)
        key, alpha = pair_features(points, normals, self.frames, ref, other, distance_step, angle_step, angle_levels)
        order = np.argsort(key, kind="stable")
        self.keys, self.refs, self.alphas = key[order], ref[order], alpha[order]

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each query key: (P,) index of the query per match and (P,) index into the table."""
        low = np.searchsorted(self.keys, keys, side="left")
        high = np.searchsorted(self.keys, keys, side="right")
        counts = high - low
        query = np.repeat(np.arange(len(keys)), counts)
        start = np.repeat(low - np.r_[0, np.cumsum(counts)[:-1]], counts)
        return query, start + np.arange(len(query))


def vote(table: ModelTable, scene_points: np.ndarray, scene_normals: np.ndarray, references: np.ndarray,
         radius: float, distance_step: float, angle_bins: int, chunk: int, workers: int) -> np.ndarray:
    """Local Hough voting; (R, 3) float64 rows (model point, alpha bin, votes) of each reference's peak."""
    angle_step = 2.0 * np.pi / angle_bins
    levels = int(np.ceil(np.pi / angle_step)) + 1
    tree = cKDTree(scene_points)
    frames = align_to_x(scene_normals[references])
    model_count = len(table.points)
    cells = model_count * angle_bins
    peaks = np.zeros((len(references), 3))
    frame_of = np.zeros((len(scene_points), 3, 3))
    for start in range(0, len(references), chunk):
        block = references[start:start + chunk]
        balls = tree.query_ball_point(scene_points[block], r=radius, workers=workers)
        sizes = np.fromiter(map(len, balls), dtype=np.int64, count=len(block))
        other = np.concatenate(balls).astype(np.int64) if sizes.sum() else np.zeros(0, np.int64)
        owner = np.repeat(np.arange(len(block)), sizes)
        keep = other != block[owner]
        other, owner = other[keep], owner[keep]
        frame_of[block] = frames[start:start + chunk]
        key, alpha_s = pair_features(scene_points, scene_normals, frame_of, block[owner], other, distance_step,
                                     angle_step, levels)
        query, match = table.lookup(key)
        alpha = np.mod(alpha_s[query] - table.alphas[match], 2.0 * np.pi)
        alpha_bin = np.minimum((alpha / angle_step).astype(np.int64), angle_bins - 1)
        cell = (owner[query] * model_count + table.refs[match]) * angle_bins + alpha_bin
        accumulator = np.bincount(cell, minlength=len(block) * cells).reshape(len(block), cells)
        best = np.argmax(accumulator, axis=1)
        peaks[start:start + len(block), 0] = best // angle_bins
        peaks[start:start + len(block), 1] = best % angle_bins
        peaks[start:start + len(block), 2] = accumulator[np.arange(len(block)), best]
    return peaks


def peak_poses(table: ModelTable, scene_points: np.ndarray, scene_normals: np.ndarray, references: np.ndarray,
               peaks: np.ndarray, angle_bins: int) -> np.ndarray:
    """(R, 4, 4) model-to-scene poses of the accumulator peaks (alpha at the bin centre)."""
    model_index = peaks[:, 0].astype(np.int64)
    alpha = (peaks[:, 1] + 0.5) * (2.0 * np.pi / angle_bins)
    c, s = np.cos(alpha), np.sin(alpha)
    rotate_x = np.zeros((len(alpha), 3, 3))
    rotate_x[:, 0, 0] = 1.0
    rotate_x[:, 1, 1], rotate_x[:, 1, 2], rotate_x[:, 2, 1], rotate_x[:, 2, 2] = c, -s, s, c
    scene_frames = align_to_x(scene_normals[references])
    rotation = np.swapaxes(scene_frames, 1, 2) @ rotate_x @ table.frames[model_index]
    translation = scene_points[references] - np.einsum("rij,rj->ri", rotation, table.points[model_index])
    return make_transform(rotation, translation)


def cluster_poses(poses: np.ndarray, votes: np.ndarray, centre: np.ndarray, distance: float, angle_deg: float,
                  max_clusters: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy pose clustering, best-voted pose first; (K, 4, 4) vote-weighted mean poses, (K,) summed votes."""
    placed = np.einsum("rij,j->ri", poses[:, :3, :3], centre) + poses[:, :3, 3]
    free = np.ones(len(poses), bool)
    order = np.argsort(-votes, kind="stable")
    out_poses, out_votes = [], []
    while free.any() and len(out_poses) < max_clusters:
        best = order[free[order]][0]
        near = free & (np.linalg.norm(placed - placed[best], axis=1) <= distance)
        near &= rotation_error_deg(poses[best, :3, :3][None], poses[:, :3, :3]) <= angle_deg
        near[best] = True
        members = np.flatnonzero(near)
        free[members] = False
        weights = votes[members] / max(votes[members].sum(), 1e-12)
        mean_rotation = np.einsum("m,mij->ij", weights, poses[members, :3, :3])
        u, _, vt = np.linalg.svd(mean_rotation)
        rotation = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
        mean_centre = weights @ placed[members]
        out_poses.append(make_transform(rotation, mean_centre - rotation @ centre))
        out_votes.append(float(votes[members].sum()))
    return np.array(out_poses).reshape(-1, 4, 4), np.array(out_votes)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=PPFConfig,
    optional_inputs=("correspondences",),
)
def ppf(config: PPFConfig, model: PointCloud, scene: PointCloud, correspondences: Correspondences | None = None) -> dict:
    """Instance hypotheses by point pair feature voting and pose clustering (Drost et al. 2010).

    model: the CAD model's cloud, scene: the scan's cloud, both with normals (local frames relative to
    their origins); correspondences are not used (the port may stay unwired). Returns one
    world-frame pose per pose cluster with >= min_votes votes, scores = geometric overlap of the
    placed model with the scan (in [0, 1]), inlier_counts = the cluster's votes.
    """
    _check(config, model, scene)
    model_points = model.points.astype(np.float64)
    scene_points = scene.points.astype(np.float64)
    diameter = model_diameter(model_points)
    common.require(NAME, diameter > 0, "the model's points all coincide; wire preprocess.model_coarse as model")
    resolution = config.resolution if config.resolution > 0 else ops.point_resolution(scene_points)
    problem = common.Problem(model=model, scene=scene, model_corr=np.zeros((0, 3)), scene_corr=np.zeros((0, 3)),
                             weights=np.zeros(0), index=np.zeros(0, np.int64), resolution=resolution,
                             diameter=diameter, threshold=config.inlier_factor * resolution, model_points=model_points)
    step = config.distance_step_factor * diameter
    angle_step = 2.0 * np.pi / config.angle_bins
    levels = int(np.ceil(np.pi / angle_step)) + 1
    model_rows = grid_subsample(model_points, step)
    table = ModelTable(model_points[model_rows], model.normals[model_rows].astype(np.float64), step, angle_step, levels)
    scene_rows = grid_subsample(scene_points, step)
    grid_points, grid_normals = scene_points[scene_rows], scene.normals[scene_rows].astype(np.float64)
    references = np.arange(0, len(scene_rows), config.reference_stride)
    if len(references) > config.max_reference_points:
        references = references[np.linspace(0, len(references) - 1, config.max_reference_points).astype(np.int64)]
    if len(table.keys) == 0 or len(references) == 0:
        return common.emit(np.zeros((0, 4, 4)), np.zeros(0), problem)
    peaks = vote(table, grid_points, grid_normals, references, diameter, step, config.angle_bins, config.chunk,
                 config.workers)
    valid = peaks[:, 2] > 0
    poses = peak_poses(table, grid_points, grid_normals, references[valid], peaks[valid], config.angle_bins)
    centre = model_points.mean(axis=0)
    clustered, votes = cluster_poses(poses, peaks[valid, 2], centre, config.cluster_distance_factor * diameter,
                                     config.cluster_angle_deg, 4 * config.max_instances)
    order = np.argsort(-votes, kind="stable")
    keep = order[votes[order] >= config.min_votes][: config.max_instances]
    return common.emit(clustered[keep], np.round(votes[keep]).astype(np.int64), problem, config.workers)
