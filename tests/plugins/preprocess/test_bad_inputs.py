"""preprocess on inputs that are valid but unkind: duplicated scan points, degenerate model faces."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud, TriangleMesh
from plugins.lib import clouds as ops
from plugins.lib import meshes
from plugins.preprocess.preprocess import PreprocessConfig, preprocess

# Small enough for a fraction of a second per preprocess run on the toy scene.
FAST = dict(voxel_size=0.06, fine_voxel_size=0.03)


@pytest.fixture(scope="module")
def small_scene(toy_scene):
    keep = np.arange(len(toy_scene)) % 4 == 0
    return toy_scene.subset(keep)


def _with_rows(scene: PointCloud, rows: np.ndarray) -> PointCloud:
    return PointCloud(scene.points[rows], labels=scene.labels[rows], origin=scene.origin)


def _duplicated(scene: PointCloud, how: str) -> PointCloud:
    n = len(scene)
    if how == "each point three times":
        return _with_rows(scene, np.repeat(np.arange(n), 3))
    if how == "three copies one after another":
        return _with_rows(scene, np.tile(np.arange(n), 3))
    # Half of the points have an exact copy (overlapping tiles merged), each somewhere after its
    # original: unevenly weighted voxels, unlike whole-scan copies. Originals keep their order: at
    # full resolution preprocess depends on the row order (the point spacing is measured on an
    # evenly spaced subsample), duplicates or not.
    rng = np.random.default_rng(0)
    copies = rng.choice(n, n // 2, replace=False)
    keys = np.r_[np.arange(n), copies + rng.uniform(0.5, n - copies)]
    return _with_rows(scene, np.r_[np.arange(n), copies][np.argsort(keys, kind="stable")])


@pytest.fixture(scope="module")
def clean_outputs(small_scene, toy_mesh):
    cache = {}

    def run(config):
        key = (config.voxel_size, config.fine_voxel_size)
        if key not in cache:
            cache[key] = preprocess(config, scene=small_scene, model=toy_mesh)
        return cache[key]

    return run


@pytest.mark.parametrize("how", ["each point three times", "three copies one after another", "half the points twice"])
@pytest.mark.parametrize("fine_voxel_size", [FAST["fine_voxel_size"], 0.0])
def test_duplicate_points_give_the_same_clouds(small_scene, toy_mesh, clean_outputs, how, fine_voxel_size):
    # fine_voxel_size=0 keeps the full resolution: there duplicates used to make the point spacing 0
    # and every fine normal the (0, 0, 1) fallback of an empty neighbourhood.
    config = PreprocessConfig(voxel_size=FAST["voxel_size"], fine_voxel_size=fine_voxel_size)
    clean = clean_outputs(config)
    duplicated = _duplicated(small_scene, how)
    assert len(duplicated) >= 1.5 * len(small_scene)
    before = duplicated.points.copy()
    out = preprocess(config, scene=duplicated, model=toy_mesh)
    np.testing.assert_array_equal(duplicated.points, before)
    for name in ("scene_coarse", "scene_fine"):
        assert np.isfinite(out[name].normals).all(), name
        np.testing.assert_allclose(np.linalg.norm(out[name].normals, axis=1), 1.0, atol=1e-4, err_msg=name)
        # Exactly the clouds of the scan without its duplicates, not merely close.
        for field in ("points", "normals", "labels"):
            np.testing.assert_array_equal(getattr(out[name], field), getattr(clean[name], field), err_msg=name)


def test_duplicated_model_cloud(toy_mesh, small_scene):
    rng = np.random.default_rng(0)
    samples = meshes.sample_mesh_surface(toy_mesh.vertices, toy_mesh.faces, 20000, rng)
    config = PreprocessConfig(**FAST)
    clean = preprocess(config, scene=small_scene, model=TriangleMesh(samples))
    out = preprocess(config, scene=small_scene, model=TriangleMesh(np.repeat(samples, 2, axis=0)))
    for name in ("model_coarse", "model_fine"):
        assert np.isfinite(out[name].normals).all()
        np.testing.assert_array_equal(out[name].points, clean[name].points)


def test_unique_rows_keeps_first_occurrences_in_order():
    points = np.array([[1, 2, 3], [0, 0, 0], [1, 2, 3], [-0.0, 0, 0], [4, 5, 6], [0, 0, 0]], np.float32)
    np.testing.assert_array_equal(ops.unique_rows(points), [0, 1, 4])  # -0.0 equals 0.0
    distinct = np.random.default_rng(0).random((1000, 3))
    np.testing.assert_array_equal(ops.unique_rows(distinct), np.arange(1000))


def test_point_resolution_ignores_exact_duplicates():
    grid = np.stack(np.meshgrid(np.arange(20), np.arange(20), [0.0]), -1).reshape(-1, 3) * 0.01
    assert ops.point_resolution(np.repeat(grid, 3, axis=0)) == pytest.approx(0.01)
    assert ops.point_resolution(np.ones((5, 3))) == 0.0


def test_degenerate_model_faces_get_no_samples(toy_mesh, small_scene):
    """A mesh that did not come through the io readers may still hold degenerate faces."""
    vertices = np.vstack([toy_mesh.vertices, [[0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    extra = len(toy_mesh.vertices)
    faces = np.vstack([toy_mesh.faces, [[extra, extra + 1, extra + 2], [0, 0, 1], [5, 5, 5]]])
    broken = TriangleMesh(vertices, faces, name="toy_arm")
    rng = np.random.default_rng(0)
    samples = meshes.sample_mesh_surface(broken.vertices, broken.faces, 5000, rng)
    assert np.isfinite(samples).all()
    clean_area = meshes.mesh_area(toy_mesh.vertices, toy_mesh.faces)
    assert meshes.mesh_area(broken.vertices, broken.faces) == pytest.approx(clean_area)
    # The degenerate faces sit on a line y = z = 0 beside the arm: no sample may land on it.
    on_line = (np.abs(samples[:, 1]) < 1e-9) & (np.abs(samples[:, 2]) < 1e-9)
    assert not on_line.any()
    for orientation in ("centroid", "viewpoint"):  # viewpoint orients by the mesh's face normals
        out = preprocess(PreprocessConfig(orientation=orientation, **FAST), scene=small_scene, model=broken)
        for name in ("model_coarse", "model_fine"):
            assert np.isfinite(out[name].points).all() and np.isfinite(out[name].normals).all()


def test_all_degenerate_model_faces_are_a_clear_error(small_scene):
    line = TriangleMesh(np.array([[0, 0, 0], [0.5, 0, 0], [1, 0, 0]]), np.array([[0, 1, 2], [0, 0, 1]]))
    with pytest.raises(ValueError, match="all 2 faces of the model mesh are degenerate"):
        preprocess(PreprocessConfig(**FAST), scene=small_scene, model=line)
    with pytest.raises(ValueError, match="zero surface area"):
        meshes.sample_mesh_surface(line.vertices, line.faces, 10, np.random.default_rng(0))


def test_non_finite_model_vertices_do_not_poison_the_sampling():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0]])
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    samples = meshes.sample_mesh_surface(vertices, faces, 500, np.random.default_rng(0))
    assert np.isfinite(samples).all() and meshes.mesh_area(vertices, faces) == pytest.approx(0.5)
