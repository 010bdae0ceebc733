"""Bad user files the readers must clean or refuse clearly: broken mesh faces, scan attributes
(colours, normals) present, absent or malformed, and ragged text files."""

from __future__ import annotations

import hashlib
import logging

import numpy as np
import open3d as o3d
import pytest
import trimesh

from mrg_pipeline.artefacts import PointCloud, TriangleMesh
from plugins.io.inputs import InputConfig, load_inputs
from plugins.io.readers import InputError, read_model, read_scene
from plugins.lib import clouds as ops
from plugins.lib import meshes

MESH_SUFFIXES = [".stl", ".obj", ".ply", ".off", ".glb"]


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _box():
    return trimesh.creation.box(extents=(0.4, 0.3, 1.2))


def _broken_box():
    """The 12-face box plus what CAD exports get wrong: a face with a repeated index, a face on
    three collinear points, a face on one point, three faces repeated verbatim and two repeated
    with the opposite winding."""
    box = _box()
    vertices = np.vstack([box.vertices, [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]])
    faces = np.vstack([box.faces, [[0, 0, 1], [8, 9, 10], [2, 2, 2]], box.faces[:3], box.faces[:2, ::-1]])
    return box, vertices, faces


def _scan_points(n=30000, seed=0):
    return np.random.default_rng(seed).uniform([-3, -3, 0], [3, 3, 2], size=(n, 3))


@pytest.mark.parametrize("suffix", MESH_SUFFIXES)
def test_degenerate_and_duplicate_faces_are_dropped(tmp_path, suffix, caplog):
    box, vertices, faces = _broken_box()
    path = tmp_path / f"model{suffix}"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    before = _digest(path)
    with caplog.at_level(logging.WARNING, logger="plugins.io.readers"):
        mesh = read_model(str(path))
    assert _digest(path) == before
    # The clean box survives whole, so the model still has all of its surface, counted once.
    assert len(mesh.faces) == 12
    area = meshes.mesh_area(mesh.vertices, mesh.faces)
    assert area == pytest.approx(box.area, rel=1e-6)  # STL, PLY and glTF store float32
    assert "dropped 3 degenerate and 5 duplicated faces" in caplog.text and str(path) in caplog.text


def test_non_manifold_faces_are_kept(tmp_path):
    # Three fins on one edge: legitimate CAD (sheet parts), and sampling needs no manifold.
    vertices = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, -1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    path = tmp_path / "fins.obj"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    mesh = read_model(str(path))
    assert len(mesh.faces) == 3


def test_all_degenerate_faces_name_the_file(tmp_path):
    vertices = np.array([[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    path = tmp_path / "flat model.ply"
    trimesh.Trimesh(vertices, np.array([[0, 1, 2], [3, 3, 0]]), process=False).export(path)
    with pytest.raises(InputError, match="all 2 faces are degenerate") as error:
        read_model(str(path))
    assert str(path) in str(error.value) and "point cloud" in str(error.value)


def test_face_index_out_of_range_names_the_file(tmp_path):
    # trimesh accepts this PLY and TriangleMesh would reject it without naming any file.
    path = tmp_path / "model.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
                    "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n")
    with pytest.raises(InputError, match="face 1 refers to vertex 7 but the file holds 3 vertices") as error:
        read_model(str(path))
    assert str(path) in str(error.value)


def test_broken_mesh_still_loads_and_samples(tmp_path):
    """Through load_inputs the cleaned model samples without zero-area division or NaN."""
    _, vertices, faces = _broken_box()
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "model.stl")
    scan = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_scan_points()))
    o3d.io.write_point_cloud(str(tmp_path / "scan.ply"), scan)
    model = load_inputs(InputConfig(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model.stl")))["model"]
    assert isinstance(model, TriangleMesh) and len(model.faces) == 12
    samples = meshes.sample_mesh_surface(model.vertices, model.faces, 2000, np.random.default_rng(0))
    assert np.isfinite(samples).all()


def test_meshed_scan_with_degenerate_faces_reads_its_vertices(tmp_path):
    # A meshed scan's faces are not used, so broken faces must not stop the scan from loading.
    vertices = _scan_points(50)
    path = tmp_path / "scan.ply"
    trimesh.Trimesh(vertices, np.array([[0, 0, 1], [2, 2, 2]]), process=False).export(path)
    np.testing.assert_allclose(read_scene(str(path)).points, vertices, atol=1e-6)


# ---- scan attributes -------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
@pytest.mark.parametrize("with_colors", [True, False])
def test_binary_scans_with_and_without_colours(tmp_path, suffix, with_colors):
    points = _scan_points()
    rng = np.random.default_rng(1)
    colors = rng.integers(0, 256, size=(len(points), 3))
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.normals = o3d.utility.Vector3dVector(normals)
    if with_colors:
        cloud.colors = o3d.utility.Vector3dVector(colors / 255.0)
    path = tmp_path / f"scan{suffix}"
    o3d.io.write_point_cloud(str(path), cloud)
    before = _digest(path)
    loaded = read_scene(str(path))
    assert _digest(path) == before
    if with_colors:
        np.testing.assert_array_equal(loaded.colors, colors)
    else:
        assert loaded.colors is None
    np.testing.assert_allclose(loaded.normals, normals, atol=1e-6)
    scene = load_inputs(InputConfig(scene=str(path), model=str(_write_box(tmp_path))))["scene"]
    assert len(scene.normals) == len(scene) and (scene.colors is None) != with_colors


def _write_box(tmp_path):
    path = tmp_path / "model.stl"
    if not path.exists():
        _box().export(path)
    return path


def _write_table(path, table, fmt="%.6f"):
    np.savetxt(path, table, fmt=fmt)
    return path


@pytest.mark.parametrize("suffix", [".xyz", ".txt"])
def test_text_scan_with_normals_columns(tmp_path, suffix):
    points = _scan_points(500)
    normals = np.random.default_rng(2).normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    path = _write_table(tmp_path / f"scan{suffix}", np.hstack([points, normals]))
    loaded = read_scene(str(path))
    # Normals are not colours: before, a .txt whose normals all happened to be >= 0 gave near-black colours.
    assert loaded.colors is None
    np.testing.assert_allclose(loaded.normals, normals, atol=1e-5)
    np.testing.assert_allclose(loaded.points, points, atol=1e-6)


def test_non_negative_normals_are_not_colours(tmp_path):
    # Axis-aligned unit normals (a box-shaped room) are all 0s and 1s: valid as 0-255 too.
    points = _scan_points(300)
    normals = np.eye(3)[np.arange(300) % 3]
    loaded = read_scene(str(_write_table(tmp_path / "room.txt", np.hstack([points, normals]))))
    assert loaded.colors is None
    np.testing.assert_array_equal(loaded.normals, normals)


@pytest.mark.parametrize("suffix", [".xyz", ".txt"])
def test_text_scan_with_rgb_columns(tmp_path, suffix):
    points = _scan_points(500)
    colors = np.random.default_rng(3).integers(0, 256, size=(500, 3))
    path = tmp_path / f"scan{suffix}"
    path.write_text("\n".join(" ".join([*(f"{v:.6f}" for v in p), *(str(c) for c in rgb)])
                              for p, rgb in zip(points, colors)))
    loaded = read_scene(str(path))
    np.testing.assert_array_equal(loaded.colors, colors)
    assert loaded.normals is None


def test_text_scan_with_fractional_colours_and_normals(tmp_path):
    # open3d and several exporters write colours as 0-1 floats; rounding them to 0/1 gave black.
    points = _scan_points(400)
    rng = np.random.default_rng(4)
    colors = rng.integers(0, 256, size=(400, 3))
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    path = _write_table(tmp_path / "scan.txt", np.hstack([points, colors / 255.0, normals]), fmt="%.7f")
    loaded = read_scene(str(path))
    np.testing.assert_array_equal(loaded.colors, colors)
    np.testing.assert_allclose(loaded.normals, normals, atol=1e-6)


def test_pts_sections_and_intensity_column(tmp_path):
    # A PTS file is sections, each after its point count: x y z intensity r g b.
    points = _scan_points(20)
    colors = np.random.default_rng(5).integers(0, 256, size=(20, 3))
    lines = []
    for part in (slice(0, 12), slice(12, 20)):
        lines.append(str(len(points[part])))
        lines += [" ".join([*(f"{v:.6f}" for v in p), "-1200", *(str(c) for c in rgb)])
                  for p, rgb in zip(points[part], colors[part])]
    path = tmp_path / "scan.pts"
    path.write_text("\n".join(lines))
    loaded = read_scene(str(path))
    np.testing.assert_allclose(loaded.points, points, atol=1e-6)
    np.testing.assert_array_equal(loaded.colors, colors)


@pytest.mark.parametrize("bad_line, found", [
    ("0.5 0.5 0.5 10", "has 4 values where line 2 has 6"),   # a dropped column shifts colours
    ("0.5 0.5", "needs at least x y z, found 2"),             # a cut-off line
    ("0.5 0.5 0.5 1 2 3 0.7 0.7 0.7", "has 9 values where line 2 has 6"),  # a lost line break
])
def test_ragged_text_scans_name_file_and_line(tmp_path, bad_line, found):
    rows = [" ".join(f"{v:.4f}" for v in row) + " 10 20 30" for row in _scan_points(10)]
    rows.insert(6, bad_line)
    path = tmp_path / "ragged scan.txt"
    path.write_text("# exported by hand\n" + "\n".join(rows) + "\n")
    before = _digest(path)
    with pytest.raises(InputError, match=found) as error:
        read_scene(str(path))
    message = str(error.value)
    assert str(path) in message and "line 8" in message  # 1-based, counting the comment line
    assert _digest(path) == before


def test_text_header_line_is_named(tmp_path):
    path = tmp_path / "scan.txt"
    path.write_text("1 2 3\nx y z\n4 5 6\n")
    with pytest.raises(InputError, match="line 2 has a non-numeric value"):
        read_scene(str(path))
    path.write_text("//X,Y,Z\n1,2,3\n4,5,6\n7,8,9\n")  # CloudCompare's commented header
    assert read_scene(str(path)).points.shape == (3, 3)


# ---- PointCloud validation -------------------------------------------------------------------

def test_point_cloud_refuses_attributes_of_the_wrong_length():
    points = np.zeros((10, 3))
    with pytest.raises(ValueError, match=r"PointCloud.normals has 9 rows but PointCloud has 10"):
        PointCloud(points, normals=np.zeros((9, 3)))
    with pytest.raises(ValueError, match=r"PointCloud.normals must have shape \(N, 3\)"):
        PointCloud(points, normals=np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"PointCloud.colors has 11 rows"):
        PointCloud(points, colors=np.zeros((11, 3), np.uint8))
    with pytest.raises(ValueError, match=r"PointCloud.labels has 3 rows"):
        PointCloud(points, labels=np.zeros(3))


def test_point_cloud_refuses_colours_a_uint8_cast_would_wreck():
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="multiply them by 255"):
        PointCloud(points, colors=np.full((4, 3), 0.5))
    with pytest.raises(ValueError, match="0-255"):
        PointCloud(points, colors=np.full((4, 3), 65535))
    with pytest.raises(ValueError, match="0-255"):
        PointCloud(points, colors=np.full((4, 3), np.nan))
    # Whole numbers in any numeric dtype are colours already.
    cloud = PointCloud(points, colors=np.array([[0, 128, 255]] * 4, dtype=np.float64))
    assert cloud.colors.dtype == np.uint8 and cloud.colors[0].tolist() == [0, 128, 255]
