"""Cell options: several target models in one cell, and robots on linear rails.

Kept cheap: small floors, few robots, little clutter, coarse scanner settings.
"""

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

import plugins.synth.demo as demo
from plugins.synth.cell import CellConfig, _boxes, _cylinder, _merge, build_cell
from plugins.synth.demo import DemoConfig, make_demo_scene
from plugins.synth.robots import load_robot
from plugins.synth.scanner import ScannerConfig

FIELDS = ("scene_points", "scene_labels", "model_vertices", "model_faces", "gt_poses",
          "visible_fraction", "stations", "station_index")
SCAN = ScannerConfig(n_stations=2, angular_step_deg=0.5, visibility_samples=4000)
RAILS = dict(rail_probability=1.0, rail_length_min_m=2.5, rail_length_max_m=3.0)


def small_cell(**kw):
    return CellConfig(floor_x_m=kw.pop("floor_x_m", 8.0), floor_y_m=kw.pop("floor_y_m", 6.0),
                      n_welding_tables=2, n_cabinets=1, n_pallets=1, **kw)


def small(seed=0, cell=None, **kw):
    """As ``test_demo.small``: a coarse demo that builds in about a second."""
    return DemoConfig(robot=kw.pop("robot", "ur5"), n_instances=kw.pop("n_instances", 2), seed=seed,
                      cell=cell or small_cell(), scanner=SCAN, **kw)


def toy_robot(reach, height):
    """A pole with an arm: a robot-like model without any URDF parsing."""
    return _merge([_cylinder([0, 0, 0], 0.1, height, 12), _boxes([[reach / 2, 0, height]], [[reach, 0.1, 0.1]])])


def capture_layout(monkeypatch):
    """Record the build_cell call (arguments and layout) made by make_demo_scene."""
    seen = {}
    real = demo.build_cell

    def spy(cfg, target, distractors, rng, **kw):
        seen.update(cfg=cfg, target=target, distractors=distractors, **kw)
        seen["layout"] = real(cfg, target, distractors, rng, **kw)
        return seen["layout"]

    monkeypatch.setattr(demo, "build_cell", spy)
    return seen


def posed(mesh, T):
    return mesh[0] @ T[:3, :3].T + T[:3, 3], mesh[1]


def surface_distance(mesh, points):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh[0].astype(np.float32)),
                        o3d.core.Tensor(np.asarray(mesh[1]).astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


def robot_meshes(layout):
    """[(mesh index, pose (4,4))] of every robot: targets, then distractors (in placement order)."""
    lab = layout.mesh_labels
    out = [(int(np.flatnonzero(lab == j)[0]), T) for j, T in enumerate(layout.instance_poses)]
    out += list(zip(np.flatnonzero(lab == -2).tolist(), layout.distractor_poses))
    return out


def robot_circles(layout):
    """(R,3) (x, y, bounding radius) of every robot mesh about its base axis."""
    return np.array([[*T[:2, 3], np.linalg.norm(layout.meshes[k][0][:, :2] - T[:2, 3], axis=1).max()]
                     for k, T in robot_meshes(layout)])


def assert_no_robot_collisions(layout, clearance):
    c = robot_circles(layout)
    d = np.linalg.norm(c[:, None, :2] - c[None, :, :2], axis=-1)
    iu = np.triu_indices(len(c), 1)
    assert np.all(d[iu] >= (c[:, None, 2] + c[None, :, 2])[iu] + clearance - 1e-9)


# ----------------------------------------------------------------------------
# defaults stay as they were


def test_default_layout_is_pinned():
    # values produced by the code before rails and extra targets existed (same seed)
    cfg = CellConfig(floor_x_m=8.0, floor_y_m=6.0, n_instances=2, n_distractors=1, pedestal_probability=0.5,
                     n_welding_tables=1, n_fixtures=1, n_cabinets=1, n_pallets=1, n_cable_trays=1)
    L = build_cell(cfg, toy_robot(0.6, 0.5), [toy_robot(0.4, 0.4)], np.random.default_rng(11))
    assert L.mesh_names == ["floor", "fence", "pedestal", "instance_0", "pedestal", "instance_1",
                            "distractor", "table", "fixture", "cabinet", "pallet", "cable_tray"]
    xyz_c = lambda P: P[:, [0, 1, 2, 0], [3, 3, 3, 0]]  # x, y, z, cos(yaw)
    assert np.allclose(xyz_c(L.instance_poses), [[1.045482, -0.657256, 0.699569, -0.990354],
                                                 [0.356384, 0.723019, 0.696802, 0.394032]], atol=2e-6)
    assert np.allclose(xyz_c(L.distractor_poses), [[-2.541182, 0.290692, 0.0, 0.659556]], atol=2e-6)
    assert len(L.footprints) == 13 and abs(L.footprints.sum() - -2.303405) < 1e-5
    assert sum(len(v) for v, _ in L.meshes) == 4266
    assert abs(sum(v.sum() for v, _ in L.meshes) - 5537.2472) < 1e-3
    assert np.array_equal(L.instance_models, [0, 0]) and L.extra_models == []


def test_options_off_give_identical_scene():
    base = make_demo_scene(small())
    off = make_demo_scene(small(extra_robots=[], n_extra_instances=3,
                                cell=replace(small_cell(), rail_probability=0.0, rail_length_min_m=1.0)))
    for f in FIELDS:
        assert np.array_equal(getattr(base, f), getattr(off, f)), f
    assert base.gt_model_names == off.gt_model_names == ["ur5", "ur5"]
    assert base.extra_models == off.extra_models == []


def test_build_cell_options_off_identical():
    cfg = small_cell(n_instances=2, n_distractors=1, pedestal_probability=0.5)
    t, d = toy_robot(0.6, 0.5), [toy_robot(0.4, 0.4)]
    a = build_cell(cfg, t, d, np.random.default_rng(5))
    b = build_cell(replace(cfg, rail_probability=0.0), t, d, np.random.default_rng(5),
                   extra_targets=[], extra_counts=[])
    assert a.mesh_names == b.mesh_names
    for (va, fa), (vb, fb) in zip(a.meshes, b.meshes):
        assert np.array_equal(va, vb) and np.array_equal(fa, fb)
    for f in ("mesh_labels", "instance_poses", "instance_radii", "distractor_poses", "footprints", "instance_models"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


# ----------------------------------------------------------------------------
# several target models


@pytest.fixture(scope="module")
def extra_scene():
    mp = pytest.MonkeyPatch()
    seen = capture_layout(mp)
    try:
        scene = make_demo_scene(small(extra_robots=["xarm7"], n_extra_instances=2, n_distractors=2,
                                      cell=small_cell(floor_x_m=9.0, floor_y_m=7.0)))
    finally:
        mp.undo()
    return scene, seen


def test_extra_models_align_with_labels_and_poses(extra_scene):
    scene, seen = extra_scene
    layout = seen["layout"]
    J = 4
    assert scene.gt_model_names == ["ur5", "ur5", "xarm7", "xarm7"]
    assert scene.gt_poses.shape == (J, 4, 4) and scene.visible_fraction.shape == (J,)
    assert np.array_equal(layout.instance_models, [0, 0, 1, 1])
    assert layout.instance_models.dtype == np.int64
    assert set(np.unique(scene.scene_labels)) == {-2, -1, *range(J)}
    # the main model stays where it was; the extra one is the placed mesh
    ur5, xarm7 = load_robot("ur5"), load_robot("xarm7")
    assert np.array_equal(scene.model_vertices, ur5[0]) and np.array_equal(scene.model_faces, ur5[1])
    [(name, v, f)] = scene.extra_models
    assert name == "xarm7" and v.dtype == np.float64 and f.dtype == np.int64
    assert np.array_equal(v, xarm7[0]) and np.array_equal(f, xarm7[1])
    # each instance mesh in the layout is its own model under its pose, labelled j
    models = [(scene.model_vertices, scene.model_faces), (v, f)]
    for j in range(J):
        k = int(np.flatnonzero(layout.mesh_labels == j)[0])
        assert layout.mesh_names[k] == f"instance_{j}"
        mv, mf = posed(models[layout.instance_models[j]], scene.gt_poses[j])
        assert np.allclose(layout.meshes[k][0], mv) and np.array_equal(layout.meshes[k][1], mf)


def test_extra_gt_pose_maps_its_model_onto_its_points(extra_scene):
    scene, _ = extra_scene
    models = {"ur5": (scene.model_vertices, scene.model_faces)}
    models.update({n: (v, f) for n, v, f in scene.extra_models})
    for j, T in enumerate(scene.gt_poses):
        pts = scene.scene_points[scene.scene_labels == j]
        assert len(pts) > 200
        right = surface_distance(posed(models[scene.gt_model_names[j]], T), pts)
        wrong_name = "xarm7" if scene.gt_model_names[j] == "ur5" else "ur5"
        wrong = surface_distance(posed(models[wrong_name], T), pts)
        assert right.mean() < 0.01  # scanner noise is millimetres
        assert wrong.mean() > 3 * right.mean()


def test_extra_visible_fraction_uses_each_instance_model(extra_scene):
    scene, _ = extra_scene
    models = {"ur5": (scene.model_vertices, scene.model_faces)}
    models.update({n: (v, f) for n, v, f in scene.extra_models})
    for j, T in enumerate(scene.gt_poses):
        v, f = models[scene.gt_model_names[j]]
        samples, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 20000, seed=7)
        d, _ = cKDTree(scene.scene_points[scene.scene_labels == j]).query(samples @ T[:3, :3].T + T[:3, 3])
        recount = np.mean(d <= SCAN.visibility_radius_m)
        assert 0.05 < scene.visible_fraction[j] < 1
        assert abs(recount - scene.visible_fraction[j]) < 0.04


def test_extra_robots_do_not_collide_and_distractors_are_not_targets(extra_scene):
    scene, seen = extra_scene
    layout = seen["layout"]
    assert (layout.mesh_labels == -2).sum() == 2
    assert_no_robot_collisions(layout, seen["cfg"].instance_clearance_m)
    targets = [load_robot("ur5"), load_robot("xarm7")]
    for dv, _ in seen["distractors"]:
        assert not any(len(dv) == len(tv) and np.array_equal(dv, tv) for tv, _ in targets)


def test_default_pool_excludes_every_target(monkeypatch):
    # ur5 + ur10 + panda as targets leave only xarm7 in the default distractor pool
    seen = capture_layout(monkeypatch)
    cfg = small(extra_robots=["ur10", "panda"], n_instances=1, n_extra_instances=1, n_distractors=2,
                cell=small_cell(floor_x_m=10.0, floor_y_m=8.0, n_car_bodies=0))

    class LayoutOnly(Exception):
        pass

    def no_scan(*args):  # only the layout is needed
        raise LayoutOnly

    monkeypatch.setattr(demo, "scan_cell", no_scan)
    with pytest.raises(LayoutOnly):
        make_demo_scene(cfg)
    xarm7 = load_robot("xarm7")
    assert len(seen["distractors"]) == 2
    assert all(np.array_equal(v, xarm7[0]) for v, _ in seen["distractors"])
    assert np.array_equal(seen["layout"].instance_models, [0, 1, 2])


def test_target_names_must_be_unique_and_distractors_not_targets():
    with pytest.raises(ValueError, match="repeats the main robot"):
        make_demo_scene(small(extra_robots=["ur5"]))
    with pytest.raises(ValueError, match="repeats an earlier extra robot"):
        make_demo_scene(small(extra_robots=["xarm7", "xarm7"]))
    with pytest.raises(ValueError, match="repeats the main robot"):  # file stem equals the builtin name
        make_demo_scene(small(extra_robots=["/some/where/ur5.urdf"]))
    with pytest.raises(ValueError, match="must not be one"):
        make_demo_scene(small(extra_robots=["xarm7"], distractors=["panda", "xarm7"]))
    with pytest.raises(ValueError, match="no distractor models left"):
        make_demo_scene(small(extra_robots=["ur10", "panda", "xarm7"]))


def test_build_cell_extra_counts_checked():
    t = toy_robot(0.5, 0.5)
    with pytest.raises(ValueError, match="extra_counts"):
        build_cell(small_cell(), t, [], np.random.default_rng(0), extra_targets=[t], extra_counts=[1, 2])
    # without counts each extra model gets cfg.n_instances instances
    L = build_cell(small_cell(n_instances=2, n_distractors=0), t, [], np.random.default_rng(0),
                   extra_targets=[toy_robot(0.3, 0.4)])
    assert np.array_equal(L.instance_models, [0, 0, 1, 1])
    assert sorted(L.mesh_labels[L.mesh_labels >= 0]) == [0, 1, 2, 3]


def test_hydra_structured_config_with_options():
    from omegaconf import OmegaConf

    merged = OmegaConf.merge(OmegaConf.structured(DemoConfig), OmegaConf.from_dotlist(
        ["extra_robots=[xarm7]", "n_extra_instances=1", "cell.rail_probability=0.5"]))
    obj = OmegaConf.to_object(merged)
    assert obj.extra_robots == ["xarm7"] and obj.n_extra_instances == 1
    assert obj.cell.rail_probability == 0.5


# ----------------------------------------------------------------------------
# linear rails


def rail_frame(v):
    """Centre (2,), unit direction (2,), half length, half width of a rail mesh's footprint."""
    c = 0.5 * (v[:, :2].min(0) + v[:, :2].max(0))
    xy = v[:, :2] - v[:, :2].mean(0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    u = vt[0]
    a, b = xy @ u, xy @ np.array([-u[1], u[0]])
    c = v[:, :2].mean(0) + u * (a.max() + a.min()) / 2 + np.array([-u[1], u[0]]) * (b.max() + b.min()) / 2
    return c, u, (a.max() - a.min()) / 2, (b.max() - b.min()) / 2


@pytest.fixture(scope="module")
def rail_layout():
    cfg = small_cell(floor_x_m=10.0, floor_y_m=8.0, n_instances=2, n_distractors=1, pedestal_probability=0.5,
                     **RAILS)
    L = build_cell(cfg, load_robot("ur5"), [load_robot("panda")], np.random.default_rng(2),
                   extra_targets=[load_robot("xarm7")], extra_counts=[1])
    return cfg, L


def test_every_robot_stands_on_a_rail(rail_layout):
    cfg, L = rail_layout
    top = cfg.rail_height_m + cfg.rail_carriage_height_m
    poses = np.concatenate([L.instance_poses, L.distractor_poses])
    assert len(L.instance_poses) == 3 and len(L.distractor_poses) == 1
    assert np.allclose(poses[:, 2, 3], top)
    assert "pedestal" not in L.mesh_names
    rails = [v for (v, _), n in zip(L.meshes, L.mesh_names) if n == "rail"]
    assert len(rails) == len(poses)
    assert all(lab == -1 for lab, n in zip(L.mesh_labels, L.mesh_names) if n == "rail")
    for T in poses:
        # exactly one rail whose carriage top is right under the robot base
        under = []
        for v in rails:
            plate = v[np.isclose(v[:, 2], top)]
            if len(plate) and np.allclose(plate[:, :2].mean(0), T[:2, 3], atol=1e-9):
                under.append(v)
        assert len(under) == 1
        v = under[0]
        assert np.isclose(v[:, 2].min(), 0.0) and np.isclose(v[:, 2].max(), top)
        _, _, half_len, half_w = rail_frame(v)
        assert cfg.rail_length_min_m / 2 - 1e-9 <= half_len <= cfg.rail_length_max_m / 2 + 1e-9
        assert cfg.rail_width_m / 2 - 1e-9 <= half_w <= cfg.rail_width_m / 2 + 0.03 + 1e-9


def test_rail_directions_and_robot_yaws_are_independent(rail_layout):
    _, L = rail_layout
    rails = [v for (v, _), n in zip(L.meshes, L.mesh_names) if n == "rail"]
    dirs = np.array([np.arctan2(*rail_frame(v)[1][::-1]) % np.pi for v in rails])
    assert np.ptp(dirs) > 0.1  # not all parallel
    yaws = np.arctan2(L.instance_poses[:, 1, 0], L.instance_poses[:, 0, 0]) % np.pi
    assert not np.allclose(np.sort(dirs[: len(yaws)]), np.sort(yaws), atol=1e-3)


def test_rails_do_not_overlap_other_objects(rail_layout):
    cfg, L = rail_layout
    assert_no_robot_collisions(L, cfg.instance_clearance_m)
    top = cfg.rail_height_m + cfg.rail_carriage_height_m
    robots = robot_meshes(L)
    for k, ((v, _), name) in enumerate(zip(L.meshes, L.mesh_names)):
        if name != "rail":
            continue
        plate = v[np.isclose(v[:, 2], top)][:, :2].mean(0)
        own = [i for i, T in robots if np.allclose(T[:2, 3], plate, atol=1e-9)]
        assert len(own) == 1
        c, u, half_len, half_w = rail_frame(v)
        n = np.array([-u[1], u[0]])
        for i, ((w, _), other) in enumerate(zip(L.meshes, L.mesh_names)):
            if i in (k, *own) or other in ("floor", "fence"):
                continue
            low = w[w[:, 2] < 2.0]  # overhead cable trays may span a rail
            a, b = (low[:, :2] - c) @ u, (low[:, :2] - c) @ n
            inside = (np.abs(a) < half_len) & (np.abs(b) < half_w)
            assert not inside.any(), f"{other} stands on a rail"
        # the track is inside the floor footprints, so a scanner tripod keeps off it
        fp = L.footprints
        gap = np.linalg.norm(v[:, None, :2] - fp[None, :, :2], axis=-1) - fp[None, :, 2]
        beams = np.abs((v[:, :2] - c) @ n) <= cfg.rail_width_m / 2 + 1e-9
        assert np.all(gap.min(axis=1)[beams] <= 1e-9)


def test_rail_that_does_not_fit_falls_back_to_the_floor():
    cfg = small_cell(n_instances=2, n_distractors=0, pedestal_probability=0.0, rail_probability=1.0,
                     rail_length_min_m=30.0, rail_length_max_m=30.0, max_placement_tries=2)
    L = build_cell(cfg, toy_robot(0.5, 0.5), [], np.random.default_rng(0))
    assert "rail" not in L.mesh_names
    assert np.all(L.instance_poses[:, 2, 3] == 0.0)


def test_scan_with_extras_and_rails():
    cfg = small(extra_robots=["xarm7"], n_extra_instances=1, n_distractors=1,
                cell=small_cell(floor_x_m=10.0, floor_y_m=8.0, **RAILS))
    s = make_demo_scene(cfg)
    top = cfg.cell.rail_height_m + cfg.cell.rail_carriage_height_m
    assert s.gt_model_names == ["ur5", "ur5", "xarm7"]
    assert np.allclose(s.gt_poses[:, 2, 3], top)
    models = {"ur5": (s.model_vertices, s.model_faces), "xarm7": s.extra_models[0][1:]}
    for j, T in enumerate(s.gt_poses):
        pts = s.scene_points[s.scene_labels == j]
        assert len(pts) > 200
        assert surface_distance(posed(models[s.gt_model_names[j]], T), pts).mean() < 0.01
        # the rail under the robot is background: points just below the base are -1
        near = np.linalg.norm(s.scene_points[:, :2] - T[:2, 3], axis=1) < 0.6
        low = near & (s.scene_points[:, 2] > 0.03) & (s.scene_points[:, 2] < top - 0.01)
        assert low.sum() > 20 and np.all(s.scene_labels[low] < 0)
    assert np.array_equal(s.scene_points, make_demo_scene(cfg).scene_points)  # still deterministic
