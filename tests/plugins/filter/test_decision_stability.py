"""filter_optimize's keep/reject decision does not sit on a knife edge (issue 17, item 8).

A model laid on part of a larger object (a small arm inside a bigger robot, a copy across a
cabinet) overlaps the scan by 0.35-0.6 and has the rest of that object around it. When a fixed
overlap threshold decided such fits alone, harmless input changes (a LAS file with a large offset,
LAZ, the model as a point cloud or with flipped face winding) moved one across it and a false robot
appeared or vanished. The false fits here are rejected at every overlap, the real robots kept,
and the same files written those harmless ways give the same instances.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize
from plugins.lib.explained import max_unexplained_at
from plugins.io.inputs import InputConfig, load_inputs
from plugins.preprocess.preprocess import PreprocessConfig, preprocess

from ..conftest import SCENE_ORIGIN, make_scene, robot_like_mesh

TRUE_LAYOUT = ((0.0, 0.0, 0.3), (2.2, 0.4, 2.1))
# (x, y, yaw, height of the cut): the model's own surface above the cut (seen from the scan's
# side) inside a shell 4 cm out along its normals. The cuts give overlaps of about 0.58, 0.42, 0.37.
FALSE_LAYOUT = ((2.6, -1.8, 0.9, 0.0), (-0.4, 2.2, -2.4, 0.45), (1.4, 2.6, 1.3, 0.7))
VIEW = np.array([0.5, 0.6, 1.0]) / np.linalg.norm([0.5, 0.6, 1.0])


def _pose(x, y, yaw):
    return make_transform(yaw_rotation(yaw), SCENE_ORIGIN + np.array([x, y, 0.0]))


def _larger_object(mesh, pose, cut, rng):
    """(K, 3) points, relative to SCENE_ORIGIN: the part of ``mesh`` above ``cut`` that faces the
    scan, and the whole mesh's surface pushed out by 4 cm (the larger object around it)."""
    tri = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    surface, faces = trimesh.sample.sample_surface(tri, int(tri.area / 0.008**2), seed=int(rng.integers(2**31)))
    normals = tri.face_normals[faces]
    own = surface[(surface[:, 2] >= cut) & (normals @ pose[:3, :3].T @ VIEW > -0.2)]
    points = np.concatenate([own, surface + 0.04 * normals]) @ pose[:3, :3].T + pose[:3, 3] - SCENE_ORIGIN
    return points + rng.normal(0.0, 0.002, points.shape)


@pytest.fixture(scope="module")
def cell():
    """(mesh, scene (N, 3) float64 relative to SCENE_ORIGIN, true poses (2, 4, 4), false poses (3, 4, 4))."""
    rng = np.random.default_rng(11)
    mesh = robot_like_mesh()
    true_poses = np.stack([_pose(*p) for p in TRUE_LAYOUT])
    false_poses = np.stack([_pose(x, y, yaw) for x, y, yaw, _ in FALSE_LAYOUT])
    points = [make_scene(mesh, true_poses, clutter=False).points.astype(np.float64)]
    points += [_larger_object(mesh, pose, cut, rng) for pose, (*_, cut) in zip(false_poses, FALSE_LAYOUT)]
    return mesh, np.concatenate(points), true_poses, false_poses


def _filter(clouds, hypotheses, **config):
    return filter_optimize(FilterOptimizeConfig(**config), hypotheses=InstanceHypotheses(
        hypotheses, np.ones(len(hypotheses)), np.full(len(hypotheses), 50)), model=clouds["model_coarse"],
        scene=clouds["scene_coarse"], model_fine=clouds["model_fine"], scene_fine=clouds["scene_fine"])["registrations"]


def _found(registrations, poses, offset=np.zeros(3)):
    """Which of ``poses`` (world, shifted by ``offset``) a registration lies within 5 cm of."""
    if len(registrations) == 0:
        return ()
    distance = np.linalg.norm(registrations.transforms[None, :, :3, 3] - (poses[:, :3, 3] + offset)[:, None], axis=-1)
    return tuple(int(j) for j in np.flatnonzero(distance.min(axis=1) < 0.05))


def _found_rows(registrations, poses):
    """Rows of ``registrations`` within 5 cm of one of ``poses``."""
    distance = np.linalg.norm(registrations.transforms[:, None, :3, 3] - poses[None, :, :3, 3], axis=-1)
    return np.flatnonzero(distance.min(axis=1) < 0.05)


@pytest.fixture(scope="module")
def clouds(cell):
    mesh, points, _, _ = cell
    return preprocess(PreprocessConfig(), scene=PointCloud(points, origin=SCENE_ORIGIN.copy()), model=mesh)


def test_a_model_on_part_of_a_larger_object_is_rejected_at_any_overlap(cell, clouds):
    _, _, true_poses, false_poses = cell
    everything = _filter(clouds, np.concatenate([true_poses, false_poses]), min_overlap=0.0, min_overlap_explained=0.0)
    overlaps = sorted(everything.overlap[_found_rows(everything, false_poses)])
    # The false fits straddle the overlap a fixed threshold used to decide alone (0.35) ...
    assert overlaps[0] < 0.45 and overlaps[-1] > 0.5, overlaps
    found = _filter(clouds, np.concatenate([true_poses, false_poses]))
    # ... and none of them is kept at the defaults, while both robots are.
    assert _found(found, false_poses) == ()
    assert _found(found, true_poses) == (0, 1)


def test_the_unexplained_bound_rises_with_the_overlap_without_a_step():
    config = FilterOptimizeConfig()
    overlaps = np.linspace(config.min_overlap_explained, 0.99, 200)
    bounds = np.array([max_unexplained_at(o, config) for o in overlaps])
    assert bounds[0] == pytest.approx(config.max_unexplained)
    assert (np.diff(bounds) > 0).all() and np.diff(bounds).max() < 0.02


def _write_variant(directory, points, mesh, variant):
    """The scan and model written as a user might have them: (scene path, model path, world offset)."""
    import laspy

    world = points + SCENE_ORIGIN
    if variant == "ply":
        scene, offset = directory / "scan.ply", np.zeros(3)
        o3d.io.write_point_cloud(str(scene), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(world)))
    else:  # LAS in a projected frame, 0.1 mm steps, another 100 km offset; LAZ at the same frame as the PLY
        offset = np.array([100_000.0, 200_000.0, 30.0]) if variant == "las" else np.zeros(3)
        scene = directory / ("scan.las" if variant == "las" else "scan.laz")
        header = laspy.LasHeader(point_format=3, version="1.2")
        header.offsets, header.scales = np.floor(world.min(axis=0) + offset), np.full(3, 1e-4)
        las = laspy.LasData(header)
        las.x, las.y, las.z = (world + offset).T
        las.write(str(scene))
    tri = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    if variant == "ply":
        model = directory / "model.stl"
        tri.export(model)
    elif variant == "las":  # flipped face winding
        model = directory / "model_flipped.stl"
        trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False).export(model)
    else:  # the model as a point cloud sampled from its surface
        model = directory / "model_points.ply"
        samples, _ = trimesh.sample.sample_surface(tri, int(tri.area / 0.004**2), seed=3)
        o3d.io.write_point_cloud(str(model), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(samples))))
    return str(scene), str(model), offset


@pytest.mark.slow
def test_harmless_input_changes_give_the_same_instances(cell, tmp_path):
    """Three writings of one scan and model: PLY + STL; LAS with a large offset + STL with flipped
    winding; LAZ + the model as a point cloud. Each through load_inputs, preprocess and the
    filter, from the same hypotheses (near the true poses, and on the false objects)."""
    mesh, points, true_poses, false_poses = cell
    rng = np.random.default_rng(2)
    starts = np.concatenate([true_poses, false_poses]).copy()
    starts[:, :3, 3] += rng.normal(0.0, 0.01, (len(starts), 3))
    results = {}
    for variant in ("ply", "las", "laz"):
        directory = tmp_path / variant
        directory.mkdir()
        scene_path, model_path, offset = _write_variant(directory, points, mesh, variant)
        loaded = load_inputs(InputConfig(scene=scene_path, model=model_path))
        clouds = preprocess(PreprocessConfig(), scene=loaded["scene"], model=loaded["model"])
        hypotheses = starts.copy()
        hypotheses[:, :3, 3] += offset
        found = _filter(clouds, hypotheses)
        results[variant] = (_found(found, true_poses, offset), _found(found, false_poses, offset), len(found))
    assert len(set(results.values())) == 1, results
    assert results["ply"] == ((0, 1), (), 2), results
