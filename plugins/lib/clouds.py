"""Vectorised point-cloud helpers shared by the preprocess, features, estimator and filter stages.

Every function takes and returns plain numpy arrays (points (N, 3), metres, in whatever
local frame the caller works in) so the stages stay small and the helpers stay testable.
Nothing here mutates its inputs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .voxels import majority_labels, voxel_grid, voxel_means

# Rows per block of orient_away_from_local_centroid's neighbourhood means.
CENTROID_BLOCK = 8192


def scan_tree(points: np.ndarray) -> cKDTree:
    """A KD-tree over a scan's points (N, 3) for many-neighbour queries of the whole cloud: split at
    sliding midpoints rather than medians, which builds faster and answers k-nearest queries faster on
    a scan's uneven density; the neighbours found are the same."""
    return cKDTree(points, balanced_tree=False)


def finite_rows(*arrays: np.ndarray | None) -> np.ndarray:
    """(N,) bool: rows where every given float array is finite (None arrays are ignored)."""
    mask = None
    for array in arrays:
        if array is None or not np.issubdtype(array.dtype, np.floating):
            continue
        rows = np.isfinite(array).all(axis=1) if array.ndim == 2 else np.isfinite(array)
        mask = rows if mask is None else mask & rows
    return mask


def voxel_downsample(
    points: np.ndarray,
    voxel_size: float,
    colors: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Replace all points of a voxel by their centroid.

    points: (N, 3) float; colors: (N, 3) uint8 or None (averaged); labels: (N,) int or None
    (majority vote per voxel, ties to the smaller label, so instance masks survive downsampling).
    Returns (M, 3) float64 centroids in a deterministic order (sorted voxel keys), colors, labels.
    """
    points = np.asarray(points, dtype=np.float64)
    if voxel_size <= 0 or len(points) == 0:
        return points.copy(), None if colors is None else colors.copy(), None if labels is None else labels.copy()
    inverse, counts = voxel_grid(points, voxel_size, anchor="min")
    centroids = voxel_means(points, inverse, counts)
    out_colors = None
    if colors is not None:
        out_colors = np.clip(np.rint(voxel_means(colors.astype(np.float64), inverse, counts)), 0, 255).astype(np.uint8)
    out_labels = None if labels is None else majority_labels(labels, inverse, len(counts))
    return centroids, out_colors, out_labels


def unique_rows(points: np.ndarray) -> np.ndarray:
    """Ascending indices of the first occurrence of every distinct row of ``points`` (N, 3) float.

    Rows are compared by value (0.0 == -0.0); NaN rows compare by bit pattern. A 64-bit hash of
    the rows is sorted instead of the rows themselves (np.unique(axis=0) is several times slower
    on a multi-million-point scan); a hash collision is detected and falls back to the exact way.
    """
    points = np.ascontiguousarray(points)
    if len(points) < 2:
        return np.arange(len(points))
    canonical = points + points.dtype.type(0)  # -0.0 + 0.0 is +0.0: equal values get equal bits
    bits = canonical.view(np.uint32 if points.dtype.itemsize == 4 else np.uint64).astype(np.uint64)
    with np.errstate(over="ignore"):
        hashed = (bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) \
            ^ (bits[:, 2] * np.uint64(0x165667B19E3779F9))
    order = np.argsort(hashed)
    sorted_hash = hashed[order]
    starts = np.flatnonzero(np.r_[True, sorted_hash[1:] != sorted_hash[:-1]])
    if len(starts) == len(points):  # distinct hashes are distinct rows: the usual scan ends here
        return np.arange(len(points))
    first = np.minimum.reduceat(order, starts)
    # Rows sharing a hash must be equal to their group's first row, else the hash collided.
    representative = np.repeat(first, np.diff(np.r_[starts, len(points)]))
    shared = representative != order
    if not np.array_equal(bits[order[shared]], bits[representative[shared]]):
        _, first = np.unique(canonical, axis=0, return_index=True)
    return np.sort(first)


def surface_noise(points: np.ndarray, tree: cKDTree | None = None, max_points: int = 4000, neighbours: int = 16,
                  workers: int = 1) -> float:
    """The scan's noise (metres): the median, over a fixed subsample of ``points`` (N, 3), of the
    standard deviation of each point's ``neighbours`` nearest points along their least-variance
    axis (the local surface normal). Flat surfaces dominate the median, so curvature adds little.
    ``tree``: a cKDTree of ``points`` if the caller has one."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < neighbours:
        return 0.0
    tree = cKDTree(points) if tree is None else tree
    probe = points[np.linspace(0, len(points) - 1, min(max_points, len(points))).astype(np.int64)]
    _, rows = tree.query(probe, k=neighbours, workers=workers)
    centred = points[rows] - points[rows].mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", centred, centred) / neighbours)[:, 0]
    return float(np.median(np.sqrt(np.maximum(smallest, 0.0))))


def point_resolution(points: np.ndarray, max_points: int = 20000, tree: cKDTree | None = None) -> float:
    """Median nearest-neighbour spacing (metres) of a cloud, on a fixed subsample for speed.

    Exact duplicate points do not count as neighbours: a scan exported with every point twice
    would otherwise have a resolution of 0 and every radius derived from it would be empty.
    ``tree``: a cKDTree of ``points`` if the caller has one.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    probe = points[np.linspace(0, len(points) - 1, min(max_points, len(points))).astype(np.int64)]
    distances, _ = (cKDTree(points) if tree is None else tree).query(probe, k=2)
    if (distances[:, 1] == 0).any():
        distinct = points[unique_rows(points)]
        if len(distinct) < 2:
            return 0.0
        distances, _ = cKDTree(distinct).query(np.unique(probe, axis=0), k=2)
    return float(np.median(distances[:, 1]))


def statistical_outliers(points: np.ndarray, neighbours: int, std_ratio: float, workers: int = 1) -> np.ndarray:
    """(N,) bool keep-mask: mean distance to ``neighbours`` NNs within mean + std_ratio * std of all points."""
    if len(points) <= neighbours:
        return np.ones(len(points), bool)
    distances, _ = scan_tree(points).query(points, k=neighbours + 1, workers=workers)
    mean_distance = distances[:, 1:].mean(axis=1)
    return mean_distance <= mean_distance.mean() + std_ratio * mean_distance.std()


def estimate_normals(points: np.ndarray, radius: float, max_nn: int) -> np.ndarray:
    """(N, 3) float64 unit normals by local PCA (open3d), sign not yet fixed."""
    import open3d as o3d  # here, not at module level: listing stages or --help need no open3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    normals = np.asarray(cloud.normals, dtype=np.float64)
    # Isolated points get no PCA normal from open3d; give them a valid unit vector.
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(norm > 1e-12, normals / np.maximum(norm, 1e-12), np.array([0.0, 0.0, 1.0]))


def orient_away_from_local_centroid(
    points: np.ndarray, normals: np.ndarray, neighbours: int, workers: int = 1
) -> np.ndarray:
    """Flip each normal to point away from the centroid of its ``neighbours`` nearest points.

    A scan's normals have an arbitrary sign and FPFH is sign-sensitive, so scene and model must
    use one rule that depends on local shape only: the centroid of a large neighbourhood lies on
    the concave (inner) side of a curved surface, so this points normals outwards on both a full
    CAD surface and its partial scan.
    """
    k = int(min(max(neighbours, 2), len(points)))
    _, index = scan_tree(points).query(points, k=k, workers=workers)
    centroid = np.empty((len(points), 3))
    # in blocks of rows: the gathered (rows, k, 3) neighbourhoods stay in cache instead of one
    # (N, k, 3) array the size of the cloud times k; each row's mean is the same sum either way
    for start in range(0, len(points), CENTROID_BLOCK):
        rows = index[start:start + CENTROID_BLOCK]
        centroid[start:start + len(rows)] = points[rows].mean(axis=1)
    flip = np.einsum("ij,ij->i", normals, points - centroid) < 0
    return np.where(flip[:, None], -normals, normals)


def orient_towards_point(points: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """Flip normals to face ``viewpoint`` (3,), the scanner position, same frame as ``points``."""
    flip = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, np.float64) - points) < 0
    return np.where(flip[:, None], -normals, normals)


def orient_like_reference(
    normals: np.ndarray, points: np.ndarray, reference_points: np.ndarray, reference_normals: np.ndarray,
    workers: int = 1,
) -> np.ndarray:
    """Flip normals to agree with the nearest already-oriented reference normal (fine from coarse)."""
    _, nearest = scan_tree(reference_points).query(points, k=1, workers=workers)
    flip = np.einsum("ij,ij->i", normals, reference_normals[nearest]) < 0
    return np.where(flip[:, None], -normals, normals)


def fit_horizontal_plane(
    points: np.ndarray,
    normals: np.ndarray,
    distance: float,
    max_tilt_deg: float,
    iterations: int,
    rng: np.random.Generator,
    max_probe: int = 20000,
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """The dominant near-horizontal plane (z up), by RANSAC among points with near-vertical normals.

    Returns (unit normal (3,), offset d with n.x + d = 0, (N,) bool inlier mask over all points),
    or None when there are too few candidate points.
    """
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    candidates = np.flatnonzero(np.abs(normals[:, 2]) >= cos_tilt)
    if len(candidates) < 3:
        return None
    probe = points[candidates[np.linspace(0, len(candidates) - 1, min(max_probe, len(candidates))).astype(np.int64)]]
    triplets = probe[rng.integers(0, len(probe), size=(iterations, 3))]
    plane_normals = np.cross(triplets[:, 1] - triplets[:, 0], triplets[:, 2] - triplets[:, 0])
    length = np.linalg.norm(plane_normals, axis=1)
    valid = length > 1e-9
    plane_normals = plane_normals[valid] / length[valid, None]
    anchors = triplets[valid, 0]
    horizontal = np.abs(plane_normals[:, 2]) >= cos_tilt
    plane_normals, anchors = plane_normals[horizontal], anchors[horizontal]
    if len(plane_normals) == 0:
        return None
    offsets = -np.einsum("ij,ij->i", plane_normals, anchors)
    counts = np.zeros(len(plane_normals), np.int64)
    for start in range(0, len(plane_normals), 256):  # bounded memory: 256 planes x probe points at a time
        block = slice(start, start + 256)
        counts[block] = (np.abs(probe @ plane_normals[block].T + offsets[block]) < distance).sum(axis=0)
    best = int(np.argmax(counts))
    normal, offset = plane_normals[best], offsets[best]
    # Least-squares refit on the probe inliers removes the bias of the three sampled points.
    inliers = probe[np.abs(probe @ normal + offset) < distance]
    if len(inliers) >= 3:
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        refit = vt[2] * np.sign(vt[2, 2] if vt[2, 2] != 0 else 1.0)
        if abs(refit[2]) >= cos_tilt:
            normal, offset = refit, -float(refit @ centre)
    mask = np.abs(points @ normal + offset) < distance
    return normal, float(offset), mask
