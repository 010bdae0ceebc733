"""Voxel grids: every point's voxel, per-voxel means, majority labels and first points
(vectorised, no loop over points). Shared by the preprocessing's voxel downsampling, the MRG
backbone's grid subsampling, the training samples and the scanner's voxel export, which differ
only in where their grid is anchored and what they keep per voxel."""

from __future__ import annotations

import numpy as np

ANCHORS = ("min", "origin")


def voxel_keys(points: np.ndarray, voxel_size: float, anchor: str = "min") -> np.ndarray:
    """(N,) int64 key of every point's voxel, ordered as the voxels' (x, y, z) cell indices.
    points: (N, 3) float, N > 0, computed in their own dtype; voxel_size > 0. ``anchor``: "min"
    puts a voxel corner at the cloud's minimum, "origin" at the frame's origin (KPConv's grid)."""
    if anchor == "min":
        cells = np.floor((points - points.min(axis=0)) / voxel_size).astype(np.int64)
    elif anchor == "origin":
        cells = np.floor(points / voxel_size).astype(np.int64)
        cells -= cells.min(axis=0)
    else:
        raise ValueError(f"voxel grid anchor {anchor!r} is not one of {ANCHORS}")
    extent = cells.max(axis=0) + 1
    # One int64 key per voxel (row-major), so np.unique works on a 1-d array (much faster than axis=0).
    return (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]


def voxel_grid(points: np.ndarray, voxel_size: float, anchor: str = "min") -> tuple[np.ndarray, np.ndarray]:
    """Every point's voxel: (N,) int64 voxel index in sorted voxel-key order and (M,) int64 points
    per voxel (points, voxel_size, anchor as :func:`voxel_keys`)."""
    _, inverse, counts = np.unique(voxel_keys(points, voxel_size, anchor), return_inverse=True, return_counts=True)
    return inverse.reshape(-1), counts


def first_in_voxel(points: np.ndarray, voxel_size: float, anchor: str = "origin") -> np.ndarray:
    """(M,) int64 index of the first point of every occupied voxel, in sorted voxel-key order
    (points, voxel_size, anchor as :func:`voxel_keys`): a real point per voxel, not a centroid."""
    _, first = np.unique(voxel_keys(points, voxel_size, anchor), return_index=True)
    return first


def voxel_means(values: np.ndarray, inverse: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(M, D) float64 mean of (N, D) float64 ``values`` over each voxel of :func:`voxel_grid`."""
    voxels = len(counts)
    return np.stack([np.bincount(inverse, values[:, d], voxels) for d in range(values.shape[1])],
                    axis=1) / counts[:, None]


def majority_labels(labels: np.ndarray, inverse: np.ndarray, voxels: int) -> np.ndarray:
    """(M,) the most frequent of (N,) int ``labels`` in each voxel, ties to the smaller label, so
    instance masks survive downsampling."""
    values, label_index = np.unique(np.asarray(labels).reshape(-1), return_inverse=True)
    pair = inverse * len(values) + label_index.reshape(-1)
    pair_keys, pair_counts = np.unique(pair, return_counts=True)
    pair_voxel, pair_label = np.divmod(pair_keys, len(values))
    # Sort by voxel, then by descending count: the first row of each voxel is its majority label.
    order = np.lexsort((pair_label, -pair_counts, pair_voxel))
    first = np.r_[True, pair_voxel[order][1:] != pair_voxel[order][:-1]]
    return values[pair_label[order][first]]
