"""Judging an articulated fit by the filter's test: does the posed arm explain the scan around it?

The filter rejects a rigid fit whose surroundings its surface does not explain. An arm whose joints
stand otherwise than in the model file fails that test with a right base pose: the rigid model
covers the base and a link or two, the rest of the arm lies beside it. Once its joints are fitted
the same test can pass. :class:`PosedSurface` places the model's fine cloud link by link at fitted
link frames, so the test measures the same points the filter measured on the rigid model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import KinematicModel, PointCloud
from plugins.io.urdf import link_transforms
from plugins.lib import clouds as ops
from plugins.lib.explained import fit_quality, max_unexplained_at, unexplained_ratio


@dataclass
class Verdict:
    """One placed surface judged against the scene."""

    overlap: float            # share of the model's points within d_th of a scan point
    unexplained: float        # unexplained_ratio of the placed points
    passed: bool              # overlap and unexplained within the bound
    scene_rows: np.ndarray    # (K,) int64 scan points within d_th of the placed model
    rmse: float               # metres, RMS of the model-side pair distances
    inliers: int              # model points within d_th
    quality: float           # fit_quality of the scan points' distance along the model's normals


class PosedSurface:
    """The fine model cloud split into its links, placed at any link frames in the scene's frame.

    model: the fine model cloud (model frame = the kinematic root frame at ``kinematics.nominal``).
    scene_points: (N, 3) float64 the fine scene, scene-local; scene_tree over them.
    Each model point belongs to the link of its nearest surface sample at the nominal configuration.
    """

    def __init__(self, kinematics: KinematicModel, model: PointCloud, scene_points: np.ndarray,
                 scene_tree: cKDTree, config, workers: int = 1) -> None:
        points = model.points.astype(np.float64) + model.origin
        nominal = link_transforms(kinematics, kinematics.nominal)                     # (L, 4, 4)
        link = kinematics.sample_link.astype(np.int64)
        samples = np.einsum("pij,pj->pi", nominal[link, :3, :3], kinematics.samples.astype(np.float64)) \
            + nominal[link, :3, 3]
        _, nearest = cKDTree(samples).query(points, k=1, workers=workers)
        self.link = link[nearest]                                                   # (M,)
        inverse = np.linalg.inv(nominal)[self.link]                                 # (M, 4, 4)
        self.points = np.einsum("mij,mj->mi", inverse[:, :3, :3], points) + inverse[:, :3, 3]
        self.normals = None if model.normals is None else np.einsum(
            "mij,mj->mi", inverse[:, :3, :3], model.normals.astype(np.float64))
        self.scene, self.tree, self.workers = scene_points, scene_tree, workers
        self.config = config
        self.distance = config.overlap_factor * ops.point_resolution(scene_points, tree=scene_tree)
        self.noise = ops.surface_noise(scene_points, scene_tree, workers=workers)

    def place(self, link_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(M, 3) points and normals (or None) at link frames (L, 4, 4), scene-local."""
        frames = link_frames[self.link]
        points = np.einsum("mij,mj->mi", frames[:, :3, :3], self.points) + frames[:, :3, 3]
        normals = None if self.normals is None else np.einsum("mij,mj->mi", frames[:, :3, :3], self.normals)
        return points, normals

    def scene_rows(self, placed: np.ndarray) -> np.ndarray:
        """(K,) int64 unique scan rows within d_th of placed points (M, 3)."""
        d, nearest = self.tree.query(placed, k=1, distance_upper_bound=self.distance, workers=self.workers)
        return np.unique(nearest[np.isfinite(d)])

    def judge(self, link_frames: np.ndarray, up: np.ndarray) -> Verdict:
        """The filter's explained-scene test of the model at link frames (L, 4, 4); ``up`` (3,) is
        the base axis the mount lies below."""
        config = self.config
        placed, normals = self.place(link_frames)
        d, nearest = self.tree.query(placed, k=1, distance_upper_bound=self.distance, workers=self.workers)
        hit = np.isfinite(d)
        overlap = float(hit.mean())
        rows = np.unique(nearest[hit])
        band = config.explain_band_factor * self.distance
        placed_tree = cKDTree(placed)
        ratio = unexplained_ratio(placed, self.scene, self.distance, band, up,
                                  config.mount_clearance_factor * self.distance, placed_tree)
        passed = overlap >= config.min_overlap_explained and ratio <= max_unexplained_at(overlap, config)
        rmse = float(np.sqrt(np.mean(d[hit] ** 2))) if hit.any() else 0.0
        # the scan points' distance to the surface along its normals: what fit_quality compares
        # with the scan's noise (as the filter scores its fits)
        gap, index = placed_tree.query(self.scene[rows], k=1, workers=self.workers)
        along = gap if normals is None else np.abs(np.einsum("ij,ij->i", self.scene[rows] - placed[index],
                                                               normals[index]))
        plane_rms = float(np.sqrt(np.mean(along**2))) if len(rows) else float("nan")
        return Verdict(overlap, ratio, passed, rows, rmse, int(hit.sum()), fit_quality(plane_rms, self.noise))
