"""Small synthetic fixtures for the registration stages: a robot-like mesh, instances at known
poses, sampled with noise on a floor with clutter, in a georeferenced frame.

The helpers are plain functions (usable from a shell) and the fixtures wrap them; the expensive
ones are session-scoped so the suite runs each preprocessing once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from mrg_pipeline.artefacts import PointCloud, TriangleMesh
from mrg_pipeline.geometry import make_transform, yaw_rotation

# A georeferenced frame (like a surveyed cell): local float32 points, world = points + origin.
SCENE_ORIGIN = np.array([512_000.0, 5_400_000.0, 100.0])
# The fixture instances: (x, y, yaw) on the floor, world frame relative to SCENE_ORIGIN.
INSTANCE_LAYOUT = ((0.0, 0.0, 0.3), (2.2, 0.4, 2.1), (0.8, 2.3, -1.9))


def robot_like_mesh() -> TriangleMesh:
    """An asymmetric arm (~1.1 m tall) of cylinders and boxes: base, column, shoulder, upper
    arm, forearm, wrist and a tool; z up, base on z = 0. No rotational symmetry, so its pose is unique."""

    def box(extents, centre):
        return trimesh.creation.box(extents=extents, transform=make_transform(np.eye(3), centre))

    def cylinder(radius, start, end):
        return trimesh.creation.cylinder(radius=radius, segment=np.array([start, end], dtype=float), sections=24)

    parts = [
        cylinder(0.16, (0, 0, 0), (0, 0, 0.14)),               # base
        cylinder(0.08, (0, 0, 0.14), (0, 0, 0.62)),            # column
        box((0.22, 0.18, 0.16), (0.04, 0.0, 0.70)),            # shoulder
        box((0.56, 0.10, 0.10), (0.38, 0.12, 0.74)),           # upper arm, offset sideways
        cylinder(0.06, (0.66, 0.12, 0.74), (0.66, 0.12, 1.10)),  # elbow column up
        box((0.34, 0.08, 0.08), (0.50, 0.12, 1.12)),           # forearm, back over the base
        cylinder(0.045, (0.33, 0.12, 1.12), (0.33, -0.10, 1.12)),  # wrist
        box((0.06, 0.10, 0.16), (0.33, -0.14, 1.04)),          # tool
    ]
    mesh = trimesh.util.concatenate(parts)
    return TriangleMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), name="toy_arm")


def instance_poses(layout=INSTANCE_LAYOUT) -> np.ndarray:
    """(J, 4, 4) world-frame model-to-scene poses for ``layout`` (x, y, yaw) around SCENE_ORIGIN."""
    return np.stack([make_transform(yaw_rotation(yaw), SCENE_ORIGIN + np.array([x, y, 0.0])) for x, y, yaw in layout])


def sample_surface(mesh: TriangleMesh, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Points uniformly on the mesh surface, about one per spacing^2 of area. (N, 3) float64."""
    tri = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
    count = int(tri.area / spacing**2)
    points, _ = trimesh.sample.sample_surface(tri, count, seed=int(rng.integers(2**31)))
    return np.asarray(points, dtype=np.float64)


def make_scene(
    mesh: TriangleMesh,
    poses: np.ndarray,
    seed: int = 0,
    spacing: float = 0.008,
    noise: float = 0.002,
    floor: bool = True,
    clutter: bool = True,
    visible: str = "top",
) -> PointCloud:
    """A scan-like cloud of the instances at ``poses`` (world) with a floor and two clutter boxes.

    labels: instance index j for points of instance j, -1 for floor and clutter. ``visible``:
    "top" keeps only surfaces facing up or sideways toward +x+y (a partial view, like a scan
    from above one side), "all" keeps every surface. Points relative to SCENE_ORIGIN.
    """
    rng = np.random.default_rng(seed)
    tri = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
    chunks, labels = [], []
    view = np.array([0.5, 0.6, 1.0]) / np.linalg.norm([0.5, 0.6, 1.0])
    for j, pose in enumerate(poses):
        points, faces = trimesh.sample.sample_surface(tri, int(tri.area / spacing**2), seed=int(rng.integers(2**31)))
        normals = tri.face_normals[faces]
        world_normals = normals @ pose[:3, :3].T
        if visible == "top":
            keep = world_normals @ view > -0.2
            points = points[keep]
        world = np.asarray(points) @ pose[:3, :3].T + pose[:3, 3] - SCENE_ORIGIN
        chunks.append(world)
        labels.append(np.full(len(world), j))
    if floor:
        centre = np.mean([p[:3, 3] - SCENE_ORIGIN for p in poses], axis=0)
        side = 5.0
        count = int(side * side / spacing**2 / 4)  # sparser floor: a scan sees it at grazing angles
        xy = centre[:2] + (rng.random((count, 2)) - 0.5) * side
        chunks.append(np.column_stack([xy, np.zeros(count)]))
        labels.append(np.full(count, -1))
    if clutter:
        centre = np.mean([p[:3, 3] - SCENE_ORIGIN for p in poses], axis=0)
        for (x, y), extents in (((-1.3, 1.5), (0.6, 0.4, 0.8)), ((2.4, 2.2), (0.9, 0.5, 0.5))):
            box = trimesh.creation.box(extents=extents)
            pts, _ = trimesh.sample.sample_surface(box, int(box.area / spacing**2), seed=int(rng.integers(2**31)))
            chunks.append(np.asarray(pts) + [centre[0] + x, centre[1] + y, extents[2] / 2])
            labels.append(np.full(len(pts), -1))
    points = np.concatenate(chunks)
    points = points + rng.normal(0.0, noise, points.shape)
    return PointCloud(points, labels=np.concatenate(labels), origin=SCENE_ORIGIN.copy())


@pytest.fixture(scope="session")
def toy_mesh() -> TriangleMesh:
    return robot_like_mesh()


@pytest.fixture(scope="session")
def toy_poses() -> np.ndarray:
    return instance_poses()


@pytest.fixture(scope="session")
def toy_scene(toy_mesh, toy_poses) -> PointCloud:
    return make_scene(toy_mesh, toy_poses)


@pytest.fixture(scope="session")
def toy_preprocessed(toy_mesh, toy_scene) -> dict:
    """preprocess outputs (default config) for the three-instance toy scene."""
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess

    return preprocess(PreprocessConfig(), scene=toy_scene, model=toy_mesh)


def _pose_errors(estimated: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, G) translation errors (m) and rotation errors (deg) between two sets of poses."""
    from mrg_pipeline.geometry import rotation_error_deg

    te = np.linalg.norm(estimated[:, None, :3, 3] - truth[None, :, :3, 3], axis=-1)
    re = rotation_error_deg(estimated[:, None, :3, :3], truth[None, :, :3, :3])
    return te, re


@pytest.fixture(scope="session")
def pose_errors():
    """pose_errors(estimated (E, 4, 4), truth (G, 4, 4)) -> (E, G) metres, (E, G) degrees."""
    return _pose_errors


def code_hash_with_edited(monkeypatch, stage_name: str, edited: Path | None) -> str:
    """``stage_name``'s code hash as if ``edited`` (a source file) had one more line."""
    from mrg_pipeline import registry as engine

    return _hash_with_edited(monkeypatch, edited, lambda: engine.REGISTRY.get(stage_name).code_hash)


def module_code_hash_with_edited(monkeypatch, module_name: str, edited: Path | None) -> str:
    """``registry.module_code_hash(module_name)`` as if ``edited`` (a source file) had one more line."""
    from mrg_pipeline import registry as engine

    return _hash_with_edited(monkeypatch, edited, lambda: engine.module_code_hash(module_name))


def _hash_with_edited(monkeypatch, edited: Path | None, code_hash_of) -> str:
    from mrg_pipeline import registry as engine

    read_bytes = Path.read_bytes

    def patched(path: Path) -> bytes:
        text = read_bytes(path)
        return text + b"\n# edited\n" if edited is not None and path.resolve() == edited else text

    with monkeypatch.context() as patch:
        patch.setattr(Path, "read_bytes", patched)
        engine._CODE_HASHES.clear()
        engine._imports_of.cache_clear()
        code_hash = code_hash_of()
    engine._CODE_HASHES.clear()
    engine._imports_of.cache_clear()
    return code_hash
