"""load_inputs and the readers: every supported format, and every bad input answered clearly."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import open3d as o3d
import pytest
import trimesh

from plugins.io.inputs import InputConfig, load_inputs
from plugins.io.readers import InputError, read_model, read_poses, read_scene


def _box_mesh(path, scale=1.0):
    mesh = trimesh.creation.box(extents=(0.4 * scale, 0.3 * scale, 1.2 * scale))
    mesh.export(path)
    return mesh


def _scene_points(n=30000, seed=0, extent=6.0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-extent / 2, -extent / 2, 0], [extent / 2, extent / 2, 2.0], size=(n, 3))


def _write_ply(path, points, colors=None):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(colors / 255.0)
    o3d.io.write_point_cloud(str(path), cloud)


def _run(**fields):
    return load_inputs(InputConfig(**fields))


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".txt", ".pts"])
def test_point_formats_roundtrip(tmp_path, suffix):
    points = _scene_points()
    path = tmp_path / f"scan{suffix}"
    if suffix in (".ply", ".pcd"):
        _write_ply(path, points) if suffix == ".ply" else o3d.io.write_point_cloud(
            str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    else:
        header = f"{len(points)}\n" if suffix == ".pts" else ""
        path.write_text(header + "\n".join(" ".join(f"{v:.6f}" for v in row) for row in points))
    loaded = read_scene(str(path))
    np.testing.assert_allclose(loaded.points, points, atol=1e-5)


def test_las_and_e57(tmp_path):
    laspy = pytest.importorskip("laspy")
    pye57 = pytest.importorskip("pye57")
    points = _scene_points() + [5.0e5, 4.2e6, 100.0]  # georeferenced, as surveys are
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [0.0001] * 3
    header.offsets = points.min(axis=0)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.write(str(tmp_path / "scan.las"))
    np.testing.assert_allclose(read_scene(str(tmp_path / "scan.las")).points, points, atol=2e-4)

    e57 = pye57.E57(str(tmp_path / "scan.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": points[:, 0], "cartesianY": points[:, 1], "cartesianZ": points[:, 2]})
    e57.close()
    np.testing.assert_allclose(read_scene(str(tmp_path / "scan.e57")).points, points, atol=1e-6)


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".glb", ".off"])
def test_mesh_formats(tmp_path, suffix):
    mesh = _box_mesh(tmp_path / f"model{suffix}")
    loaded = read_model(str(tmp_path / f"model{suffix}"))
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(np.sort(loaded.vertices, axis=0)[[0, -1]], np.sort(mesh.vertices, axis=0)[[0, -1]],
                               atol=1e-6)


def test_point_cloud_model_has_no_faces(tmp_path):
    _write_ply(tmp_path / "model.ply", _scene_points(500, extent=1.0))
    assert read_model(str(tmp_path / "model.ply")).faces.shape == (0, 3)


@pytest.mark.parametrize("content, message", [
    (b"", "is empty"),
    (b"this is not a point cloud", "could not be read|not a PLY"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\x00" * 100, "truncated"),
])
def test_bad_scene_files_are_named(tmp_path, content, message):
    path = tmp_path / "bad scan ü.ply"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message) as error:
        read_scene(str(path))
    assert str(path) in str(error.value)


def test_missing_file_and_unsupported_format(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_scene(str(tmp_path / "nope.ply"))
    (tmp_path / "scan.docx").write_bytes(b"x")
    with pytest.raises(InputError, match="unsupported format '.docx'"):
        read_scene(str(tmp_path / "scan.docx"))


def test_truncated_e57_is_named(tmp_path):
    pye57 = pytest.importorskip("pye57")
    points = _scene_points()
    e57 = pye57.E57(str(tmp_path / "scan.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": points[:, 0], "cartesianY": points[:, 1], "cartesianZ": points[:, 2]})
    e57.close()
    data = (tmp_path / "scan.e57").read_bytes()
    (tmp_path / "cut.e57").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cut.e57"):
        read_scene(str(tmp_path / "cut.e57"))


def test_nan_rows_are_dropped_at_load_but_all_nan_is_an_error(tmp_path):
    points = _scene_points()
    points[::10] = np.nan
    _write_ply(tmp_path / "scan.ply", points)
    _box_mesh(tmp_path / "model.stl")
    out = _run(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model.stl"))
    assert len(out["scene"]) == len(points) - len(points[::10]) and np.isfinite(out["scene"].points).all()
    _write_ply(tmp_path / "nan.ply", np.full((50, 3), np.nan))
    with pytest.raises(InputError, match="no finite coordinates"):
        _run(scene=str(tmp_path / "nan.ply"), model=str(tmp_path / "model.stl"))


def test_identical_points_and_flat_model(tmp_path):
    _box_mesh(tmp_path / "model.stl")
    _write_ply(tmp_path / "same.ply", np.ones((100, 3)))
    with pytest.raises(InputError, match="all points are identical"):
        _run(scene=str(tmp_path / "same.ply"), model=str(tmp_path / "model.stl"))


def test_millimetres_are_detected_and_units_convert(tmp_path):
    _write_ply(tmp_path / "scan.ply", _scene_points())
    _box_mesh(tmp_path / "model_mm.stl", scale=1000.0)
    with pytest.raises(InputError, match="input.model_units=mm"):
        _run(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model_mm.stl"))
    out = _run(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model_mm.stl"), model_units="mm")
    extent = np.ptp(out["model"].vertices, axis=0)
    np.testing.assert_allclose(np.sort(extent), [0.3, 0.4, 1.2], atol=1e-6)
    with pytest.raises(InputError, match="input.units='feet'"):
        _run(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model_mm.stl"), units="feet")


def test_model_larger_than_scene(tmp_path):
    _write_ply(tmp_path / "small.ply", _scene_points(extent=0.5) * [1, 1, 0.1])
    _box_mesh(tmp_path / "model.stl", scale=5.0)
    with pytest.raises(InputError, match="larger than the scene"):
        _run(scene=str(tmp_path / "small.ply"), model=str(tmp_path / "model.stl"))


def test_georeferenced_scene_keeps_precision(tmp_path):
    offset = np.array([5.123456e5, 4.2e6, 312.5])
    points = _scene_points() + offset
    _write_ply(tmp_path / "geo.ply", points)
    _box_mesh(tmp_path / "model.stl")
    scene = _run(scene=str(tmp_path / "geo.ply"), model=str(tmp_path / "model.stl"))["scene"]
    assert np.abs(scene.points).max() < 10 and np.abs(scene.origin).max() > 1e5
    np.testing.assert_allclose(scene.world_points(), points, atol=1e-6)


def test_inputs_are_never_modified_and_ground_truth_is_read(tmp_path):
    _write_ply(tmp_path / "scan.ply", _scene_points())
    _box_mesh(tmp_path / "model.stl")
    transforms = [np.eye(4).tolist()]
    (tmp_path / "gt.json").write_text(json.dumps({"instances": [{"T": transforms[0], "score": 1.0}]}))
    digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir()}
    out = _run(scene=str(tmp_path / "scan.ply"), model=str(tmp_path / "model.stl"),
               ground_truth=str(tmp_path / "gt.json"), model_name="box")
    assert out["model"].name == "box" and out["ground_truth"].known and len(out["ground_truth"]) == 1
    assert digests == {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir()}


def test_only_one_of_scene_and_model(tmp_path):
    with pytest.raises(InputError, match="input.model is not set"):
        _run(scene=str(tmp_path / "scan.ply"))


def test_bad_ground_truth_file(tmp_path):
    (tmp_path / "gt.json").write_text('{"poses": []}')
    with pytest.raises(InputError, match="instances.json schema"):
        read_poses(str(tmp_path / "gt.json"))


def test_laz(tmp_path):
    laspy = pytest.importorskip("laspy")
    points = _scene_points()
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [0.0001] * 3
    header.offsets = points.min(axis=0)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.write(str(tmp_path / "scan.laz"))
    np.testing.assert_allclose(read_scene(str(tmp_path / "scan.laz")).points, points, atol=2e-4)


def test_load_model_reads_one_model_per_node(tmp_path):
    from plugins.io.inputs import ModelConfig, load_model

    path = tmp_path / "bracket arm.stl"
    _box_mesh(path, scale=1000.0)
    before = path.read_bytes()
    model = load_model(ModelConfig(path=str(path), units="mm", name="arm"))["model"]
    assert model.name == "arm" and np.ptp(model.vertices, axis=0).max() < 10
    assert path.read_bytes() == before
    assert load_model(ModelConfig(path=str(path), units="mm"))["model"].name == "bracket_arm"
    with pytest.raises(InputError, match=r"almost certainly in millimetres: set input.model_units=mm"):
        load_model(ModelConfig(path=str(path)))
    with pytest.raises(InputError, match=r"exactly one of path .* and robot"):
        load_model(ModelConfig())
    with pytest.raises(InputError, match=r"exactly one of path"):
        load_model(ModelConfig(path=str(path), robot="ur5"))


def test_a_list_of_models_outside_the_cli_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match=r"input.model is a list.*built for one model"):
        load_inputs(InputConfig(scene="a.ply", model=["a.stl", "b.stl"]))


def test_ground_truth_naming_its_models(tmp_path):
    from plugins.io.readers import read_pose_models

    path = tmp_path / "truth.json"
    path.write_text(json.dumps({"instances": [{"T": np.eye(4).tolist(), "model": "ur5"},
                                              {"T": np.eye(4).tolist(), "model": "ur10"}]}))
    assert read_pose_models(str(path)) == ["ur5", "ur10"]
    path.write_text(json.dumps({"instances": [{"T": np.eye(4).tolist(), "model": "ur5"}, {"T": np.eye(4).tolist()}]}))
    assert read_pose_models(str(path)) is None
