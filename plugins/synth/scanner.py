"""Terrestrial laser scanner (TLS) simulation by ray casting a cell layout.

Each station sweeps a regular azimuth x elevation grid from tripod height, as a
phase-shift / time-of-flight TLS does, so point density falls off with range
and occlusion shadows come from the geometry itself. The stations are merged
into one registered cloud in the world frame.

Error model per return (all vectorised over the range image of one station):

* range noise along the beam, sigma = (sigma0 + k * range) / max(cos(incidence), c_min);
* dropout (no return) with probability
  base + grazing * (1 - cos(incidence))**2 + far * (range / max_range)**2;
* mixed pixels: at depth discontinuities the footprint straddles a near and a
  far surface and the returned range lies in between (label -1);
* stray returns: random ranges along random beams (dust, multipath; label -1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plugins.lib.meshes import sample_mesh_surface, triangle_areas
from plugins.lib.voxels import first_in_voxel

from .cell import LABEL_BACKGROUND, CellLayout

__all__ = [
    "ScannerConfig",
    "ScanResult",
    "scan_cell",
    "place_stations",
    "visible_fraction",
]


@dataclass
class ScannerConfig:
    """Scanner and survey parameters (metres, degrees). Primitive fields only (Hydra)."""

    n_stations: int = 4
    station_height_min_m: float = 1.5
    station_height_max_m: float = 1.8
    # Tripod stays this far from any floor footprint.
    station_clearance_m: float = 0.4
    # Stations are chosen among spots this far from the nearest target robot.
    station_robot_distance_min_m: float = 1.5
    station_robot_distance_max_m: float = 5.0
    # 0.15 deg = 2.6 mm/m: 1.05 cm point spacing on a robot 4 m away; a finer
    # step multiplies point count and ray-casting time by its inverse square.
    angular_step_deg: float = 0.15
    elevation_min_deg: float = -60.0
    elevation_max_deg: float = 90.0
    min_range_m: float = 0.6
    max_range_m: float = 30.0
    range_noise_sigma_m: float = 0.0025
    range_noise_per_m: float = 0.0001
    # Noise grows as 1 / max(cos(incidence), this): a grazing beam's footprint
    # is elongated and the range it returns is an average across it.
    incidence_noise_min_cos: float = 0.1
    dropout_base: float = 0.01
    dropout_grazing: float = 0.4
    dropout_far: float = 0.3
    # Depth jump (metres) between neighbouring beams that counts as an edge.
    mixed_pixel_jump_m: float = 0.05
    # Probability that an edge pixel returns a blended range.
    mixed_pixel_probability: float = 0.3
    # Fraction of all beams that return a stray point at a random range.
    stray_outlier_fraction: float = 0.0005
    # Mean distance beyond min_range of stray returns (exponential).
    stray_range_scale_m: float = 2.0
    # Per-station rigid registration error of the merged survey (0 = perfect).
    registration_sigma_m: float = 0.0
    registration_sigma_deg: float = 0.0
    # visible_fraction: surface samples per instance and match radius.
    visibility_samples: int = 20000
    visibility_radius_m: float = 0.015
    # "tls": the ray-cast survey above. "surface": no scanner at all, every mesh sampled all
    # around (hidden and inner faces too) at surface_density_per_m2 points per square metre
    # with isotropic Gaussian noise range_noise_sigma_m: how clouds sampled from CAD or
    # photogrammetry meshes look, which the network must not mistake for something else.
    mode: str = "tls"
    surface_density_per_m2: float = 10000.0
    # Export as TLS software does: the merged cloud subsampled to one point per voxel of this
    # edge (metres; the first point of each voxel, a real return, is kept), e.g. 0.01. 0: raw.
    # visible_fraction is measured on the raw returns either way.
    export_voxel_m: float = 0.0
    # Heavy occlusion of a survey: per target robot and station, with this probability an opaque
    # screen stands between them (just outside the robot's footprint, as wide as the robot),
    # its top on the line of sight to the height below which lies a uniform draw in
    # [cover_min, cover_max] of the robot's surface area: only what rises above it, or shows
    # around it from the other stations, is scanned. 0 draws nothing.
    view_screen_probability: float = 0.0
    view_screen_cover_min: float = 0.75
    view_screen_cover_max: float = 1.0


@dataclass
class ScanResult:
    """A merged multi-station scan.

    Attributes:
        points: (N,3) float32, metres, world frame.
        labels: (N,) int32, ``mesh_labels`` of the mesh each beam hit: j >= 0
            target instance j (of model ``layout.instance_models[j]``), -1
            background, -2 distractor robot; mixed pixels and stray returns are -1.
        station_index: (N,) int16, station that measured each point.
        range_sigma: (N,) float32, metres, standard deviation of the range
            noise applied to each point (along its beam); 0 for outliers.
        stations: (S,3) float64, metres, scanner origins in the world frame.
        visible_fraction: (J,) float64. For target instance j: the fraction of
            ``cfg.visibility_samples`` area-uniform random samples of its model's
            surface (``layout.instance_model(j)``), mapped to the world by ``instance_poses[j]``, that lie
            within ``cfg.visibility_radius_m`` (Euclidean) of at least one
            scan point labelled j. Surface that no station can see (inside
            joints, the base plate on the floor) counts as not observed, so
            even a fully surrounded robot stays below 1.
    """

    points: np.ndarray
    labels: np.ndarray
    station_index: np.ndarray
    range_sigma: np.ndarray
    stations: np.ndarray
    visible_fraction: np.ndarray


def visible_fraction(
    points: np.ndarray,
    labels: np.ndarray,
    layout: CellLayout,
    n_samples: int,
    radius: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Observed fraction of each target instance's surface (see :class:`ScanResult`).

    Args:
        points: (N,3) scan points, world frame. labels: (N,) int32.

    Returns:
        (J,) float64 in [0, 1].
    """
    from scipy.spatial import cKDTree

    J = len(layout.instance_poses)
    out = np.zeros(J)
    if J == 0:
        return out
    # one sample set per model, main target first (the only draw without extra models)
    samples = [sample_mesh_surface(v, f, n_samples, rng) for v, f in layout.models]
    for j in range(J):
        pj = points[labels == j]
        if len(pj) == 0:
            continue
        T = layout.instance_poses[j]
        sw = samples[int(layout.instance_models[j])] @ T[:3, :3].T + T[:3, 3]
        d, _ = cKDTree(pj).query(sw, k=1, distance_upper_bound=radius)
        out[j] = np.mean(np.isfinite(d))
    return out


def place_stations(
    layout: CellLayout, cfg: ScannerConfig, rng: np.random.Generator, scene=None
) -> np.ndarray:
    """Tripod positions inside the fence, around the robots, clear of all footprints.

    Mimics a survey crew: each next station is the admissible spot that adds
    the most new views of the target robots, where a view of robot j counts if
    the line of sight to it is free (when ``scene`` is given), weighted by
    closeness and by how far its viewing azimuth is from the stations already
    looking at j. This surrounds the robots instead of filling the corners.

    Args:
        layout: the cell. cfg: scanner parameters. rng: randomness.
        scene: optional open3d ``RaycastingScene`` of the layout for the
            line-of-sight test.

    Returns:
        (S,3) float64 station origins, metres (z = instrument height).

    Raises:
        ValueError: fewer admissible spots than stations.
    """
    xmin, xmax, ymin, ymax = layout.fence_xy + [0.3, -0.3, 0.3, -0.3]
    cand = rng.uniform([xmin, ymin], [xmax, ymax], size=(3000, 2))
    fp = layout.footprints
    if len(fp):
        d = np.linalg.norm(cand[:, None] - fp[None, :, :2], axis=-1) - fp[None, :, 2]
        cand = cand[np.all(d >= cfg.station_clearance_m, axis=1)]
    if len(cand) < cfg.n_stations:
        raise ValueError(
            f"only {len(cand)} free spots for {cfg.n_stations} scanner stations; "
            "reduce clutter or station_clearance_m"
        )
    z = rng.uniform(cfg.station_height_min_m, cfg.station_height_max_m, len(cand))
    origins = np.c_[cand, z]
    J = len(layout.instance_poses)
    if J == 0:
        idx = rng.choice(len(cand), cfg.n_stations, replace=False)
        return origins[idx]

    # aim at each robot's vertical middle
    mid = np.array([0.5 * (v[:, 2].min() + v[:, 2].max()) for v, _ in layout.models])
    mid_z = mid[layout.instance_models]
    targets = layout.instance_poses[:, :3, 3] + np.c_[np.zeros((J, 2)), mid_z]
    vec = targets[None] - origins[:, None]  # (C,J,3)
    dist = np.linalg.norm(vec, axis=-1)
    dxy = np.linalg.norm(vec[..., :2], axis=-1)
    azim = np.arctan2(vec[..., 1], vec[..., 0])
    ok = (dxy >= cfg.station_robot_distance_min_m) & (dxy <= cfg.station_robot_distance_max_m)
    if scene is not None:
        rays = np.concatenate([np.broadcast_to(origins[:, None], vec.shape), vec / dist[..., None]], -1)
        # stop short of the robot's own bounding circle: only occluders in front count
        tfar = np.maximum(dist - layout.instance_radii[None], 0.05)
        ok &= ~_occluded(scene, rays.reshape(-1, 6), tfar.reshape(-1)).reshape(dist.shape)
    quality = np.where(ok, 1.0 / np.maximum(dist, 1.0), 0.0)  # (C,J)

    chosen: list[int] = []
    seen_az = [np.zeros(0) for _ in range(J)]
    for _ in range(cfg.n_stations):
        novelty = np.ones_like(quality)
        for j in range(J):
            if len(seen_az[j]):
                da = np.abs(np.angle(np.exp(1j * (azim[:, j, None] - seen_az[j][None]))))
                novelty[:, j] = np.minimum(da.min(axis=1) / (np.pi / 2), 1.0)
        # robots seen by fewer stations so far count more
        need = 1.0 / (1.0 + np.array([len(a) for a in seen_az]))
        score = (quality * novelty * need[None]).sum(axis=1)
        score += 1e-3 * rng.random(len(score))  # random tie-break among equal spots
        if chosen:
            # never two tripods closer than 1 m
            near = np.linalg.norm(cand[:, None] - cand[chosen][None], axis=-1).min(axis=1) < 1.0
            score[near] = -np.inf
        i = int(np.argmax(score))
        chosen.append(i)
        for j in range(J):
            if ok[i, j]:
                seen_az[j] = np.append(seen_az[j], azim[i, j])
    return origins[chosen]


def _occluded(scene, rays: np.ndarray, tfar: np.ndarray) -> np.ndarray:
    """(R,) bool: does anything lie on each ray (R,6) before its tfar (R,)?"""
    import open3d as o3d

    ans = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    return ans["t_hit"].numpy() < tfar


def _scene_from_layout(layout: CellLayout):
    """One open3d ray-casting scene of all meshes plus a per-triangle label table."""
    import open3d as o3d

    verts, faces, tri_label, off = [], [], [], 0
    for (v, f), lab in zip(layout.meshes, layout.mesh_labels):
        verts.append(v)
        faces.append(f + off)
        tri_label.append(np.full(len(f), lab, np.int32))
        off += len(v)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.concatenate(verts).astype(np.float32)),
        o3d.core.Tensor(np.concatenate(faces).astype(np.uint32)),
    )
    return scene, np.concatenate(tri_label)


def _mixed_pixels(r: np.ndarray, cfg: ScannerConfig, rng: np.random.Generator):
    """Blend ranges at depth edges of a range image.

    Args:
        r: (n_el, n_az) float64 ranges, inf where no return.

    Returns:
        (new ranges (n_el, n_az), mask of blended pixels (n_el, n_az) bool).
    """
    # neighbours: azimuth wraps around a full turn, elevation does not
    nbrs = [np.roll(r, 1, axis=1), np.roll(r, -1, axis=1)]
    pad = np.full((1, r.shape[1]), np.inf)
    nbrs += [np.vstack([pad, r[:-1]]), np.vstack([r[1:], pad])]
    nb = np.stack(nbrs)  # (4, n_el, n_az)
    both = np.isfinite(nb) & np.isfinite(r)[None]
    # misses (inf) are replaced before subtracting so no inf - inf is formed
    nb = np.where(both, nb, 0.0)
    jump = np.where(both, np.abs(nb - np.where(np.isfinite(r), r, 0.0)[None]), 0.0)
    k = np.argmax(jump, axis=0)
    big = np.take_along_axis(jump, k[None], 0)[0]
    edge = big > cfg.mixed_pixel_jump_m
    mixed = edge & (rng.random(r.shape) < cfg.mixed_pixel_probability)
    other = np.take_along_axis(nb, k[None], 0)[0]
    u = rng.uniform(0.1, 0.9, r.shape)
    out = r.copy()
    out[mixed] += u[mixed] * (other[mixed] - r[mixed])
    return out, mixed


def _scan_station(
    scene, tri_label: np.ndarray, origin: np.ndarray, cfg: ScannerConfig, rng: np.random.Generator
):
    """Points (M,3) float64, labels (M,) int32, sigma (M,) float32 seen from one station."""
    import open3d as o3d

    step = np.deg2rad(cfg.angular_step_deg)
    az = rng.uniform(0, step) + np.arange(0.0, 2 * np.pi - 1e-9, step)
    el = np.arange(np.deg2rad(cfg.elevation_min_deg), np.deg2rad(cfg.elevation_max_deg) + 1e-9, step)
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    d = np.stack(
        [ce * np.cos(az)[None], ce * np.sin(az)[None], np.broadcast_to(se, (len(el), len(az)))], -1
    )  # (n_el, n_az, 3) unit directions
    rays = np.concatenate([np.broadcast_to(origin, d.shape), d], -1).reshape(-1, 6)
    ans = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    t = ans["t_hit"].numpy().astype(np.float64).reshape(len(el), len(az))
    prim = ans["primitive_ids"].numpy().reshape(len(el), len(az))
    normal = ans["primitive_normals"].numpy().reshape(len(el), len(az), 3)

    hit = np.isfinite(t) & (t >= cfg.min_range_m) & (t <= cfg.max_range_m)
    t = np.where(hit, t, np.inf)
    cos_inc = np.abs(np.einsum("ijk,ijk->ij", d, normal))
    cos_inc = np.where(hit, cos_inc, 1.0)

    r, mixed = _mixed_pixels(t, cfg, rng)
    labels = np.where(hit, tri_label[np.where(hit, prim, 0)], LABEL_BACKGROUND).astype(np.int32)
    labels[mixed] = LABEL_BACKGROUND

    sigma = (cfg.range_noise_sigma_m + cfg.range_noise_per_m * np.where(hit, t, 0.0)) / np.maximum(
        cos_inc, cfg.incidence_noise_min_cos
    )
    sigma = np.where(mixed, 0.0, sigma)
    r = r + sigma * rng.standard_normal(r.shape)

    p_drop = (
        cfg.dropout_base
        + cfg.dropout_grazing * (1.0 - cos_inc) ** 2
        + cfg.dropout_far * (np.where(hit, t, 0.0) / cfg.max_range_m) ** 2
    )
    keep = hit & (rng.random(r.shape) >= p_drop)

    # stray returns on any beam, also those that hit nothing
    stray = rng.random(r.shape) < cfg.stray_outlier_fraction
    # Dust and multipath returns cluster at short range; before a hit they
    # cannot lie behind the surface.
    r_max = np.where(hit, t, cfg.max_range_m)
    r_stray = np.minimum(cfg.min_range_m + rng.exponential(cfg.stray_range_scale_m, r.shape), r_max)
    r = np.where(stray, r_stray, r)
    labels = np.where(stray, LABEL_BACKGROUND, labels)
    sigma = np.where(stray, 0.0, sigma)
    keep |= stray

    pts = origin + d[keep] * r[keep][:, None]
    return pts, labels[keep], sigma[keep].astype(np.float32)


def _perturb(rng: np.random.Generator, cfg: ScannerConfig) -> np.ndarray:
    """Random small rigid transform (4,4) modelling station registration error."""
    T = np.eye(4)
    if cfg.registration_sigma_deg > 0:
        from scipy.spatial.transform import Rotation

        rv = rng.standard_normal(3) * np.deg2rad(cfg.registration_sigma_deg)
        T[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
    T[:3, 3] = rng.standard_normal(3) * cfg.registration_sigma_m
    return T


def _sample_cell(layout: CellLayout, cfg: ScannerConfig, rng: np.random.Generator) -> ScanResult:
    """scanner.mode "surface": every mesh of the layout sampled area-uniformly, a Poisson number of
    points of mean area x ``surface_density_per_m2``, with isotropic noise; no stations."""
    if cfg.surface_density_per_m2 <= 0:
        raise ValueError(f"scanner.surface_density_per_m2 must be > 0, got {cfg.surface_density_per_m2}")
    pts, labs = [], []
    for (vertices, faces), label in zip(layout.meshes, layout.mesh_labels):
        area = triangle_areas(vertices, faces).sum()
        count = int(rng.poisson(area * cfg.surface_density_per_m2))
        if count == 0 or area <= 0:
            continue
        pts.append(sample_mesh_surface(vertices, faces, count, rng))
        labs.append(np.full(count, label, np.int32))
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    points = (points + rng.normal(0.0, cfg.range_noise_sigma_m, points.shape)).astype(np.float32)
    labels = np.concatenate(labs) if labs else np.zeros(0, np.int32)
    vis = visible_fraction(points, labels, layout, cfg.visibility_samples, cfg.visibility_radius_m, rng)
    return ScanResult(points=points, labels=labels, station_index=np.zeros(len(points), np.int16),
                      range_sigma=np.full(len(points), cfg.range_noise_sigma_m, np.float32),
                      stations=np.zeros((0, 3)), visible_fraction=vis)


def _with_view_screens(layout: CellLayout, stations: np.ndarray, cfg: ScannerConfig,
                       rng: np.random.Generator) -> CellLayout:
    """The layout plus a screen between target robots and stations (see ScannerConfig.view_screen_*)."""
    from dataclasses import replace

    from .cell import _boxes, _merge, _rigid

    meshes, labels, names = list(layout.meshes), list(layout.mesh_labels), list(layout.mesh_names)
    panels = []
    for j, T in enumerate(layout.instance_poses):
        robot = meshes[names.index(f"instance_{j}")]
        heights = np.sort(sample_mesh_surface(robot[0], robot[1], 2000, rng)[:, 2])
        radius = float(layout.instance_radii[j])
        for origin in stations:
            if rng.random() >= cfg.view_screen_probability:
                continue
            cover = rng.uniform(cfg.view_screen_cover_min, cfg.view_screen_cover_max)
            towards = origin[:2] - T[:2, 3]
            distance = float(np.linalg.norm(towards))
            if distance < radius + 0.8:  # no room between the tripod and the robot
                continue
            # the top on the line of sight from the instrument to the height below which lies
            # `cover` of the robot's surface area
            aim = float(np.quantile(heights, cover))
            height = aim + (origin[2] - aim) * (radius + 0.25) / distance
            width = 2 * radius + 0.5
            panel = _merge([_boxes([[0, 0, height / 2]], [[width, 0.02, height]]),
                            _boxes([[-width / 2, 0, 0.02], [width / 2, 0, 0.02]], [[0.05, 0.5, 0.04]] * 2)])
            yaw = float(np.arctan2(towards[1], towards[0])) + np.pi / 2
            centre = T[:2, 3] + towards / distance * (radius + 0.25)
            panels.append((_rigid(panel[0], yaw, [*centre, 0.0]), panel[1]))
    for panel in panels:
        meshes.append(panel)
        labels.append(LABEL_BACKGROUND)
        names.append("screen")
    return replace(layout, meshes=meshes, mesh_labels=np.asarray(labels, np.int32), mesh_names=names)


def _first_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """(K,) int64 sorted indices of the first point (N, 3) in each occupied voxel of edge ``voxel``."""
    return np.sort(first_in_voxel(points, voxel, anchor="origin"))


def scan_cell(layout: CellLayout, cfg: ScannerConfig, rng: np.random.Generator) -> ScanResult:
    """Simulate a registered multi-station TLS survey of a cell.

    Args:
        layout: meshes in world coordinates with labels and instance poses.
        cfg: scanner parameters.
        rng: the only source of randomness (station placement, noise, dropout).

    Returns:
        :class:`ScanResult`; points of all stations concatenated in station order.
    """
    if cfg.mode == "surface":
        return _sample_cell(layout, cfg, rng)
    if cfg.mode != "tls":
        raise ValueError(f"scanner.mode must be 'tls' or 'surface', got {cfg.mode!r}")
    scene, tri_label = _scene_from_layout(layout)
    stations = place_stations(layout, cfg, rng, scene)
    if cfg.view_screen_probability > 0:
        layout = _with_view_screens(layout, stations, cfg, rng)
        scene, tri_label = _scene_from_layout(layout)
    pts, labs, sig, sta = [], [], [], []
    for s, origin in enumerate(stations):
        p, lab, sg = _scan_station(scene, tri_label, origin, cfg, rng)
        if cfg.registration_sigma_m > 0 or cfg.registration_sigma_deg > 0:
            T = _perturb(rng, cfg)
            # rotate about the station so the error does not grow with distance to the origin
            p = (p - origin) @ T[:3, :3].T + origin + T[:3, 3]
        pts.append(p.astype(np.float32))
        labs.append(lab)
        sig.append(sg)
        sta.append(np.full(len(p), s, np.int16))
    points = np.concatenate(pts)
    labels = np.concatenate(labs)
    station_index, range_sigma = np.concatenate(sta), np.concatenate(sig)
    # measured on the raw returns: what the scanner observed, the same for a raw and an exported
    # cloud (a 2 cm export leaves gaps wider than visibility_radius_m on surface it did see)
    vis = visible_fraction(
        points, labels, layout, cfg.visibility_samples, cfg.visibility_radius_m, rng
    )
    if cfg.export_voxel_m > 0:
        keep = _first_per_voxel(points, cfg.export_voxel_m)
        points, labels, station_index, range_sigma = points[keep], labels[keep], station_index[keep], range_sigma[keep]
    return ScanResult(
        points=points,
        labels=labels,
        station_index=station_index,
        range_sigma=range_sigma,
        stations=stations,
        visible_fraction=vis,
    )
