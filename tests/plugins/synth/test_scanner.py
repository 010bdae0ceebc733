"""Cell layout and scanner simulation: geometry, labels, noise and visibility are consistent."""

from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

from plugins.synth.cell import CellConfig, build_cell
from plugins.synth.robots import load_robot
from plugins.synth.scanner import ScannerConfig, scan_cell

# small and coarse so the module runs in a few seconds
CELL = CellConfig(floor_x_m=10.0, floor_y_m=8.0, n_instances=3, n_distractors=1, pedestal_probability=0.5)
SCAN = ScannerConfig(n_stations=3, angular_step_deg=0.35, visibility_samples=8000)


@pytest.fixture(scope="module")
def models():
    return load_robot("ur5"), [load_robot("xarm7")]


@pytest.fixture(scope="module")
def layout(models):
    target, distractors = models
    return build_cell(CELL, target, distractors, np.random.default_rng(3))


@pytest.fixture(scope="module")
def scan(layout):
    return scan_cell(layout, SCAN, np.random.default_rng(4))


@pytest.fixture(scope="module")
def clean_scan(layout):
    cfg = replace(
        SCAN, range_noise_sigma_m=0.0, range_noise_per_m=0.0, mixed_pixel_probability=0.0,
        stray_outlier_fraction=0.0,
    )
    return scan_cell(layout, cfg, np.random.default_rng(4))


def _distance_to_instance(layout, j, points):
    T = layout.instance_poses[j]
    v = layout.model_vertices @ T[:3, :3].T + T[:3, 3]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(layout.model_faces.astype(np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_layout_contents(layout):
    J = CELL.n_instances
    assert layout.instance_poses.shape == (J, 4, 4)
    assert len(layout.meshes) == len(layout.mesh_labels) == len(layout.mesh_names)
    assert layout.mesh_labels.dtype == np.int32
    assert sorted(layout.mesh_labels[layout.mesh_labels >= 0]) == list(range(J))
    assert (layout.mesh_labels == -2).sum() == CELL.n_distractors
    for name in ("floor", "fence", "table", "cabinet"):
        assert name in layout.mesh_names
    R = layout.instance_poses[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.allclose(R[:, 2], [0, 0, 1])  # upright, yaw only
    # on the floor, or on a pedestal whose height is in the pose
    z = layout.instance_poses[:, 2, 3]
    assert np.all((z == 0) | ((z >= CELL.pedestal_height_min_m) & (z <= CELL.pedestal_height_max_m)))
    # each instance mesh is exactly the model mapped by its pose
    for j in range(J):
        v, f = layout.meshes[int(np.flatnonzero(layout.mesh_labels == j)[0])]
        T = layout.instance_poses[j]
        assert np.allclose(v, layout.model_vertices @ T[:3, :3].T + T[:3, 3])
        assert np.array_equal(f, layout.model_faces)


def test_instance_footprints_do_not_collide(layout):
    xy = layout.instance_poses[:, :2, 3]
    r = np.linalg.norm(layout.model_vertices[:, :2], axis=1).max()  # bounding circle of the model
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    iu = np.triu_indices(len(xy), 1)
    assert np.all(d[iu] >= 2 * r + CELL.instance_clearance_m - 1e-9)
    # no other mesh comes inside a target robot's bounding cylinder (except its pedestal and the floor)
    for k, ((v, _), lab, name) in enumerate(zip(layout.meshes, layout.mesh_labels, layout.mesh_names)):
        if lab >= 0 or name in ("floor", "pedestal"):
            continue
        dd = np.linalg.norm(v[:, None, :2] - xy[None], axis=-1)
        assert dd.min() > r - 1e-6, f"{name} intrudes into a robot"


def test_scan_arrays(scan, layout):
    n = len(scan.points)
    assert 50_000 < n < 2_000_000
    assert scan.points.dtype == np.float32 and scan.points.shape == (n, 3)
    assert scan.labels.dtype == np.int32 and scan.labels.shape == (n,)
    assert scan.station_index.dtype == np.int16
    assert set(np.unique(scan.station_index)) == set(range(SCAN.n_stations))
    assert scan.visible_fraction.shape == (CELL.n_instances,)
    assert set(np.unique(scan.labels)) <= {-2, -1, *range(CELL.n_instances)}
    assert (scan.labels == -2).sum() > 100  # the distractor is seen, and labelled as such
    for j in range(CELL.n_instances):
        assert (scan.labels == j).sum() > 300
    # stations: inside the fence at tripod height, away from every footprint
    st = scan.stations
    x0, x1, y0, y1 = layout.fence_xy
    assert np.all((st[:, 0] > x0) & (st[:, 0] < x1) & (st[:, 1] > y0) & (st[:, 1] < y1))
    assert np.all((st[:, 2] >= 1.5) & (st[:, 2] <= 1.8))
    fp = layout.footprints
    gap = np.linalg.norm(st[:, None, :2] - fp[None, :, :2], axis=-1) - fp[None, :, 2]
    assert gap.min() >= SCAN.station_clearance_m - 1e-9
    # the floor is the lowest surface; nothing real is below it
    real = scan.range_sigma > 0
    assert np.quantile(scan.points[real, 2], 0.001) > -0.05


def test_noise_free_points_lie_on_their_instance(clean_scan, layout):
    for j in range(CELL.n_instances):
        d = _distance_to_instance(layout, j, clean_scan.points[clean_scan.labels == j])
        assert d.max() < 5e-4  # float32 coordinates of a ~5 m cell


def test_noisy_points_are_within_their_noise(scan, layout):
    for j in range(CELL.n_instances):
        sel = scan.labels == j
        d = _distance_to_instance(layout, j, scan.points[sel])
        sigma = scan.range_sigma[sel]
        assert np.all(sigma >= SCAN.range_noise_sigma_m)
        # a range error e moves a point at most |e| off the surface
        assert np.all(d <= 5.5 * sigma + 5e-4)
        # ... and most points are much closer than the worst case
        assert np.median(d) < 2 * SCAN.range_noise_sigma_m
        # noise is really there
        assert np.median(d) > 0.1 * SCAN.range_noise_sigma_m


def test_outliers_exist_and_are_background(layout):
    cfg = replace(SCAN, stray_outlier_fraction=0.01, n_stations=1)
    s = scan_cell(layout, cfg, np.random.default_rng(5))
    stray = s.range_sigma == 0
    assert stray.sum() > 1000
    assert np.all(s.labels[stray] == -1)


def test_visible_fraction_matches_independent_recount(scan, layout):
    samples, _ = trimesh.sample.sample_surface(
        trimesh.Trimesh(layout.model_vertices, layout.model_faces, process=False), 20000, seed=7
    )
    for j in range(CELL.n_instances):
        T = layout.instance_poses[j]
        world = samples @ T[:3, :3].T + T[:3, 3]
        pts = scan.points[scan.labels == j]
        d, _ = cKDTree(pts).query(world, k=1)
        recount = np.mean(d <= SCAN.visibility_radius_m)
        assert 0.05 < scan.visible_fraction[j] < 1.0
        assert abs(recount - scan.visible_fraction[j]) < 0.03


def test_more_stations_see_more(layout):
    one = scan_cell(layout, replace(SCAN, n_stations=1), np.random.default_rng(6))
    four = scan_cell(layout, replace(SCAN, n_stations=4), np.random.default_rng(6))
    assert four.visible_fraction.mean() > one.visible_fraction.mean() + 0.05


def test_surface_mode_samples_every_mesh_all_around(layout):
    """mode "surface": no stations, each mesh's points in proportion to its area, hidden faces
    included (a robot is seen all around), within the isotropic noise of its surface."""
    cfg = replace(SCAN, mode="surface", surface_density_per_m2=8000.0, range_noise_sigma_m=0.002)
    sampled = scan_cell(layout, cfg, np.random.default_rng(8))
    assert len(sampled.stations) == 0 and np.all(sampled.station_index == 0)
    assert sampled.points.dtype == np.float32 and len(sampled.points) == len(sampled.labels)
    for j in range(CELL.n_instances):
        mesh = layout.meshes[layout.mesh_names.index(f"instance_{j}")]
        area = trimesh.Trimesh(*mesh, process=False).area
        count = int((sampled.labels == j).sum())
        assert abs(count - area * 8000.0) < 5 * np.sqrt(area * 8000.0)     # Poisson around the mean
        d = _distance_to_instance(layout, j, sampled.points[sampled.labels == j])
        assert np.median(d) < 0.003 and d.max() < 6 * 0.002 + 5e-4
        assert sampled.visible_fraction[j] > 0.95                           # what a scan never reaches
    assert sampled.visible_fraction.min() > scan_cell(layout, SCAN, np.random.default_rng(4)).visible_fraction.max()


def test_unknown_scanner_mode_is_an_error(layout):
    with pytest.raises(ValueError, match="scanner.mode must be 'tls' or 'surface'"):
        scan_cell(layout, replace(SCAN, mode="lidar"), np.random.default_rng(0))
    with pytest.raises(ValueError, match="scanner.surface_density_per_m2"):
        scan_cell(layout, replace(SCAN, mode="surface", surface_density_per_m2=0.0), np.random.default_rng(0))
