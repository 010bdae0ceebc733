"""preprocess: finite points only, floor gone, labels aligned, unit oriented normals, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import PointCloud, TriangleMesh
from plugins.lib import clouds as ops
from plugins.lib import meshes
from plugins.preprocess.preprocess import PreprocessConfig, preprocess


def test_outputs_are_unit_normal_clouds_in_the_inputs_frames(toy_preprocessed, toy_scene, toy_mesh):
    for name, cloud in toy_preprocessed.items():
        assert len(cloud) > 100, name
        assert cloud.points.dtype == np.float32 and cloud.normals is not None
        np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-4, err_msg=name)
    np.testing.assert_array_equal(toy_preprocessed["scene_coarse"].origin, toy_scene.origin)
    np.testing.assert_array_equal(toy_preprocessed["model_fine"].origin, toy_mesh.origin)
    # The coarse grid really is coarser.
    assert len(toy_preprocessed["scene_coarse"]) < len(toy_preprocessed["scene_fine"]) / 4


def test_non_finite_rows_are_dropped_and_input_untouched(toy_mesh):
    rng = np.random.default_rng(1)
    points = rng.random((3000, 3))
    points[::7] = np.nan
    points[3::11, 1] = np.inf
    scene = PointCloud(points, labels=np.arange(3000) % 3)
    before = scene.points.copy()
    out = preprocess(PreprocessConfig(voxel_size=0.05, fine_voxel_size=0.02, remove_floor=False), scene=scene, model=toy_mesh)
    for name in ("scene_coarse", "scene_fine"):
        assert np.isfinite(out[name].points).all() and np.isfinite(out[name].normals).all()
    np.testing.assert_array_equal(scene.points, before)


def test_floor_is_removed_and_robots_kept(toy_preprocessed, toy_scene):
    raw_floor = (toy_scene.labels == -1) & (np.abs(toy_scene.points[:, 2]) < 0.01)
    assert raw_floor.mean() > 0.3  # the fixture really has a dominant floor
    for name in ("scene_coarse", "scene_fine"):
        cloud = toy_preprocessed[name]
        assert (np.abs(cloud.points[:, 2]) < 0.02).mean() < 0.01, name
        # Every instance survives with most of its raw points' extent.
        for j in range(3):
            assert (cloud.labels == j).sum() > 100, (name, j)


def test_floor_is_kept_when_disabled(toy_mesh, toy_scene):
    out = preprocess(PreprocessConfig(remove_floor=False), scene=toy_scene, model=toy_mesh)
    assert (np.abs(out["scene_coarse"].points[:, 2]) < 0.02).mean() > 0.3


def test_labels_follow_their_points(toy_preprocessed, toy_scene):
    raw_tree = cKDTree(toy_scene.points)
    for name in ("scene_coarse", "scene_fine"):
        cloud = toy_preprocessed[name]
        _, nearest = raw_tree.query(cloud.points, k=1)
        agree = (toy_scene.labels[nearest] == cloud.labels).mean()
        assert agree > 0.97, (name, agree)


def test_voxel_majority_label():
    points = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.03, 0.01, 0.02], [0.51, 0.5, 0.5]])
    labels = np.array([4, 7, 7, -1])
    centroids, _, out = ops.voxel_downsample(points, 0.1, labels=labels)
    order = np.argsort(centroids[:, 0])
    np.testing.assert_array_equal(out[order], [7, -1])
    np.testing.assert_allclose(centroids[order][0], points[:3].mean(axis=0))


def test_normals_point_outwards_on_a_sphere():
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(4000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = 0.5 * direction
    normals = ops.estimate_normals(points, 0.1, 30) * rng.choice([-1.0, 1.0], size=(4000, 1))
    oriented = ops.orient_away_from_local_centroid(points, normals, 64)
    assert (np.einsum("ij,ij->i", oriented, direction) > 0).mean() > 0.99


def test_model_point_cloud_without_faces(toy_scene, toy_mesh):
    rng = np.random.default_rng(0)
    cloud_model = TriangleMesh(meshes.sample_mesh_surface(toy_mesh.vertices, toy_mesh.faces, 60000, rng))
    out = preprocess(PreprocessConfig(), scene=toy_scene, model=cloud_model)
    assert len(out["model_coarse"]) > 300 and out["model_coarse"].normals is not None


def test_deterministic(toy_mesh, toy_scene, toy_preprocessed):
    again = preprocess(PreprocessConfig(), scene=toy_scene, model=toy_mesh)
    for name, cloud in again.items():
        np.testing.assert_array_equal(cloud.points, toy_preprocessed[name].points)
        np.testing.assert_array_equal(cloud.normals, toy_preprocessed[name].normals)


def test_bad_input_names_the_problem(toy_mesh):
    empty = PointCloud(np.full((20, 3), np.nan))
    with pytest.raises(ValueError, match="finite points"):
        preprocess(PreprocessConfig(), scene=empty, model=toy_mesh)
    with pytest.raises(ValueError, match="voxel_size"):
        preprocess(PreprocessConfig(voxel_size=0), scene=PointCloud(np.random.rand(100, 3)), model=toy_mesh)
    with pytest.raises(ValueError, match="orientation"):
        preprocess(PreprocessConfig(orientation="up"), scene=PointCloud(np.random.rand(100, 3)), model=toy_mesh)


def test_viewpoint_orientation_faces_the_scanner_and_model_faces_outwards(toy_mesh, toy_scene):
    viewpoint_world = toy_scene.origin + np.array([1.0, 1.0, 4.0])
    config = PreprocessConfig(orientation="viewpoint", viewpoint_x=float(viewpoint_world[0]),
                              viewpoint_y=float(viewpoint_world[1]), viewpoint_z=float(viewpoint_world[2]))
    out = preprocess(config, scene=toy_scene, model=toy_mesh)
    scene = out["scene_coarse"]
    towards = (viewpoint_world - scene.world_points()).astype(np.float32)
    assert (np.einsum("ij,ij->i", scene.normals, towards) >= 0).all()
    # The toy mesh's outward side: away from the centre of the part a point lies on is hard to
    # state in general, but the top of the base (z ~ 0.14, outside the column) faces up.
    model = out["model_coarse"]
    top_of_base = (np.abs(model.points[:, 2] - 0.14) < 0.01) & (np.linalg.norm(model.points[:, :2], axis=1) > 0.11)
    assert top_of_base.sum() > 5 and (model.normals[top_of_base, 2] > 0.5).mean() > 0.9
