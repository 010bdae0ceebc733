"""export_scene: instances.json / instances.csv / scene.glb / residual.ply on hand-made scenes."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pygltflib
import pytest
import trimesh

from mrg_pipeline.artefacts import Articulations, FileBundle, KinematicModel, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from mrg_pipeline.geometry import make_transform, quaternion_to_rotation, transform_points
from mrg_pipeline.registry import REGISTRY
from plugins.export.scene import CSV_COLUMNS, ExportConfig, export_scene, model_sample_points, residual_mask

EXTENTS = np.array([0.4, 0.3, 0.6])  # a box "robot": big enough for 5 mm sampling to matter


def rotation_xyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), radians."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def box_model(faces: bool = True) -> TriangleMesh:
    box = trimesh.creation.box(EXTENTS)
    box.apply_translation([0, 0, EXTENTS[2] / 2])  # base on z = 0, like a robot
    if faces:
        return TriangleMesh(box.vertices, box.faces, name="ur10")
    points, _ = trimesh.sample.sample_surface_even(box, 4000, seed=1)
    return TriangleMesh(points, name="ur10")


POSES = [
    make_transform(rotation_xyz(0.0, 0.0, 0.4), [1.0, 2.0, 0.0]),
    make_transform(rotation_xyz(0.2, -0.3, 2.5), [3.5, -1.0, 0.25]),
]


def surface_points(transform: np.ndarray, count: int, seed: int) -> np.ndarray:
    box = trimesh.creation.box(EXTENTS)
    box.apply_translation([0, 0, EXTENTS[2] / 2])
    points, _ = trimesh.sample.sample_surface(box, count, seed=seed)
    return transform_points(transform, points)


CLUTTER = np.array([[6.0, 6.0, 0.0], [6.1, 6.0, 0.0], [-3.0, 0.5, 1.2], [2.0, 0.0, 0.0]])


def make_scene(origin=(0.0, 0.0, 0.0), colors: bool = False) -> tuple[PointCloud, int]:
    """Two boxes at POSES + origin (dense surface samples) plus CLUTTER + origin, stored relative
    to ``origin``; returns the cloud and the clutter count."""
    local = np.concatenate([surface_points(POSES[0], 3000, 1), surface_points(POSES[1], 3000, 2), CLUTTER])
    cloud = PointCloud(local, origin=np.asarray(origin, np.float64),
                       colors=np.tile([[10, 20, 30]], (len(local), 1)) if colors else None)
    return cloud, len(CLUTTER)


def make_registrations(transforms=POSES) -> Registrations:
    j = len(transforms)
    return Registrations(np.array(transforms).reshape(j, 4, 4), np.linspace(0.9, 0.8, j),
                         np.linspace(0.7, 0.6, j), np.full(j, 0.004), np.arange(100, 100 + j))


def run(registrations, scene, model, **config) -> dict[str, bytes]:
    config.setdefault("model_path", "models/ur10.stl")
    result = export_scene(ExportConfig(**config), registrations=registrations, scene=scene, model=model)
    assert set(result) == {"files"} and isinstance(result["files"], FileBundle)
    return result["files"].files


def read_ply(data: bytes) -> tuple[list[str], np.ndarray]:
    """Minimal binary_little_endian PLY reader (vertex element only): header lines, structured array."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0"
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4"}
    fields = [(line.split()[2], types[line.split()[1]]) for line in header if line.startswith("property")]
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    return header, np.frombuffer(data[end:], dtype=fields, count=count)


def test_stage_is_registered_with_its_ports():
    spec = REGISTRY.get("export_scene")
    assert spec.func is export_scene
    assert spec.inputs == {"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
                           "articulations": Articulations, "kinematics": KinematicModel}
    assert spec.outputs == {"files": FileBundle}
    assert set(run(make_registrations(), *make_scene()[:1], box_model())) == {
        "instances.json", "instances.csv", "scene.glb", "residual.ply"}


def test_instances_json_is_the_contract():
    registrations = make_registrations()
    document = json.loads(run(registrations, make_scene()[0], box_model())["instances.json"])
    assert list(document) == ["units", "model", "models", "instances"]
    assert document["units"] == "m" and document["model"] == "models/ur10.stl"
    assert document["models"] == [{"name": "ur10", "path": "models/ur10.stl"}]
    assert len(document["instances"]) == 2
    for index, instance in enumerate(document["instances"]):
        assert list(instance)[:2] == ["T", "score"]
        assert instance["name"] == f"ur10_{index + 1:02d}" and instance["model"] == "ur10"
        # Full precision: the floats round-trip exactly.
        np.testing.assert_array_equal(np.array(instance["T"]), registrations.transforms[index])
        assert instance["score"] == registrations.scores[index]
        assert instance["overlap"] == registrations.overlap[index]
        assert instance["rmse"] == registrations.rmse[index]
        assert instance["inlier_count"] == registrations.inlier_counts[index]


def test_non_finite_values_become_null_not_invalid_json():
    registrations = make_registrations()
    registrations.rmse[:] = np.nan
    text = run(registrations, make_scene()[0], box_model())["instances.json"].decode()
    assert "NaN" not in text
    assert json.loads(text)["instances"][0]["rmse"] is None


def test_missing_model_path_is_an_empty_string():
    files = run(make_registrations(), make_scene()[0], box_model(), model_path=None)
    assert json.loads(files["instances.json"])["model"] == ""


def test_glb_nodes_carry_the_instance_transforms():
    files = run(make_registrations(), make_scene()[0], box_model())
    document = json.loads(files["instances.json"])
    glb = trimesh.load(io.BytesIO(files["scene.glb"]), file_type="glb")
    assert {"ur10_01", "ur10_02", "residual_scan"} <= set(glb.graph.nodes)
    for instance in document["instances"]:
        matrix, geometry = glb.graph.get(instance["name"])
        np.testing.assert_allclose(matrix, np.array(instance["T"]), atol=1e-6)
        mesh = glb.geometry[geometry]
        assert isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 12
        np.testing.assert_allclose(mesh.extents, EXTENTS, atol=1e-6)
    # The mesh is stored once and shared by the instance nodes.
    gltf = pygltflib.GLTF2.load_from_bytes(files["scene.glb"])
    meshes = {node.name: node.mesh for node in gltf.nodes}
    assert meshes["ur10_01"] == meshes["ur10_02"] is not None


def test_glb_residual_scan_is_in_world_coordinates_for_georeferenced_scans():
    origin = (500_000.0, 5_400_000.0, 300.0)
    registrations = make_registrations()
    registrations.transforms[:, :3, 3] += origin
    cloud, _ = make_scene(origin=origin)
    files = run(registrations, cloud, box_model())
    glb = trimesh.load(io.BytesIO(files["scene.glb"]), file_type="glb")
    matrix, geometry = glb.graph.get("residual_scan")
    world = transform_points(matrix, glb.geometry[geometry].vertices)
    np.testing.assert_allclose(np.sort(world, axis=0), np.sort(CLUTTER + origin, axis=0), atol=1e-5)
    np.testing.assert_allclose(glb.graph.get("ur10_02")[0], registrations.transforms[1], atol=1e-6)


def test_residual_excludes_instances_and_keeps_clutter():
    cloud, clutter = make_scene()
    header, vertices = read_ply(run(make_registrations(), cloud, box_model())["residual.ply"])
    assert "property float x" in header  # zero origin: float is lossless
    assert len(vertices) == clutter
    got = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1)
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(CLUTTER, axis=0), atol=1e-6)


def test_residual_keeps_a_missed_instance():
    cloud, clutter = make_scene()
    _, vertices = read_ply(run(make_registrations(POSES[:1]), cloud, box_model())["residual.ply"])
    assert len(vertices) == 3000 + clutter  # the second box is not explained by anything


def test_residual_distance_threshold():
    # Points off the +x face (x = 0.2 in the model frame) along its normal, placed by POSES[1].
    offsets = np.array([0.0, 0.01, 0.025, 0.035, 0.05])
    local = np.stack([0.2 + offsets, np.zeros(5), np.full(5, 0.3)], axis=1)
    cloud = PointCloud(transform_points(POSES[1], local))
    model = box_model()
    samples = model_sample_points(model, 0.005, 2_000_000, np.random.default_rng(0))
    residual = residual_mask(cloud, np.array(POSES), samples, model.origin, 0.03)
    np.testing.assert_array_equal(residual, [False, False, False, True, True])
    residual = residual_mask(cloud, np.array(POSES), samples, model.origin, 0.02)
    np.testing.assert_array_equal(residual, [False, False, True, True, True])


def test_residual_ply_is_double_world_coordinates_for_georeferenced_scans():
    origin = np.array([500_000.0, 5_400_000.0, 300.0])
    registrations = make_registrations()
    registrations.transforms[:, :3, 3] += origin
    cloud, clutter = make_scene(origin=origin, colors=True)
    header, vertices = read_ply(run(registrations, cloud, box_model())["residual.ply"])
    assert "property double x" in header and "property uchar red" in header
    assert len(vertices) == clutter
    got = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1)
    # float32 relative points + float64 origin: sub-millimetre at 5e6 m.
    np.testing.assert_allclose(np.sort(got, axis=0), np.sort(CLUTTER + origin, axis=0), atol=1e-4, rtol=0)
    assert (vertices["red"] == 10).all() and (vertices["blue"] == 30).all()


def test_csv_angles_and_quaternion_reproduce_the_rotation():
    registrations = make_registrations()
    rows = list(csv.DictReader(io.StringIO(run(registrations, make_scene()[0], box_model())["instances.csv"].decode())))
    assert len(rows) == 2 and tuple(rows[0]) == CSV_COLUMNS
    for index, row in enumerate(rows):
        transform = registrations.transforms[index]
        assert row["name"] == f"ur10_{index + 1:02d}"
        np.testing.assert_allclose([float(row[k]) for k in ("x_m", "y_m", "z_m")], transform[:3, 3], atol=1e-12)
        angles = np.radians([float(row[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")])
        np.testing.assert_allclose(rotation_xyz(*angles), transform[:3, :3], atol=1e-9)
        quaternion = [float(row[k]) for k in ("qx", "qy", "qz", "qw")]
        np.testing.assert_allclose(quaternion_to_rotation(quaternion), transform[:3, :3], atol=1e-9)
        assert float(row["score"]) == registrations.scores[index]


def test_empty_registrations_give_valid_files():
    cloud, _ = make_scene()
    files = run(Registrations.empty(), cloud, box_model())
    assert json.loads(files["instances.json"]) == {"units": "m", "model": "models/ur10.stl",
                                                   "models": [{"name": "ur10", "path": "models/ur10.stl"}],
                                                   "instances": []}
    assert files["instances.csv"].decode().splitlines() == [",".join(CSV_COLUMNS)]
    glb = trimesh.load(io.BytesIO(files["scene.glb"]), file_type="glb")
    assert "residual_scan" in glb.graph.nodes and not any(n.startswith("ur10") for n in glb.graph.nodes)
    _, vertices = read_ply(files["residual.ply"])
    assert len(vertices) == len(cloud)  # nothing is explained


def test_empty_registrations_and_empty_scan_still_give_a_valid_glb():
    files = run(Registrations.empty(), PointCloud(np.zeros((0, 3))), box_model())
    gltf = pygltflib.GLTF2.load_from_bytes(files["scene.glb"])
    assert [node.name for node in gltf.nodes] == ["residual_scan"]
    _, vertices = read_ply(files["residual.ply"])
    assert len(vertices) == 0


def test_everything_explained_keeps_an_empty_residual_node():
    cloud = PointCloud(surface_points(POSES[0], 500, 3))
    files = run(make_registrations(POSES[:1]), cloud, box_model())
    gltf = pygltflib.GLTF2.load_from_bytes(files["scene.glb"])
    nodes = {node.name: node for node in gltf.nodes}
    assert nodes["residual_scan"].mesh is None and nodes["ur10_01"].mesh is not None
    assert len(read_ply(files["residual.ply"])[1]) == 0


def test_model_without_faces_is_exported_as_points():
    cloud, clutter = make_scene()
    files = run(make_registrations(), cloud, box_model(faces=False))
    glb = trimesh.load(io.BytesIO(files["scene.glb"]), file_type="glb")
    for index, name in enumerate(("ur10_01", "ur10_02")):
        matrix, geometry = glb.graph.get(name)
        assert isinstance(glb.geometry[geometry], trimesh.PointCloud)
        np.testing.assert_allclose(matrix, POSES[index], atol=1e-6)
    assert len(read_ply(files["residual.ply"])[1]) == clutter


def test_glb_residual_is_subsampled_but_ply_is_not():
    cloud, clutter = make_scene()
    files = run(make_registrations(POSES[:1]), cloud, box_model(), max_glb_points=500)
    glb = trimesh.load(io.BytesIO(files["scene.glb"]), file_type="glb")
    assert len(glb.geometry[glb.graph.get("residual_scan")[1]].vertices) == 500
    assert len(read_ply(files["residual.ply"])[1]) == 3000 + clutter


def test_inputs_are_not_modified_and_output_is_deterministic():
    registrations, (cloud, _), model = make_registrations(), make_scene(colors=True), box_model()
    before = [a.copy() for a in (registrations.transforms, registrations.scores, cloud.points, cloud.colors,
                                 cloud.origin, model.vertices, model.faces)]
    first = run(registrations, cloud, model)
    after = (registrations.transforms, registrations.scores, cloud.points, cloud.colors, cloud.origin,
             model.vertices, model.faces)
    for old, new in zip(before, after):
        np.testing.assert_array_equal(old, new)
    assert run(registrations, cloud, model) == first


def test_bundle_survives_the_cache_codec(tmp_path):
    files = run(make_registrations(), make_scene()[0], box_model())
    path = tmp_path / "entry.mcap"
    with open(path, "wb") as stream:
        write_artefacts(stream, {"files": FileBundle(files)}, {"stage": "export_scene"})
    assert read_artefacts(path, {"files": FileBundle})["files"].files == files


def test_invalid_transforms_are_reported():
    registrations = make_registrations()
    registrations.transforms[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"registrations \[1\]"):
        run(registrations, make_scene()[0], box_model())


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_csv_angles_at_gimbal_lock_still_reproduce_the_rotation(pitch):
    transform = make_transform(rotation_xyz(0.7, pitch, -0.4), [1.0, 2.0, 3.0])
    files = run(make_registrations([transform]), PointCloud(np.zeros((0, 3))), box_model())
    row = next(csv.DictReader(io.StringIO(files["instances.csv"].decode())))
    angles = np.radians([float(row[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")])
    np.testing.assert_allclose(rotation_xyz(*angles), transform[:3, :3], atol=1e-9)


def test_gathered_registrations_name_instances_by_their_model():
    from plugins.export.common import gather_instances

    plain = make_registrations()
    gathered = Registrations(plain.transforms, plain.scores, plain.overlap, plain.rmse, plain.inlier_counts,
                             model_index=[1, 0])
    box = box_model()
    models = [box, TriangleMesh(box.vertices, box.faces, name="ur5")]
    placed = gather_instances("export_scene", [gathered], models)
    assert placed.names == ["ur5_01", "ur10_01"] and placed.model_index.tolist() == [1, 0]
    document = json.loads(export_scene(ExportConfig(model_path=["a.stl", "b.stl"]), registrations=[gathered],
                                       scene=make_scene()[0], model=models)["files"].files["instances.json"])
    assert [(i["name"], i["model"]) for i in document["instances"]] == [("ur5_01", "ur5"), ("ur10_01", "ur10")]
    assert document["models"] == [{"name": "ur10", "path": "a.stl"}, {"name": "ur5", "path": "b.stl"}]
    with pytest.raises(ValueError, match=r"name model 1 of 1 models"):
        gather_instances("export_scene", [gathered], models[:1])
    with pytest.raises(ValueError, match=r"several models are named \['ur10'\]"):
        gather_instances("export_scene", [gathered], [models[0], models[0]])
