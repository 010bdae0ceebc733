"""Triangle-mesh helpers shared by the stages and the synthetic data: face areas, area-uniform
surface sampling and decimation. Plain numpy arrays in and out: vertices (V, 3) float, faces (F, 3) int."""

from __future__ import annotations

import numpy as np


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 area (m^2) of every face; 0 for degenerate faces and for faces with a non-finite corner."""
    triangles = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64).reshape(-1, 3)]
    with np.errstate(invalid="ignore"):
        areas = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]),
                                     axis=1)
    return np.where(np.isfinite(areas), areas, 0.0)


def surface_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The faces with a positive finite area (a mesh may still hold degenerate ones when it did not
    come through the io readers, which drop them)."""
    faces = np.asarray(faces).reshape(-1, 3)
    return faces[triangle_areas(vertices, faces) > 0]


def sample_mesh_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points uniformly over the mesh surface (area-weighted triangles, uniform barycentrics).

    Degenerate faces get no samples. Returns (count, 3) float64 in the vertices' frame.
    """
    faces = np.asarray(faces).reshape(-1, 3)
    triangles = np.asarray(vertices, np.float64)[faces]
    areas = triangle_areas(vertices, faces)
    total = areas.sum()
    if not total > 0:
        raise ValueError("model mesh has zero surface area (every face is degenerate); repair the model mesh "
                         "or give the model as a point cloud")
    chosen = rng.choice(len(faces), size=count, p=areas / total)
    u, v = rng.random(count), rng.random(count)
    # Reflect samples from the far half of the unit square back into the triangle.
    outside = u + v > 1
    u, v = np.where(outside, 1 - u, u), np.where(outside, 1 - v, v)
    t = triangles[chosen]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def mesh_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total surface area (m^2) of a triangle mesh (degenerate faces add nothing)."""
    return float(triangle_areas(vertices, faces).sum())


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with coincident vertices (1e-6) merged, at most ``max_faces`` faces (quadric
    decimation), no degenerate faces and no unreferenced vertices.

    Returns (V', 3) float64 vertices and (F', 3) int64 faces."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces.astype(np.int32))
    )
    mesh = mesh.merge_close_vertices(1e-6)
    if len(mesh.triangles) > max_faces:
        mesh = mesh.simplify_quadric_decimation(max_faces)
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.triangles, np.int64)
