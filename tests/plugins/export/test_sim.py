"""export_sim: scene.xml loaded by MuJoCo itself, model.stl, and the height field of the residual scan.

scene.mcap has its own tests (test_foxglove.py).
"""

from __future__ import annotations

import io
import json

import mujoco
import numpy as np
import pytest
import trimesh

from mrg_pipeline.artefacts import (Articulations, Correspondences, FileBundle, KinematicModel, PointCloud, Registrations,
                                   TriangleMesh)
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from mrg_pipeline.geometry import quaternion_to_rotation, transform_points
from mrg_pipeline.registry import REGISTRY
from plugins.export.common import export_mesh, instance_colors, stl_bytes
from plugins.export.mjcf import residual_heightfield
from plugins.export.scene import ExportConfig, export_scene
from plugins.export.sim import ExportSimConfig, export_sim

FILES = {"scene.xml", "model.stl", "scene.mcap"}


def run(registrations, scene, model, **config) -> dict[str, bytes]:
    result = export_sim(ExportSimConfig(**config), registrations=registrations, scene=scene, model=model)
    assert set(result) == {"files"} and isinstance(result["files"], FileBundle)
    return result["files"].files


def load_mujoco(files: dict[str, bytes], directory) -> mujoco.MjModel:
    """Write the bundle as the runner does (flat, one directory) and load it with MuJoCo."""
    for name, data in files.items():
        (directory / name).write_bytes(data)
    return mujoco.MjModel.from_xml_path(str(directory / "scene.xml"))


def ray_down(model: mujoco.MjModel, x: float, y: float, start_z: float = 10.0) -> tuple[float, str]:
    """World z where a vertical ray at (x, y) first hits a geom, and that geom's name."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom = np.zeros(1, np.int32)
    distance = mujoco.mj_ray(model, data, np.array([x, y, start_z]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(geom[0])) if geom[0] >= 0 else ""
    return start_z - distance, name


def test_stage_is_registered_with_its_ports(scenes):
    spec = REGISTRY.get("export_sim")
    assert spec.func is export_sim
    assert spec.inputs == {"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
                           "correspondences": Correspondences, "correspondence_model": PointCloud,
                           "correspondence_scene": PointCloud, "articulations": Articulations,
                           "kinematics": KinematicModel}
    assert set(spec.fan_in) == set(spec.inputs) - {"scene", "articulations", "kinematics"}
    assert spec.outputs == {"files": FileBundle}
    assert set(run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model())) == FILES


def test_mujoco_loads_the_world_and_every_body_sits_at_its_pose(scenes, tmp_path):
    registrations, scene = scenes.make_registrations(), scenes.make_scene()
    model = load_mujoco(run(registrations, scene, scenes.box_model()), tmp_path)
    assert model.nbody == 1 + len(registrations)  # the world body + one per instance
    assert model.njnt == 0  # instances are welded to the world, like bolted robots
    # Checked against export_scene's instances.json, the contract, body by body and by name.
    document = json.loads(export_scene(ExportConfig(), registrations, scene, scenes.box_model())[
        "files"].files["instances.json"])
    assert len(document["instances"]) == len(registrations)
    for instance in document["instances"]:
        transform = np.array(instance["T"])
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, instance["name"])
        assert body > 0
        # Full double precision in the XML: MuJoCo's numbers reproduce instances.json's T.
        np.testing.assert_allclose(model.body_pos[body], transform[:3, 3], rtol=0, atol=1e-12)
        w, x, y, z = model.body_quat[body]  # MuJoCo order: w x y z
        np.testing.assert_allclose(quaternion_to_rotation([x, y, z, w]), transform[:3, :3], atol=1e-9)


def test_placed_mesh_vertices_are_the_model_at_its_pose(scenes, tmp_path):
    # MuJoCo re-centres a mesh on its inertial frame and moves the geom to compensate; what
    # counts is where the vertices end up in the world.
    registrations = scenes.make_registrations()
    model = load_mujoco(run(registrations, scenes.make_scene(), scenes.box_model()), tmp_path)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert model.nmesh == 1 and model.mesh_facenum[0] == 12  # one shared box mesh
    vertices = model.mesh_vert[model.mesh_vertadr[0]:model.mesh_vertadr[0] + model.mesh_vertnum[0]]
    expected_local = scenes.box_model().vertices.astype(np.float64)
    for index, transform in enumerate(registrations.transforms):
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"ur10_{index + 1:02d}")
        world = vertices @ data.geom_xmat[geom].reshape(3, 3).T + data.geom_xpos[geom]
        expected = transform_points(transform, expected_local)
        gap = np.linalg.norm(world[:, None] - expected[None], axis=2).min(axis=1)
        assert gap.max() < 1e-5
        np.testing.assert_allclose(model.geom_rgba[geom, :3], np.round(instance_colors(2)[index], 3), atol=1e-6)


def test_residual_height_field_holds_the_clutter_and_not_the_instances(scenes, tmp_path):
    model = load_mujoco(run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model()), tmp_path)
    assert model.nhfield == 1
    # On the clutter cube: its top, within the grid's resolution (5 cm cells, 95 % quantile).
    top, name = ray_down(model, *scenes.CLUTTER_CENTER)
    assert name == "residual_scan" and top == pytest.approx(scenes.CLUTTER_SIZE, abs=0.03)
    # On open floor: the floor.
    floor, name = ray_down(model, 2.5, 3.5)
    assert name in ("residual_scan", "floor") and floor == pytest.approx(0.0, abs=0.01)
    # On an instance: the instance's mesh, its top 0.6 m up; its scan points were explained,
    # so the terrain there stays at floor level and does not swallow the robot.
    top, name = ray_down(model, 1.0, 1.0)
    assert name == "ur10_01" and top == pytest.approx(scenes.BOX[2], abs=1e-6)


def test_a_missed_instance_stays_in_the_height_field(scenes, tmp_path):
    model = load_mujoco(run(scenes.make_registrations(scenes.POSES[:1]), scenes.make_scene(), scenes.box_model()),
                        tmp_path)
    assert model.nbody == 2
    top, name = ray_down(model, *scenes.POSES[1][:2, 3])
    assert name == "residual_scan" and top > 0.4  # the unexplained box is terrain now


def test_ceiling_and_stray_points_do_not_raise_the_terrain(scenes, tmp_path):
    rng = np.random.default_rng(3)
    ceiling = np.concatenate([rng.uniform([0, 0], [6, 4], (4000, 2)), np.full((4000, 1), 6.0)], axis=1)
    strays = np.array([[2.5, 3.5, 1.5], [0.5, 3.0, 2.0]])  # lone mixed pixels above open floor
    scene = scenes.make_scene(extra=np.concatenate([ceiling, strays]))
    model = load_mujoco(run(scenes.make_registrations(), scene, scenes.box_model(), hfield_max_height=3.0), tmp_path)
    assert model.hfield_size[0, 2] <= 3.0
    for x, y in [(2.5, 3.5), (0.5, 3.0)]:
        assert ray_down(model, x, y)[0] == pytest.approx(0.0, abs=0.01)
    assert ray_down(model, *scenes.CLUTTER_CENTER)[0] == pytest.approx(scenes.CLUTTER_SIZE, abs=0.03)


def test_heightfield_grid_is_capped_and_rows_run_along_y():
    points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 20.0, 0.0], [10.0, 20.0, 1.0]])
    field = residual_heightfield(np.repeat(points, 3, axis=0), cell=0.05, max_cells=1000, max_height=3.0)
    nrow, ncol = field.heights.shape
    assert nrow * ncol <= 1000 and nrow > ncol  # y spans twice x
    assert field.heights[-1, -1] == pytest.approx(1.0) and field.heights[0, 0] == 0.0
    np.testing.assert_allclose(field.center, [5.0, 10.0])
    assert residual_heightfield(np.zeros((0, 3)), 0.05, 1000, 3.0) is None
    with pytest.raises(ValueError, match="hfield_cell"):
        residual_heightfield(points, 0.0, 1000, 3.0)


def test_big_meshes_are_decimated_below_the_face_limit(scenes, tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.4)  # 20 480 faces
    mesh = TriangleMesh(sphere.vertices + [0, 0, 0.4], sphere.faces, name="ball")
    files = run(scenes.make_registrations(), scenes.make_scene(), mesh, max_mesh_faces=1000, max_view_faces=500)
    stl = trimesh.load(io.BytesIO(files["model.stl"]), file_type="stl")
    assert 900 <= len(stl.faces) <= 1000
    np.testing.assert_allclose(stl.bounds, [[-0.4, -0.4, 0.0], [0.4, 0.4, 0.8]], atol=0.02)
    model = load_mujoco(files, tmp_path)
    assert model.mesh_facenum[0] == len(stl.faces)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ball_02") > 0


def test_model_stl_is_the_model_in_its_own_frame(scenes):
    model = scenes.box_model()
    stl = trimesh.load(io.BytesIO(run(scenes.make_registrations(), scenes.make_scene(), model)["model.stl"]),
                       file_type="stl")
    np.testing.assert_allclose(stl.bounds, [[-0.2, -0.15, 0.0], [0.2, 0.15, 0.6]], atol=1e-6)
    assert stl.is_watertight and len(stl.faces) == 12
    # Binary STL whose header does not start with "solid" (readers would take it for ASCII).
    data = stl_bytes(model.vertices, model.faces)
    assert not data.startswith(b"solid") and len(data) == 84 + 50 * 12


def test_model_origin_is_folded_into_the_mesh():
    box = trimesh.creation.box([1.0, 1.0, 1.0])
    model = TriangleMesh(box.vertices - 100.0, box.faces, origin=np.full(3, 100.0), name="m")
    vertices, faces = export_mesh(model, 1000)
    np.testing.assert_allclose(vertices, box.vertices, atol=1e-5)
    assert len(faces) == 12


def test_point_model_becomes_its_convex_hull(scenes, tmp_path):
    files = run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model(faces=False))
    stl = trimesh.load(io.BytesIO(files["model.stl"]), file_type="stl")
    assert stl.is_watertight and stl.is_convex
    np.testing.assert_allclose(stl.bounds, [[-0.2, -0.15, 0.0], [0.2, 0.15, 0.6]], atol=0.02)
    assert load_mujoco(files, tmp_path).nbody == 3


def test_georeferenced_scan_keeps_world_coordinates(scenes, tmp_path):
    origin = np.array([500_000.0, 5_400_000.0, 300.0])
    registrations = scenes.make_registrations(origin=origin)
    model = load_mujoco(run(registrations, scenes.make_scene(origin=origin), scenes.box_model()), tmp_path)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ur10_02")
    np.testing.assert_allclose(model.body_pos[body], registrations.transforms[1][:3, 3], rtol=0, atol=1e-9)
    hfield = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "residual_scan")
    np.testing.assert_allclose(model.geom_pos[hfield], origin + [3.0, 2.0, 0.0], atol=0.1)
    top, name = ray_down(model, *(origin[:2] + scenes.CLUTTER_CENTER), start_z=origin[2] + 10)
    assert name == "residual_scan" and top - origin[2] == pytest.approx(scenes.CLUTTER_SIZE, abs=0.03)


def test_empty_registrations_and_empty_scan_still_load(scenes, tmp_path):
    files = run(Registrations.empty(), PointCloud(np.zeros((0, 3))), scenes.box_model())
    assert set(files) == FILES
    model = load_mujoco(files, tmp_path)
    assert model.nbody == 1 and model.nhfield == 0 and model.nmesh == 1
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor") >= 0


def test_no_floor_plane_when_disabled(scenes, tmp_path):
    model = load_mujoco(run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model(),
                            floor_plane=False), tmp_path)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor") == -1


def test_inputs_are_not_modified_and_output_is_deterministic(scenes):
    registrations, scene, model = scenes.make_registrations(), scenes.make_scene(colors=True), scenes.box_model()
    before = [a.copy() for a in (registrations.transforms, scene.points, scene.colors, scene.origin,
                                 model.vertices, model.faces)]
    first = run(registrations, scene, model)
    for old, new in zip(before, (registrations.transforms, scene.points, scene.colors, scene.origin,
                                 model.vertices, model.faces)):
        np.testing.assert_array_equal(old, new)
    assert run(registrations, scene, model) == first


def test_bundle_survives_the_cache_codec(scenes, tmp_path):
    files = run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model())
    path = tmp_path / "entry.mcap"
    with open(path, "wb") as stream:
        write_artefacts(stream, {"files": FileBundle(files)}, {"stage": "export_sim"})
    assert read_artefacts(path, {"files": FileBundle})["files"].files == files


def test_invalid_inputs_are_reported(scenes):
    registrations = scenes.make_registrations()
    registrations.transforms[1, 0, 3] = np.inf
    with pytest.raises(ValueError, match=r"registrations \[1\]"):
        run(registrations, scenes.make_scene(), scenes.box_model())
    with pytest.raises(ValueError, match="residual_distance"):
        run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model(), residual_distance=0.0)
    with pytest.raises(ValueError, match="no faces and only 2 points"):
        run(scenes.make_registrations(), scenes.make_scene(), TriangleMesh(np.zeros((2, 3))))


def test_decimation_is_computed_once_per_mesh_content(tmp_path, monkeypatch):
    from mrg_pipeline.cache import Cache, active_cache, clear_memo
    from plugins.export import common

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)  # 5 120 faces
    mesh = TriangleMesh(sphere.vertices, sphere.faces, name="ball")
    clear_memo()
    expected = common._surface(mesh.vertices.astype(np.float64), mesh.faces.astype(np.int64), 1000)
    calls = []
    surface = common._surface
    monkeypatch.setattr(common, "_surface", lambda *a: calls.append(1) or surface(*a))
    with active_cache(Cache(tmp_path)):
        first = export_mesh(mesh, 1000)
        clear_memo()  # a later process: the entry in the cache dir
        renamed = export_mesh(TriangleMesh(mesh.vertices, mesh.faces, name="other"), 1000)
        other_limit = export_mesh(mesh, 800)
    assert len(calls) == 2  # the same content twice, then another face limit
    for got in (first, renamed):
        assert got[0].tobytes() == expected[0].tobytes() and got[1].tobytes() == expected[1].tobytes()
    assert len(other_limit[1]) <= 800
    clear_memo()


def test_a_mesh_with_one_vertex_per_corner_is_decimated_as_one_surface():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)  # 5 120 faces, 2 562 vertices
    corners = sphere.vertices[sphere.faces].reshape(-1, 3)  # as an STL file holds it
    welded = export_mesh(TriangleMesh(sphere.vertices, sphere.faces, name="ball"), 1000)
    split = export_mesh(TriangleMesh(corners, np.arange(len(corners)).reshape(-1, 3), name="ball"), 1000)
    assert len(split[1]) <= 1000 and len(split[0]) < 0.6 * len(split[1])  # shared vertices, as a closed mesh has
    assert len(split[0]) == len(welded[0]) and len(split[1]) == len(welded[1])
    np.testing.assert_allclose(np.linalg.norm(split[0], axis=1), 0.4, atol=0.01)
