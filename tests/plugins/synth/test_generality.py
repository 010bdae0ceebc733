"""Posed arms, wall and ceiling mounts, floors that grow with the robots, screens, voxel exports."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from plugins.synth.articulation import arm_model
from plugins.synth.catalogue import CATALOGUE
from plugins.synth.cell import CellConfig, build_cell
from plugins.synth.demo import DemoConfig, make_demo_scene
from plugins.synth.robots import load_robot, resolve_urdf
from plugins.lib.meshes import sample_mesh_surface
from plugins.synth.scanner import ScannerConfig

BARE = dict(n_welding_tables=0, n_fixtures=0, n_car_bodies=0, n_cabinets=0, n_cable_trays=0, n_pallets=0)


def small(**overrides) -> DemoConfig:
    base = DemoConfig(robot="kuka_kr3", n_instances=3, seed=4, distractors=["ur5"], n_distractors=1,
                      cell=CellConfig(floor_x_m=8.0, floor_y_m=7.0, **BARE),
                      scanner=ScannerConfig(angular_step_deg=0.6, visibility_samples=2000, n_stations=3))
    return replace(base, **overrides)


def test_posed_instances_are_scanned_in_their_own_configuration():
    scene = make_demo_scene(small(joint_spread_rad=0.35))
    arm = arm_model(CATALOGUE["kuka_kr3"].spec)
    assert scene.joint_names == arm.joint_names
    assert scene.gt_joints.shape == (3, 6)
    assert (scene.gt_joints >= arm.limits[:, 0]).all() and (scene.gt_joints <= arm.limits[:, 1]).all()
    assert not np.allclose(scene.gt_joints[0], scene.gt_joints[1])
    # the model port is the home pose; the scan sees each posed arm at its ground-truth base pose
    home, _ = arm.mesh(arm.home)
    assert np.allclose(scene.model_vertices, home)
    gains = []
    for j, (T, q) in enumerate(zip(scene.gt_poses, scene.gt_joints)):
        points = scene.scene_points[scene.scene_labels == j].astype(np.float64)
        if len(points) < 50:
            continue
        local = (points - T[:3, 3]) @ T[:3, :3]            # into the base frame
        rng = np.random.default_rng(0)
        posed = cKDTree(sample_mesh_surface(*arm.mesh(q), 20000, rng)).query(local)[0]
        rigid = cKDTree(sample_mesh_surface(home, scene.model_faces, 20000, rng)).query(local)[0]
        assert np.median(posed) < 0.02
        gains.append(np.percentile(rigid, 90) - np.percentile(posed, 90))
    assert gains and max(gains) > 0.02                     # the home mesh does not explain the far links


def test_rigid_scenes_keep_no_joints():
    scene = make_demo_scene(small(n_instances=1))
    assert scene.gt_joints.shape == (1, 0) and scene.joint_names == []


def test_plain_mesh_cannot_be_posed(tmp_path):
    import trimesh

    v, f = load_robot("ur5")
    path = tmp_path / "arm.stl"
    trimesh.Trimesh(v, f).export(path)
    with pytest.raises(ValueError, match="joint_spread_rad"):
        make_demo_scene(small(robot=str(path), joint_spread_rad=0.2))


@pytest.mark.parametrize("mount", ["ceiling", "wall"])
def test_mounted_robots_base_frame_and_clearance(mount):
    cfg = CellConfig(floor_x_m=9.0, floor_y_m=8.0, n_instances=3, n_distractors=0, **BARE,
                     ceiling_mount_probability=1.0 if mount == "ceiling" else 0.0,
                     wall_mount_probability=1.0 if mount == "wall" else 0.0)
    target = load_robot("ur5")
    layout = build_cell(cfg, target, [], np.random.default_rng(2))
    assert len(layout.instance_poses) == 3
    z_axes = layout.instance_poses[:, :3, 2]
    if mount == "ceiling":
        assert np.allclose(z_axes, [0, 0, -1])
        assert layout.mesh_names.count("gantry") == 3
    else:
        assert np.allclose(z_axes[:, 2], 0) and np.allclose(np.linalg.norm(z_axes[:, :2], axis=1), 1)
        assert layout.mesh_names.count("wall_column") == 3
    for j in range(3):
        world = target[0] @ layout.instance_poses[j, :3, :3].T + layout.instance_poses[j, :3, 3]
        assert world[:, 2].min() > (0.15 if mount == "ceiling" else 0.05)
        mesh = layout.meshes[layout.mesh_names.index(f"instance_{j}")][0]
        assert np.allclose(mesh, world)


def test_floor_grows_with_large_robots():
    # the KR 16-2 URDF as a user gives it: all joints 0, the arm stretched out (radius 1.77 m)
    cfg = CellConfig(n_instances=5, n_distractors=1)
    kr16, ur5 = load_robot(str(resolve_urdf(CATALOGUE["kuka_kr16"].spec))), load_robot("ur5")
    with pytest.raises(ValueError, match="could not place target instance"):
        build_cell(cfg, kr16, [ur5], np.random.default_rng(0))
    layout = build_cell(replace(cfg, floor_robot_area_factor=4.0), kr16, [ur5], np.random.default_rng(0))
    assert len(layout.instance_poses) == 5 and len(layout.distractor_poses) == 1
    assert layout.floor_xy_m[0] > cfg.floor_x_m and layout.floor_xy_m[1] > cfg.floor_y_m
    # small robots on a large floor: nothing grows
    ur5 = build_cell(replace(cfg, floor_robot_area_factor=4.0, n_instances=1), load_robot("ur5"), [],
                     np.random.default_rng(0))
    assert np.allclose(ur5.floor_xy_m, [cfg.floor_x_m, cfg.floor_y_m])


def test_screens_stand_next_to_robots():
    cfg = CellConfig(floor_x_m=9.0, floor_y_m=8.0, n_instances=2, n_distractors=0, **BARE, n_screens=4)
    layout = build_cell(cfg, load_robot("ur5"), [], np.random.default_rng(1))
    screens = [m for m, n in zip(layout.meshes, layout.mesh_names) if n == "screen"]
    assert len(screens) >= 2
    robots = layout.instance_poses[:, :2, 3]
    for vertices, _ in screens:
        assert vertices[:, 2].max() > 1.7
        assert np.linalg.norm(robots - vertices[:, :2].mean(axis=0), axis=1).min() < 2.0


def test_voxel_export_keeps_one_return_per_voxel():
    raw = make_demo_scene(small(n_instances=1, scanner=replace(small().scanner, angular_step_deg=0.3)))
    voxel = make_demo_scene(small(n_instances=1, scanner=replace(small().scanner, angular_step_deg=0.3,
                                                                 export_voxel_m=0.01)))
    assert len(voxel.scene_points) < len(raw.scene_points)
    cells = np.floor(voxel.scene_points / 0.01).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(cells)
    # every exported point is a raw return of the same scan, with its label
    index = {tuple(p): lab for p, lab in zip(raw.scene_points.tolist(), raw.scene_labels.tolist())}
    assert all(index[tuple(p)] == lab for p, lab in zip(voxel.scene_points.tolist()[:2000],
                                                         voxel.scene_labels.tolist()[:2000]))


def test_view_screens_hide_the_robots_from_the_stations():
    cfg = small(n_instances=2, robot="ur5", distractors=["xarm7"], n_distractors=0)
    open_scene = make_demo_scene(cfg)
    screened = make_demo_scene(replace(cfg, scanner=replace(cfg.scanner, view_screen_probability=1.0,
                                                            view_screen_cover_min=0.9, view_screen_cover_max=0.9)))
    assert np.array_equal(open_scene.gt_poses, screened.gt_poses)     # same cell, same stations
    assert np.array_equal(open_scene.stations, screened.stations)
    assert (screened.visible_fraction < 0.5 * open_scene.visible_fraction).all()


def test_demo_cells_grow_to_fit_large_robots():
    # the case: a KR 16-2 URDF (all joints 0) in cells of several instances on the 12 x 10 m default
    urdf = str(resolve_urdf(CATALOGUE["kuka_kr16"].spec))
    cfg = DemoConfig(robot=urdf, n_instances=5, seed=0, distractors=["ur5"], n_distractors=1,
                     scanner=ScannerConfig(angular_step_deg=2.0, visibility_samples=500, n_stations=2))
    with pytest.raises(ValueError, match="could not place target instance"):
        make_demo_scene(replace(cfg, grow_floor_to_fit=False))
    scene = make_demo_scene(cfg)
    assert len(scene.gt_poses) == 5 and scene.floor_m[0] > 12.0 and scene.floor_m[1] > 10.0


def test_visible_fraction_is_that_of_the_raw_returns():
    cfg = small(n_instances=1, scanner=replace(small().scanner, angular_step_deg=0.3))
    raw = make_demo_scene(cfg)
    exported = make_demo_scene(replace(cfg, scanner=replace(cfg.scanner, export_voxel_m=0.03)))
    assert len(exported.scene_points) < 0.5 * len(raw.scene_points)
    assert np.array_equal(exported.visible_fraction, raw.visible_fraction)
