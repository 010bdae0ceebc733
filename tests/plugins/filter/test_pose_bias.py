"""filter_optimize ends at the scan's noise level without a systematic offset.

A terrestrial scanner sees one side of each robot from tripod height, and TLS software exports the
merged stations voxel-subsampled. A refinement that pairs the complete model with such a scan
drifts towards the stations; this test scans robots standing on a floor that way and asks for the
mean error per axis, over the instances, to be below 1 mm.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize
from plugins.lib import clouds as ops
from plugins.preprocess.preprocess import PreprocessConfig, preprocess

from ..conftest import robot_like_mesh

# Six robots in two rows, two stations at tripod height in front of and behind the rows.
LAYOUT = ((0.0, 0.0, 0.3), (1.8, 0.2, 2.1), (3.6, -0.1, -1.9), (0.2, 2.4, 1.0), (2.0, 2.6, -0.6), (3.8, 2.3, 2.8))
STATIONS = ((1.9, -3.0, 1.6), (1.7, 5.4, 1.7))


def _tls_scan(mesh, poses, rng, step_deg=0.12, noise=0.003, export_voxel=0.01) -> np.ndarray:
    """Ray-cast ``poses`` of ``mesh`` on a floor from STATIONS: (N, 3) float64 world points.

    Range noise is Gaussian along each beam (symmetric); the merged stations are exported on a
    1 cm voxel grid (the centroid of each voxel), as TLS software does.
    """
    scene = o3d.t.geometry.RaycastingScene()
    for pose in poses:
        vertices = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    floor = trimesh.creation.box(extents=(12.0, 12.0, 0.02), transform=make_transform(np.eye(3), (2.0, 1.2, -0.01)))
    scene.add_triangles(o3d.core.Tensor(np.asarray(floor.vertices, np.float32)), o3d.core.Tensor(np.asarray(floor.faces, np.uint32)))
    chunks = []
    for station in np.asarray(STATIONS):
        azimuth, elevation = np.meshgrid(np.radians(np.arange(0.0, 360.0, step_deg)),
                                         np.radians(np.arange(-45.0, 30.0, step_deg)), indexing="ij")
        directions = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                               np.sin(elevation)], axis=-1).reshape(-1, 3)
        rays = np.concatenate([np.broadcast_to(station, directions.shape), directions], axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().astype(np.float64)
        seen = np.isfinite(hit) & (hit < 8.0)
        ranges = hit[seen] + rng.normal(0.0, noise, seen.sum())
        chunks.append(station + directions[seen] * ranges[:, None])
    return ops.voxel_downsample(np.concatenate(chunks), export_voxel)[0]


@pytest.fixture(scope="module")
def tls_cell():
    rng = np.random.default_rng(7)
    mesh = robot_like_mesh()
    poses = np.stack([make_transform(yaw_rotation(yaw), (x, y, 0.0)) for x, y, yaw in LAYOUT])
    points = _tls_scan(mesh, poses, rng)
    origin = points.mean(axis=0)
    scene = PointCloud((points - origin).astype(np.float32), origin=origin)
    clouds = preprocess(PreprocessConfig(), scene=scene, model=mesh)
    # Hypotheses 3 cm and 2 degrees off, as an estimator leaves them.
    starts = []
    for pose in poses:
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        rotation = Rotation.from_rotvec(np.radians(2.0) * axis / np.linalg.norm(axis)).as_matrix()
        starts.append(make_transform(np.eye(3), 0.03 * direction / np.linalg.norm(direction)) @ pose
                      @ make_transform(rotation, np.zeros(3)))
    return clouds, poses, np.stack(starts)


def _errors(clouds, poses, starts, **config):
    hypotheses = InstanceHypotheses(starts, np.ones(len(starts)), np.full(len(starts), 50))
    found = filter_optimize(FilterOptimizeConfig(**config), hypotheses=hypotheses, model=clouds["model_coarse"],
                            scene=clouds["scene_coarse"], model_fine=clouds["model_fine"],
                            scene_fine=clouds["scene_fine"])["registrations"]
    errors = []
    for pose in poses:
        distance = np.linalg.norm(found.transforms[:, :3, 3] - pose[:3, 3], axis=1)
        assert distance.min() < 0.05, "every robot must be found"
        # The error of the base origin in the robot's base frame (z: up through the base).
        errors.append(pose[:3, :3].T @ (found.transforms[distance.argmin(), :3, 3] - pose[:3, 3]))
    return np.array(errors)


def test_refinement_is_unbiased_on_a_one_sided_voxel_exported_scan(tls_cell):
    errors = _errors(*tls_cell)
    assert np.abs(errors.mean(axis=0)).max() < 0.001, f"mean error per axis (mm): {errors.mean(axis=0) * 1000}"
    assert np.median(np.linalg.norm(errors, axis=1)) < 0.003


def test_pairs_from_the_model_are_biased_towards_the_stations(tls_cell):
    """The previous refinement, kept as ``icp_pairs=model_to_scene``: its offset is what the test
    above guards against (if this stops failing the scan no longer exercises the bias)."""
    errors = _errors(*tls_cell, icp_pairs="model_to_scene")
    assert np.abs(errors.mean(axis=0)).max() > 0.002, f"mean error per axis (mm): {errors.mean(axis=0) * 1000}"
