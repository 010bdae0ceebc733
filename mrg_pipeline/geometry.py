"""The geometric core shared by stages: rigid transforms, alignment, pose errors.

All transforms are 4x4 float64 homogeneous matrices mapping model (source)
coordinates to scene (target) coordinates: ``x_scene = R @ x_model + t``.
Functions accept a leading batch dimension where noted.
"""

from __future__ import annotations

import numpy as np


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation and (..., 3) translation -> (..., 4, 4) float64 transform."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    batch = rotation.shape[:-2]
    transform = np.zeros(batch + (4, 4))
    transform[..., :3, :3] = rotation
    transform[..., :3, 3] = translation
    transform[..., 3, 3] = 1.0
    return transform


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms, exact for rotations (uses R^T)."""
    transform = np.asarray(transform, dtype=np.float64)
    rotation_t = np.swapaxes(transform[..., :3, :3], -1, -2)
    return make_transform(rotation_t, -np.einsum("...ij,...j->...i", rotation_t, transform[..., :3, 3]))


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points -> (N, 3) float64."""
    transform = np.asarray(transform, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ transform[:3, :3].T + transform[:3, 3]


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares rigid transform taking ``source`` onto ``target`` (Kabsch/Umeyama, no scale).

    source, target: (..., N, 3) corresponding points; weights: (..., N) non-negative or None.
    Returns (..., 4, 4) float64. Batched over leading dimensions (e.g. many RANSAC samples at once).
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.shape[-1] != 3:
        raise ValueError(f"kabsch needs matching (..., N, 3) arrays, got {source.shape} and {target.shape}")
    if weights is None:
        weights = np.ones(source.shape[:-1])
    weights = np.asarray(weights, dtype=np.float64)
    total = weights.sum(axis=-1, keepdims=True)
    normalised = weights / np.where(total > 0, total, 1.0)
    source_centre = np.einsum("...n,...nd->...d", normalised, source)
    target_centre = np.einsum("...n,...nd->...d", normalised, target)
    source_centred = source - source_centre[..., None, :]
    target_centred = target - target_centre[..., None, :]
    covariance = np.einsum("...n,...ni,...nj->...ij", normalised, source_centred, target_centred)
    u, _, vt = np.linalg.svd(covariance)
    # A reflection (det = -1) is the least-squares answer for degenerate or mirrored input; flip it.
    sign = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    sign = np.where(sign == 0, 1.0, sign)
    correction = np.broadcast_to(np.eye(3), covariance.shape).copy()
    correction[..., 2, 2] = sign
    rotation = np.swapaxes(vt, -1, -2) @ correction @ np.swapaxes(u, -1, -2)
    translation = target_centre - np.einsum("...ij,...j->...i", rotation, source_centre)
    return make_transform(rotation, translation)


def rotation_error_deg(rotation_a: np.ndarray, rotation_b: np.ndarray) -> np.ndarray:
    """RE = arccos((tr(R_a^T R_b) - 1) / 2) in degrees, for (..., 3, 3) rotations."""
    trace = np.einsum("...ji,...ji->...", np.asarray(rotation_a, np.float64), np.asarray(rotation_b, np.float64))
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def translation_error(translation_a: np.ndarray, translation_b: np.ndarray) -> np.ndarray:
    """TE = ||t_a - t_b|| in metres, for (..., 3) translations."""
    return np.linalg.norm(np.asarray(translation_a, np.float64) - np.asarray(translation_b, np.float64), axis=-1)


def pairwise_add(transforms_a: np.ndarray, transforms_b: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """ADD between every pair: mean ||T_a x - T_b x|| over model points.

    transforms_a: (A, 4, 4); transforms_b: (B, 4, 4); model_points: (N, 3). Returns (A, B) metres.
    Uses a fixed subsample of at most 2048 points, plenty for a mean distance.
    """
    points = np.asarray(model_points, dtype=np.float64)
    if len(points) > 2048:
        points = points[np.linspace(0, len(points) - 1, 2048).astype(np.int64)]
    transforms_a = np.asarray(transforms_a, np.float64)
    transforms_b = np.asarray(transforms_b, np.float64)
    moved_b = np.einsum("bij,nj->bni", transforms_b[:, :3, :3], points) + transforms_b[:, None, :3, 3]
    result = np.empty((len(transforms_a), len(transforms_b)))
    # Rows in blocks so the (rows, B, N, 3) difference stays near 64 MB whatever A and B are.
    rows = max(1, int(8e6 // max(1, len(transforms_b) * len(points) * 3)))
    for start in range(0, len(transforms_a), rows):
        block = transforms_a[start:start + rows]
        moved_a = np.einsum("aij,nj->ani", block[:, :3, :3], points) + block[:, None, :3, 3]
        result[start:start + rows] = np.linalg.norm(moved_a[:, None] - moved_b[None], axis=-1).mean(axis=-1)
    return result


def model_diameter(points: np.ndarray, max_points: int = 20000) -> float:
    """Largest distance between two model points, metres (the paper's normalisation factor r).

    Exact over the convex hull of an evenly strided subsample of at most ``max_points``.
    """
    points = np.asarray(points, dtype=np.float64)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < 2:
        return 0.0
    points = points[:: max(1, len(points) // max_points)]
    try:
        from scipy.spatial import ConvexHull

        points = points[ConvexHull(points).vertices]
    except Exception:  # flat or degenerate sets have no 3D hull; the subsample itself is small enough
        points = points[:: max(1, len(points) // 3000)]
    best = 0.0
    for start in range(0, len(points), 1024):  # blocks keep the pairwise matrix small
        block = points[start:start + 1024]
        best = max(best, float(np.sqrt(((block[:, None] - points[None]) ** 2).sum(-1).max())))
    return best


def rotation_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(3, 3) rotation -> unit quaternion (x, y, z, w) with w >= 0."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    quaternion = np.array([x, y, z, w])
    quaternion /= np.linalg.norm(quaternion)
    if quaternion[3] < 0:
        quaternion = -quaternion
    return tuple(float(v) for v in quaternion)  # type: ignore[return-value]


def quaternion_to_rotation(quaternion) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> (3, 3) float64 rotation."""
    x, y, z, w = np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_euler_xyz_deg(rotation: np.ndarray) -> tuple[float, float, float]:
    """(3, 3) rotation -> (roll, pitch, yaw) in degrees, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    m = np.asarray(rotation, dtype=np.float64)
    pitch = np.arcsin(np.clip(-m[2, 0], -1.0, 1.0))
    if abs(m[2, 0]) < 1 - 1e-9:
        roll, yaw = np.arctan2(m[2, 1], m[2, 2]), np.arctan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: yaw and roll share one axis; put it all in yaw
        roll, yaw = 0.0, np.arctan2(-m[0, 1], m[1, 1])
    return tuple(float(np.degrees(v)) for v in (roll, pitch, yaw))  # type: ignore[return-value]


def yaw_rotation(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def local_to_world(transform_local: np.ndarray, source_origin: np.ndarray, target_origin: np.ndarray) -> np.ndarray:
    """A transform between clouds stored relative to origins -> the same transform in world coordinates.

    Stages compute on float32 points relative to each cloud's ``origin``; artefacts always carry
    world-frame transforms: T_world = Tr(target_origin) @ T_local @ Tr(-source_origin). (..., 4, 4).
    """
    shift_source = make_transform(np.eye(3), -np.asarray(source_origin, np.float64))
    shift_target = make_transform(np.eye(3), np.asarray(target_origin, np.float64))
    return shift_target @ np.asarray(transform_local, np.float64) @ shift_source


def world_to_local(transform_world: np.ndarray, source_origin: np.ndarray, target_origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`local_to_world`. (..., 4, 4)."""
    shift_source = make_transform(np.eye(3), np.asarray(source_origin, np.float64))
    shift_target = make_transform(np.eye(3), -np.asarray(target_origin, np.float64))
    return shift_target @ np.asarray(transform_world, np.float64) @ shift_source
