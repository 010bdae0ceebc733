"""Synthetic scans of an articulated robot for the articulate tests and benchmark.

The robot is posed at a random configuration around its home pose, its surface sampled densely
and kept where one of the scanner stations sees it (a ray from the station reaches the point
first), with range noise along the ray; a floor square around it is scanned alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrg_pipeline.geometry import make_transform
from plugins.io.urdf import posed_mesh
from plugins.lib.clouds import estimate_normals, orient_towards_point

# The UR10 home pose the model file is at (plugins/synth/robots.py's mid-task pose).
UR10_HOME = {"shoulder_pan_joint": 0.3, "shoulder_lift_joint": -1.5, "elbow_joint": 0.8,
             "wrist_1_joint": -0.9, "wrist_2_joint": -1.57, "wrist_3_joint": 0.4}
WRISTS = ("wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


@dataclass
class SyntheticScan:
    points: np.ndarray        # (N, 3) float64 world
    normals: np.ndarray       # (N, 3) float64 PCA normals, towards the nearest station
    labels: np.ndarray        # (N,) int64 link index of each robot point, -1 for the floor
    q: np.ndarray             # (A,) float64 the true actuated joints
    pose: np.ndarray          # (4, 4) the true base pose
    prior: np.ndarray         # (4, 4) the perturbed base pose given as the rigid registration


def ur10_model(samples: int = 8000):
    """The UR10 (example-robot-data) read at UR10_HOME; the test is skipped without the package."""
    import pytest

    from plugins.io.urdf import read_urdf_kinematics
    from plugins.synth.robots import BUILTIN_ROBOTS, resolve_urdf

    try:
        path = resolve_urdf(BUILTIN_ROBOTS["ur10"])
    except ValueError as error:
        pytest.skip(str(error))
    return read_urdf_kinematics(str(path), joints=UR10_HOME, name="ur10", samples=samples)


def model_cloud(model, voxel: float = 0.01):
    """The robot at its nominal configuration as the fine model cloud preprocess makes: surface
    samples averaged in ``voxel`` cells, normals outwards."""
    from mrg_pipeline.artefacts import PointCloud
    from plugins.lib.clouds import voxel_downsample
    from plugins.lib.meshes import sample_mesh_surface

    vertices, faces = posed_mesh(model, model.nominal)
    points, _, _ = voxel_downsample(sample_mesh_surface(vertices, faces, 400_000, np.random.default_rng(0)), voxel)
    normals = orient_towards_point(points, estimate_normals(points, 0.03, 30), points.mean(axis=0))
    return PointCloud(points, normals=normals)


def random_configuration(model, rng: np.random.Generator, spread: float = 0.35, wrist_spread: float = 0.7):
    """(A,) actuated values: the nominal ones plus uniform offsets (wrists twice as wide)."""
    names = [model.joint_names[j] for j in model.actuated]
    width = np.array([wrist_spread if n in WRISTS else spread for n in names])
    q = model.nominal[model.actuated] + rng.uniform(-1, 1, len(names)) * width
    return np.clip(q, *model.joint_limits[model.actuated].T)


def scan_robot(model, rng: np.random.Generator, q: np.ndarray | None = None, spacing: float = 0.01,
               noise: float = 0.002, base_error_m: float = 0.03, base_error_deg: float = 2.0,
               stations: int = 2) -> SyntheticScan:
    """A scan of ``model`` at ``q`` (default: random_configuration) at a random base pose."""
    import open3d as o3d

    q = random_configuration(model, rng) if q is None else q
    full = model.nominal.copy()
    full[model.actuated] = q
    vertices, faces = posed_mesh(model, full)
    face_link = model.vertex_link[faces[:, 0]]
    yaw = rng.uniform(-np.pi, np.pi)
    rotation = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    pose = make_transform(rotation, np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0]))
    world = vertices @ pose[:3, :3].T + pose[:3, 3]

    floor = 1.5 * np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) + np.r_[pose[:2, 3], 0]
    floor_faces = np.array([[0, 1, 2], [0, 2, 3]])
    all_vertices = np.vstack([world, floor])
    all_faces = np.vstack([faces, floor_faces + len(world)])
    labels_of_face = np.r_[face_link, [-1, -1]]
    area = 0.5 * np.linalg.norm(np.cross(all_vertices[all_faces[:, 1]] - all_vertices[all_faces[:, 0]],
                                         all_vertices[all_faces[:, 2]] - all_vertices[all_faces[:, 0]]), axis=1)
    count = int(area.sum() / spacing ** 2)
    samples, face_index = _sample(all_vertices, all_faces, area, count, rng)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(all_vertices.astype(np.float32)),
                        o3d.core.Tensor(all_faces.astype(np.uint32)))
    angles = rng.uniform(0, 2 * np.pi) + np.arange(stations) * 2 * np.pi / stations + rng.uniform(-0.4, 0.4, stations)
    centres = pose[:3, 3] + np.c_[3.0 * np.cos(angles), 3.0 * np.sin(angles), np.full(stations, 1.6)]
    seen = np.zeros(len(samples), bool)
    station_of = np.zeros(len(samples), np.int64)
    for index, centre in enumerate(centres):
        rays = samples - centre
        length = np.linalg.norm(rays, axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(np.c_[np.repeat(centre[None], len(samples), 0), rays / length[:, None]]
                                              .astype(np.float32)))["t_hit"].numpy()
        visible = (np.abs(hit - length) < 2e-3) & ~seen
        station_of[visible] = index
        seen |= visible
    points = samples[seen]
    station = centres[station_of[seen]]
    direction = (points - station) / np.linalg.norm(points - station, axis=1, keepdims=True)
    points = points + direction * rng.normal(0, noise, (len(points), 1))
    labels = labels_of_face[face_index[seen]]
    normals = estimate_normals(points, 0.03, 30)
    normals = orient_towards_point(points, normals, pose[:3, 3] + np.array([0, 0, 1.6]))

    axis = rng.normal(size=3)
    error = make_transform(_rotation(axis / np.linalg.norm(axis), np.deg2rad(base_error_deg)),
                           _unit(rng) * base_error_m)
    prior = pose @ error
    return SyntheticScan(points, normals, labels.astype(np.int64), q, pose, prior)


def _sample(vertices, faces, area, count, rng):
    index = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = vertices[faces[index]]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0]), index


def _rotation(axis, angle):
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


