"""Small hand-made scenes for the export_sim and report tests (fast: a box "robot", a few thousand points)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from mrg_pipeline.artefacts import GroundTruth, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.geometry import make_transform, transform_points, yaw_rotation

BOX = np.array([0.4, 0.3, 0.6])  # the "robot": base on z = 0, like a robot's


def _box_mesh() -> trimesh.Trimesh:
    box = trimesh.creation.box(BOX)
    box.apply_translation([0, 0, BOX[2] / 2])
    return box


def box_model(faces: bool = True, name: str = "ur10") -> TriangleMesh:
    box = _box_mesh()
    if faces:
        return TriangleMesh(box.vertices, box.faces, name=name)
    points, _ = trimesh.sample.sample_surface_even(box, 2000, seed=1)
    return TriangleMesh(points, name=name)


# Two instances on a 6 m x 4 m floor; the second one slightly tilted.
POSES = np.array([
    make_transform(yaw_rotation(0.4), [1.0, 1.0, 0.0]),
    make_transform(yaw_rotation(2.5) @ trimesh.transformations.rotation_matrix(0.2, [1, 0, 0])[:3, :3],
                   [4.0, 2.5, 0.05]),
])
# A dense 0.5 m cube of clutter (fixture) standing on the floor at (5, 0.8).
CLUTTER_CENTER = np.array([5.0, 0.8])
CLUTTER_SIZE = 0.5


def floor_points(spacing: float = 0.1) -> np.ndarray:
    """A regular grid on z = 0 over [0, 6] x [0, 4] m."""
    x, y = np.meshgrid(np.arange(0.0, 6.0 + 1e-9, spacing), np.arange(0.0, 4.0 + 1e-9, spacing))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def clutter_points(count: int = 3000, seed: int = 5) -> np.ndarray:
    cube = trimesh.creation.box([CLUTTER_SIZE] * 3)
    points, _ = trimesh.sample.sample_surface(cube, count, seed=seed)
    return points + [CLUTTER_CENTER[0], CLUTTER_CENTER[1], CLUTTER_SIZE / 2]


def instance_points(transform: np.ndarray, count: int = 2000, seed: int = 1) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(_box_mesh(), count, seed=seed)
    return transform_points(transform, points)


def make_scene(origin=(0.0, 0.0, 0.0), colors: bool = False, extra: np.ndarray | None = None) -> PointCloud:
    """Floor + clutter cube + both instances' surfaces (+ ``extra``), world = local + origin."""
    parts = [floor_points(), clutter_points(), instance_points(POSES[0], seed=1), instance_points(POSES[1], seed=2)]
    if extra is not None:
        parts.append(extra)
    local = np.concatenate(parts)
    rgb = np.tile([[90, 100, 110]], (len(local), 1)) if colors else None
    return PointCloud(local, colors=rgb, origin=np.asarray(origin, np.float64))


def make_registrations(transforms=POSES, origin=(0.0, 0.0, 0.0)) -> Registrations:
    transforms = np.array(transforms, np.float64).reshape(-1, 4, 4)
    transforms[:, :3, 3] += origin
    j = len(transforms)
    return Registrations(transforms, np.linspace(0.9, 0.8, j), np.linspace(0.7, 0.6, j), np.full(j, 0.004),
                         np.arange(100, 100 + j))


def make_ground_truth(transforms=POSES, origin=(0.0, 0.0, 0.0)) -> GroundTruth:
    transforms = np.array(transforms, np.float64).reshape(-1, 4, 4)
    transforms[:, :3, 3] += origin
    return GroundTruth(transforms, np.linspace(0.9, 0.5, len(transforms)))


@pytest.fixture
def scenes():
    """The builders above, as one namespace (test modules are imported by path, not as a package)."""
    return SimpleNamespace(
        BOX=BOX, POSES=POSES, CLUTTER_CENTER=CLUTTER_CENTER, CLUTTER_SIZE=CLUTTER_SIZE,
        box_model=box_model, make_scene=make_scene, make_registrations=make_registrations,
        make_ground_truth=make_ground_truth, floor_points=floor_points, instance_points=instance_points,
    )
