"""The ``fpfh_matching`` stage: FPFH descriptors on both clouds and many-to-one matching.

A scene holds several copies of the model, so one model point must be allowed to match a
scene point on every instance: the matching runs from each scene point to its nearest
model point, filtered by a k-mutual test and/or a Lowe ratio test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import Correspondences, Features, PointCloud
from mrg_pipeline.registry import non_key, stage
from plugins.lib import clouds as ops

MODES = ("mutual", "scene_to_model")


@dataclass
class FpfhConfig:
    # Point spacing (metres) the radii scale with; 0 = the scene's measured median NN spacing,
    # so the stage follows whatever voxel size preprocess used.
    resolution: float = 0.0
    # FPFH ball = radius_factor x resolution (~0.16 m at 0.03 m voxels, whose spacing is ~0.02 m):
    # it spans a link's cross-section and its joint, which a smaller ball does not see, so fewer
    # matches are right; beyond ~10 the ball is capped by max_nn anyway.
    radius_factor: float = 8.0
    max_nn: int = 100
    # Normals are only estimated here when a cloud arrives without them (radius in resolutions).
    normal_radius_factor: float = 2.5
    # "mutual": keep scene point j -> nearest model point i only if j is among i's mutual_k
    # nearest scene points (mutual_k >= instances, else the k-th copy loses its matches);
    # "scene_to_model": keep every scene point's nearest model point (most inliers, most outliers).
    # mutual_k = 30 is well above the instances of a cell and still keeps a small share of its
    # points' matches.
    mode: str = "mutual"
    mutual_k: int = 30
    # Lowe ratio test on scene -> model: keep when d1 <= ratio * d2; 0 turns it off. Off by
    # default: robot links are self-similar, so the test drops most of the correct matches.
    ratio: float = 0.0
    # Drop correspondences whose score (cosine similarity of the L2-normalised descriptors) is below this.
    min_score: float = 0.0
    workers: int = non_key(2)


def _check(config: FpfhConfig, model: PointCloud, scene: PointCloud) -> None:
    if config.mode not in MODES:
        raise ValueError(f"fpfh_matching.mode must be one of {MODES}, got {config.mode!r}")
    if config.mode == "mutual" and config.mutual_k < 1:
        raise ValueError(f"fpfh_matching.mutual_k must be >= 1 (at least the number of instances), got {config.mutual_k}")
    if config.radius_factor <= 0:
        raise ValueError(f"fpfh_matching.radius_factor must be > 0, got {config.radius_factor}")
    if not 0 <= config.ratio <= 1:
        raise ValueError(f"fpfh_matching.ratio must be in [0, 1] (0 = off), got {config.ratio}")
    for name, cloud in (("model", model), ("scene", scene)):
        if len(cloud) < 10:
            raise ValueError(f"fpfh_matching: the {name} cloud has {len(cloud)} points; need >= 10 (check preprocess)")


def fpfh_descriptors(points: np.ndarray, normals: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    """(N, 33) float32 FPFH histograms, L2-normalised (all-zero rows stay zero).

    Normalising makes the Euclidean distance a function of the cosine similarity, so scores are
    comparable between sparse and dense regions.
    """
    import open3d as o3d  # here, not at module level: listing stages or --help need no open3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    )
    descriptors = np.asarray(feature.data, dtype=np.float64).T
    norm = np.linalg.norm(descriptors, axis=1, keepdims=True)
    return (descriptors / np.where(norm > 0, norm, 1.0)).astype(np.float32)


# Elements of the distance block evaluated at once in the brute-force search: 64 MB of float64,
# a few passes over it per block bound the temporary memory whatever the scene size.
_BLOCK_ELEMENTS = 8_000_000


def _nearest(queries: np.ndarray, base: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest rows of ``base`` (B, D) for each of ``queries`` (Q, D): (Q, k) distances, indices.

    Brute force by blocked matrix products: for many queries against a few thousand 33-D
    descriptors this beats a k-d tree (measured 0.6 s vs 1.1 s for 100k x 1k). Rows are ranked by |b|^2 - 2 q.b (|q|^2 is constant
    per row); ties go to the lower index, so results do not depend on the blocking. float64:
    in float32 the expansion's rounding (~1e-7 |q|^2) swamps distances below ~1e-3.
    """
    queries = np.ascontiguousarray(queries, np.float64)
    base = np.ascontiguousarray(base, np.float64)
    k = int(min(k, len(base)))
    base_norms = (base * base).sum(axis=1)
    query_norms = (queries * queries).sum(axis=1)
    rows = max(1, _BLOCK_ELEMENTS // max(len(base), 1))
    out_d = np.empty((len(queries), k), np.float64)
    out_i = np.empty((len(queries), k), np.int64)
    for start in range(0, len(queries), rows):
        block = queries[start:start + rows] @ base.T
        block *= -2.0
        block += base_norms
        if k == 1:
            part = np.argmin(block, axis=1)[:, None]
        elif k < block.shape[1]:
            part = np.argpartition(block, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(block.shape[1]), block.shape).copy()
        values = np.take_along_axis(block, part, axis=1)
        if k > 1:
            order = np.lexsort((part, values), axis=1)
            part, values = np.take_along_axis(part, order, axis=1), np.take_along_axis(values, order, axis=1)
        out_i[start:start + rows] = part
        out_d[start:start + rows] = values + query_norms[start:start + rows, None]
    return np.sqrt(np.maximum(out_d, 0.0)), out_i


def match_descriptors(
    model: np.ndarray, scene: np.ndarray, mode: str, mutual_k: int, ratio: float, workers: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Many-to-one matching of scene descriptors (M, D) to model descriptors (N, D).

    Returns (model_rows (C,), scene_rows (C,), distance (C,) float64), sorted by scene row.
    ``workers``: threads of the k-d tree query of the mutual test.
    """
    k = 2 if ratio > 0 and len(model) >= 2 else 1
    distance, nearest = _nearest(scene, model, k)
    keep = distance[:, 0] <= ratio * distance[:, 1] if k == 2 else np.ones(len(scene), bool)
    distance, nearest = distance[:, 0], nearest[:, 0]
    scene_rows = np.arange(len(scene))
    if mode == "mutual":
        # Few queries (the model's points) against many scene points: a k-d tree beats brute
        # force here, unlike in the other direction.
        kk = int(min(mutual_k, len(scene)))
        _, model_knn = cKDTree(scene).query(model, k=kk, workers=workers)
        model_knn = model_knn.reshape(len(model), kk)
        keep &= (model_knn[nearest] == scene_rows[:, None]).any(axis=1)
    return nearest[keep].astype(np.int64), scene_rows[keep], distance[keep]


def _normals_of(cloud: PointCloud, resolution: float, config: FpfhConfig, workers: int) -> np.ndarray:
    if cloud.normals is not None:
        return cloud.normals.astype(np.float64)
    points = cloud.points.astype(np.float64)
    normals = ops.estimate_normals(points, config.normal_radius_factor * resolution, 40)
    return ops.orient_away_from_local_centroid(points, normals, 64, workers)


@stage(
    "fpfh_matching",
    version="1",
    inputs={"model": PointCloud, "scene": PointCloud},
    outputs={"correspondences": Correspondences, "model_features": Features, "scene_features": Features},
    config=FpfhConfig,
)
def fpfh_matching(config: FpfhConfig, model: PointCloud, scene: PointCloud) -> dict:
    """FPFH on model (model_coarse, N points) and scene (scene_coarse, M points), then matching.

    Returns correspondences (score = cosine similarity of the descriptors, in [0, 1]) and the
    (N, 33) / (M, 33) float32 L2-normalised descriptors that were matched.
    """
    _check(config, model, scene)
    resolution = config.resolution if config.resolution > 0 else ops.point_resolution(scene.points)
    if resolution <= 0:
        raise ValueError("fpfh_matching: the scene's points all coincide; set fpfh_matching.resolution explicitly")
    radius = config.radius_factor * resolution
    model_descriptors = fpfh_descriptors(
        model.points, _normals_of(model, resolution, config, config.workers), radius, config.max_nn
    )
    scene_descriptors = fpfh_descriptors(
        scene.points, _normals_of(scene, resolution, config, config.workers), radius, config.max_nn
    )
    model_rows, scene_rows, distance = match_descriptors(
        model_descriptors, scene_descriptors, config.mode, config.mutual_k, config.ratio, config.workers
    )
    # For unit vectors |a - b|^2 = 2 - 2 cos, so this is the cosine similarity, in [0, 1] for
    # non-negative histograms.
    score = np.clip(1.0 - 0.5 * distance**2, 0.0, 1.0)
    keep = score >= config.min_score
    return {
        "correspondences": Correspondences(model_rows[keep], scene_rows[keep], score[keep]),
        "model_features": Features(model_descriptors),
        "scene_features": Features(scene_descriptors),
    }
