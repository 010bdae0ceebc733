"""Procedural manufacturing-cell layouts: robot instances among realistic clutter.

World frame: origin at the floor centre, z up, floor top at z = 0, metres.

Every object is a triangle mesh already in world coordinates. Footprints on the
floor are approximated by circles ``(x, y, r)`` and all collision tests are
circle-circle, which keeps placement vectorised and conservative. Robots own
two circles: a hard one (bounding circle of the posed mesh: nothing may enter)
and a soft one (hard + an envelope margin: only tables and fixtures, which in
real cells stand right next to the robot, may enter it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CellConfig", "CellLayout", "build_cell", "LABEL_BACKGROUND", "LABEL_DISTRACTOR"]

LABEL_BACKGROUND = -1
LABEL_DISTRACTOR = -2

Mesh = tuple[np.ndarray, np.ndarray]


@dataclass
class CellConfig:
    """Layout parameters; all lengths in metres, angles in radians.

    Only primitive fields so it can be a Hydra / OmegaConf structured config.
    Counts of clutter objects are upper bounds: an object that finds no free
    spot after ``max_placement_tries`` candidate batches is skipped, whereas a
    target robot that cannot be placed raises.
    """

    floor_x_m: float = 12.0
    floor_y_m: float = 10.0
    n_instances: int = 4
    # Distractor robots cycle through the meshes passed to build_cell.
    n_distractors: int = 1
    # Gap between robot bounding circles and to anything else with a hard footprint.
    instance_clearance_m: float = 0.3
    # Soft envelope around a robot that general clutter (not tables/fixtures) avoids.
    robot_envelope_margin_m: float = 0.6
    # Distance from robot bounding circles to the fence.
    wall_margin_m: float = 0.4
    pedestal_probability: float = 0.4
    pedestal_height_min_m: float = 0.3
    pedestal_height_max_m: float = 0.8
    # Linear rails (7th-axis tracks, labelled background): each robot (target or
    # distractor) is put on one with this probability, standing on a carriage
    # plate at a random spot along it, and then gets no pedestal. The rail
    # direction is random, the robot's yaw independent of it. A rail that finds
    # no free spot is dropped and the robot placed as without rails. 0 draws
    # nothing, so scenes stay those of a config without rails.
    rail_probability: float = 0.0
    rail_length_min_m: float = 2.5
    rail_length_max_m: float = 5.0
    rail_height_m: float = 0.2  # top of the track beams above the floor
    rail_width_m: float = 0.5
    rail_carriage_height_m: float = 0.05  # plate on the track the robot base stands on
    # Wall and ceiling mounts: each robot (drawn after the rail draw) hangs from a gantry beam
    # (base z axis down, lowest link 0.2-1.0 m above the floor) or sits on the side of a column
    # (base z axis horizontal) with these probabilities. Both 0 draw nothing, as rails.
    ceiling_mount_probability: float = 0.0
    wall_mount_probability: float = 0.0
    # Grow the floor (both sides by one factor) until the fenced area is at least this many
    # times the robots' footprint discs (radius + clearance), so cells of large arms or many
    # robots fit; 0 keeps the configured floor.
    floor_robot_area_factor: float = 0.0
    fences: bool = True
    fence_inset_m: float = 0.4  # floor visible outside the fence, as in a hall
    fence_height_m: float = 2.0
    fence_post_spacing_m: float = 1.5
    fence_wire_pitch_m: float = 0.05  # horizontal wires; vertical ones at twice this
    fence_wire_width_m: float = 0.004
    fence_door_width_m: float = 1.2
    # Opaque welding screens (1-2.4 m wide, 1.8-2.4 m tall) standing right next to robots,
    # as tables do: the heavy-occlusion cells. 0 draws nothing.
    n_screens: int = 0
    n_welding_tables: int = 3
    n_fixtures: int = 2
    n_car_bodies: int = 1
    n_cabinets: int = 3
    n_cable_trays: int = 2
    cable_tray_height_m: float = 2.7
    n_pallets: int = 3
    max_placement_tries: int = 50


@dataclass
class CellLayout:
    """A built cell.

    Attributes:
        meshes: K meshes ``(vertices (Vk,3) float64 metres world, faces (Fk,3) int64)``.
        mesh_labels: (K,) int32; j >= 0 for the j-th target instance,
            -1 background (floor, fence, clutter, pedestals, rails), -2 distractor robots.
        mesh_names: K names such as ``"floor"``, ``"instance_0"``, ``"table"``, ``"rail"``.
        instance_poses: (J,4,4) float64, model -> world: x_world = R x_model + t,
            where the model is ``instance_model(j)``. Includes the pedestal
            height, or rail height plus carriage, for robots standing on one.
        model_vertices: (V,3) float64 metres, main target robot model frame.
        model_faces: (F,3) int64.
        instance_radii: (J,) float64, bounding-circle radius of each instance (metres).
        distractor_poses: (D,4,4) float64 model -> world of distractor robots.
        footprints: (M,3) float64 ``(x, y, r)`` hard floor footprints of every
            object standing on the floor (robots, pedestals, clutter, tray
            posts); a scanner tripod must stay outside them.
        fence_xy: (4,) float64 ``(xmin, xmax, ymin, ymax)`` of the fenced area
            (the floor area if there are no fences).
        instance_models: (J,) int64, model of each target instance: 0 the main
            target (``model_vertices``/``model_faces``), m >= 1 ``extra_models[m-1]``.
            Instances are ordered main target first, then each extra model in turn.
            Defaults to all 0.
        extra_models: the extra target models ``(vertices (V,3) float64, faces (F,3) int64)``,
            model frame, as passed to :func:`build_cell`.
        floor_xy_m: (2,) float64 the floor's sides as built (larger than the config's when
            ``floor_robot_area_factor`` grew it).
    """

    meshes: list[Mesh]
    mesh_labels: np.ndarray
    mesh_names: list[str]
    instance_poses: np.ndarray
    model_vertices: np.ndarray
    model_faces: np.ndarray
    instance_radii: np.ndarray
    distractor_poses: np.ndarray
    footprints: np.ndarray
    fence_xy: np.ndarray = field(default_factory=lambda: np.zeros(4))
    instance_models: np.ndarray | None = None
    extra_models: list[Mesh] = field(default_factory=list)
    floor_xy_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.instance_models is None:
            self.instance_models = np.zeros(len(self.instance_poses), np.int64)
        self.instance_models = np.asarray(self.instance_models, np.int64)

    @property
    def models(self) -> list[Mesh]:
        """All target models: index 0 the main target, then ``extra_models``."""
        return [(self.model_vertices, self.model_faces), *self.extra_models]

    def instance_model(self, j: int) -> Mesh:
        """Model ``(vertices, faces)`` of target instance j, in its model frame."""
        return self.models[int(self.instance_models[j])]


# ----------------------------------------------------------------------------
# mesh primitives (vectorised: many parts per call)

_CUBE_V = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], np.float64
)
# Outward-wound triangles of _CUBE_V (index = 4x + 2y + z with x,y,z in {0,1}).
_CUBE_F = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # -x
        [4, 6, 7], [4, 7, 5],  # +x
        [0, 4, 5], [0, 5, 1],  # -y
        [2, 3, 7], [2, 7, 6],  # +y
        [0, 2, 6], [0, 6, 4],  # -z
        [1, 5, 7], [1, 7, 3],  # +z
    ],
    np.int64,
)


def _boxes(centers, sizes) -> Mesh:
    """Axis-aligned boxes. centers, sizes: (M,3) metres -> one mesh."""
    c = np.atleast_2d(np.asarray(centers, np.float64))
    s = np.atleast_2d(np.asarray(sizes, np.float64))
    v = (c[:, None, :] + _CUBE_V[None] * s[:, None, :]).reshape(-1, 3)
    f = (_CUBE_F[None] + 8 * np.arange(len(c))[:, None, None]).reshape(-1, 3)
    return v, f


def _box_span(p0, p1, size_perp) -> Mesh:
    """Boxes from axis-aligned segment end points (M,3) with cross-section size."""
    p0, p1 = np.atleast_2d(p0).astype(float), np.atleast_2d(p1).astype(float)
    size = np.abs(p1 - p0)
    size = np.where(size < 1e-9, size_perp, size)
    return _boxes((p0 + p1) / 2, size)


def _ribbons(p0, u, w) -> Mesh:
    """Flat quads (2 triangles each): corner p0 (M,3), edges u (M,3), w (M,3)."""
    p0 = np.atleast_2d(p0).astype(float)
    u = np.broadcast_to(u, p0.shape)
    w = np.broadcast_to(w, p0.shape)
    v = np.stack([p0, p0 + u, p0 + u + w, p0 + w], axis=1).reshape(-1, 3)
    base = 4 * np.arange(len(p0))[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return v, f


def _cylinder(center, radius, height, sections=24) -> Mesh:
    """Closed vertical cylinder; ``center`` is the centre of its bottom disc."""
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros_like(a)], 1)
    v = np.concatenate([ring, ring + [0, 0, height], [[0, 0, 0], [0, 0, height]]])
    v = v + np.asarray(center, float)
    i = np.arange(sections)
    j = (i + 1) % sections
    n = sections
    side = np.concatenate([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    bottom = np.stack([np.full(n, 2 * n), j, i], 1)
    top = np.stack([np.full(n, 2 * n + 1), i + n, j + n], 1)
    return v, np.concatenate([side, bottom, top]).astype(np.int64)


def _merge(parts: list[Mesh]) -> Mesh:
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def _rigid(v: np.ndarray, yaw: float, t) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return v @ R.T + np.asarray(t, float)


def _pose(yaw: float, t) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def _rect_circles(length: float, width: float) -> np.ndarray:
    """Circles (k,3) in the local frame covering a length x width rectangle (x along length)."""
    k = max(1, int(np.ceil(length / width)))
    seg = length / k
    xs = -length / 2 + seg * (np.arange(k) + 0.5)
    r = np.hypot(seg / 2, width / 2)
    return np.stack([xs, np.zeros(k), np.full(k, r)], 1)


# ----------------------------------------------------------------------------
# placement


class _Occupancy:
    """Floor footprints placed so far: hard and soft radii per circle."""

    def __init__(self) -> None:
        self.xy = np.zeros((0, 2))
        self.hard = np.zeros(0)
        self.soft = np.zeros(0)

    def add(self, circles_world: np.ndarray, soft_extra: float = 0.0) -> None:
        self.xy = np.concatenate([self.xy, circles_world[:, :2]])
        self.hard = np.concatenate([self.hard, circles_world[:, 2]])
        self.soft = np.concatenate([self.soft, circles_world[:, 2] + soft_extra])

    def free(self, circles: np.ndarray, gap: float, soft: bool) -> np.ndarray:
        """circles: (n,k,3) candidate footprints -> (n,) bool, no overlap with any placed circle."""
        if len(self.xy) == 0:
            return np.ones(len(circles), bool)
        d = np.linalg.norm(circles[:, :, None, :2] - self.xy[None, None], axis=-1)
        occ_r = self.soft if soft else self.hard
        return np.all(d >= circles[:, :, None, 2] + occ_r[None, None] + gap, axis=(1, 2))


def _world_circles(local: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """local (k,3), xy (n,2), yaw (n,) -> (n,k,3) world circles."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = xy[:, None, 0] + c * local[None, :, 0] - s * local[None, :, 1]
    y = xy[:, None, 1] + s * local[None, :, 0] + c * local[None, :, 1]
    return np.stack([x, y, np.broadcast_to(local[None, :, 2], x.shape)], -1)


def _place(
    rng: np.random.Generator,
    occ: _Occupancy,
    local: np.ndarray,
    candidates,  # callable(rng, n) -> (xy (n,2), yaw (n,))
    inside,  # (xmin, xmax, ymin, ymax) the circles must stay inside
    gap: float,
    soft: bool,
    tries: int,
    batch: int = 256,
):
    """First collision-free candidate pose, or None. Returns (xy (2,), yaw, circles (k,3))."""
    xmin, xmax, ymin, ymax = inside
    for _ in range(tries):
        xy, yaw = candidates(rng, batch)
        circ = _world_circles(local, xy, yaw)
        r = circ[..., 2]
        ok = np.all(
            (circ[..., 0] - r >= xmin) & (circ[..., 0] + r <= xmax)
            & (circ[..., 1] - r >= ymin) & (circ[..., 1] + r <= ymax),
            axis=1,
        )
        ok &= occ.free(circ, gap, soft)
        idx = np.flatnonzero(ok)
        if len(idx):
            i = idx[0]
            return xy[i], float(yaw[i]), circ[i]
    return None


def _uniform(xlim, ylim):
    def gen(rng, n):
        xy = rng.uniform([xlim[0], ylim[0]], [xlim[1], ylim[1]], size=(n, 2))
        return xy, rng.uniform(-np.pi, np.pi, n)

    return gen


# ----------------------------------------------------------------------------
# object generators (local frame: footprint centred at origin, floor at z=0)


def _fence(cfg: CellConfig, box: np.ndarray, rng: np.random.Generator) -> Mesh:
    """Safety fence along the rectangle ``box`` with one door gap.

    Posts and panel frames are solid tubes; the infill is a wire grid of flat
    ribbons so that the scanner sees through it, as with real mesh panels.
    """
    xmin, xmax, ymin, ymax = box
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    door_side = rng.integers(4)
    H, bottom = cfg.fence_height_m, 0.15
    posts_c, posts_s, rails0, rails1 = [], [], [], []
    rib_p0, rib_u, rib_w = [], [], []
    for side in range(4):
        a, b = corners[side], corners[(side + 1) % 4]
        L = np.linalg.norm(b - a)
        d = (b - a) / L
        n_pan = max(1, int(np.ceil(L / cfg.fence_post_spacing_m)))
        edges = np.linspace(0, L, n_pan + 1)
        door = rng.integers(n_pan) if side == door_side else -1
        pts = a + edges[:, None] * d
        posts_c.append(np.c_[pts, np.full(len(pts), (H + 0.05) / 2)])
        posts_s.append(np.tile([0.06, 0.06, H + 0.05], (len(pts), 1)))
        for k in range(n_pan):
            if k == door:
                continue
            p, q = pts[k], pts[k + 1]
            for z in (bottom, H):
                rails0.append([*p, z])
                rails1.append([*q, z])
            seg = np.linalg.norm(q - p)
            # horizontal wires
            zs = np.arange(bottom + cfg.fence_wire_pitch_m, H, cfg.fence_wire_pitch_m)
            rib_p0.append(np.c_[np.tile(p, (len(zs), 1)), zs])
            rib_u.append(np.tile([*(q - p), 0.0], (len(zs), 1)))
            rib_w.append(np.tile([0, 0, cfg.fence_wire_width_m], (len(zs), 1)))
            # vertical wires
            ts = np.arange(2 * cfg.fence_wire_pitch_m, seg, 2 * cfg.fence_wire_pitch_m)
            xy = p + ts[:, None] * d
            rib_p0.append(np.c_[xy, np.full(len(ts), bottom)])
            rib_u.append(np.tile([0, 0, H - bottom], (len(ts), 1)))
            rib_w.append(np.tile([*(d * cfg.fence_wire_width_m), 0.0], (len(ts), 1)))
    parts = [_boxes(np.concatenate(posts_c), np.concatenate(posts_s))]
    r0, r1 = np.array(rails0), np.array(rails1)
    parts.append(_box_span(r0, r1, 0.03))
    parts.append(_ribbons(np.concatenate(rib_p0), np.concatenate(rib_u), np.concatenate(rib_w)))
    return _merge(parts)


def _welding_table(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Heavy table with a thick perforated-looking top and clamps. Returns mesh, length, width."""
    L, W, H, t = rng.uniform(1.5, 2.4), rng.uniform(0.9, 1.2), rng.uniform(0.8, 0.95), 0.1
    c = [[0, 0, H - t / 2]]
    s = [[L, W, t]]
    lx, ly = L / 2 - 0.1, W / 2 - 0.1
    for sx in (-1, 1):
        for sy in (-1, 1):
            c.append([sx * lx, sy * ly, (H - t) / 2])
            s.append([0.1, 0.1, H - t])
    c += [[0, ly, 0.2], [0, -ly, 0.2]]
    s += [[2 * lx, 0.06, 0.06], [2 * lx, 0.06, 0.06]]
    n_cl = rng.integers(1, 5)
    sz = rng.uniform([0.05, 0.05, 0.05], [0.3, 0.2, 0.35], size=(n_cl, 3))
    xy = rng.uniform([-L / 2 + 0.2, -W / 2 + 0.15], [L / 2 - 0.2, W / 2 - 0.15], size=(n_cl, 2))
    c += list(np.c_[xy, H + sz[:, 2] / 2])
    s += list(sz)
    return _boxes(c, s), L, W


def _fixture(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Either a two-post positioner with a turning frame, or a jig plate with pins."""
    if rng.random() < 0.5:
        L, W = rng.uniform(1.6, 2.4), 0.7
        h = rng.uniform(0.9, 1.2)
        c = [[-L / 2 + 0.2, 0, h / 2], [L / 2 - 0.2, 0, h / 2], [0, 0, h], [0, 0, 0.05]]
        s = [[0.4, 0.6, h], [0.4, 0.6, h], [L - 0.8, 0.5, 0.08], [L, 0.4, 0.1]]
        parts = [_boxes(c, s)]
        for sx in (-1, 1):
            parts.append(_cylinder([sx * (L / 2 - 0.45), 0, h - 0.3], 0.25, 0.6, 20))
        return _merge(parts), L, W
    L, W = rng.uniform(1.0, 1.6), rng.uniform(0.8, 1.0)
    h = rng.uniform(0.6, 0.8)
    n_pin = rng.integers(4, 10)
    pin_xy = rng.uniform([-L / 2 + 0.1, -W / 2 + 0.1], [L / 2 - 0.1, W / 2 - 0.1], (n_pin, 2))
    pin_h = rng.uniform(0.1, 0.4, n_pin)
    c = [[0, 0, h / 2], [0, 0, h + 0.02]] + list(np.c_[pin_xy, h + 0.04 + pin_h / 2])
    s = [[L - 0.2, W - 0.2, h], [L, W, 0.04]] + list(np.c_[np.full((n_pin, 2), 0.05), pin_h])
    return _boxes(c, s), L, W


def _car_body(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Body-in-white on a skid: thin sheet panels with window openings (x = length)."""
    L, W = rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9)
    z0, zb, zr = 0.45, 1.0, 1.45  # floor pan, belt line, roof
    th = 0.02
    cab0, cab1 = -0.9, 0.9  # cabin x range
    c, s = [], []

    def add(x0, x1, y0, y1, z0_, z1_):
        c.append([(x0 + x1) / 2, (y0 + y1) / 2, (z0_ + z1_) / 2])
        s.append([max(x1 - x0, th), max(y1 - y0, th), max(z1_ - z0_, th)])

    hw = W / 2
    add(-L / 2, L / 2, -hw, hw, z0, z0 + th)  # floor pan
    for sy in (-1, 1):
        add(-L / 2, L / 2, sy * hw - th / 2, sy * hw + th / 2, z0, zb)  # side below belt
        for x in (cab0, 0.0, cab1):  # A, B, C pillars
            add(x - 0.05, x + 0.05, sy * (hw - 0.1) - th / 2, sy * (hw - 0.1) + th / 2, zb, zr)
    add(cab1, L / 2, -hw, hw, zb - th, zb)  # hood
    add(-L / 2, cab0, -hw, hw, zb - th, zb)  # trunk lid
    add(cab0 - 0.05, cab1 + 0.05, -hw + 0.1, hw - 0.1, zr, zr + th)  # roof
    add(L / 2 - th, L / 2, -hw, hw, z0, zb)  # front panel
    add(-L / 2, -L / 2 + th, -hw, hw, z0, zb)  # rear panel
    add(cab1 - th, cab1, -hw, hw, zb, zb + 0.1)  # cowl
    # skid: two rails, cross beams, support blocks
    for sy in (-1, 1):
        add(-L / 2 - 0.2, L / 2 + 0.2, sy * 0.6 - 0.05, sy * 0.6 + 0.05, 0, 0.15)
        for x in (-L / 3, L / 3):
            add(x - 0.05, x + 0.05, sy * 0.6 - 0.05, sy * 0.6 + 0.05, 0.15, z0)
    for x in (-L / 2, 0, L / 2):
        add(x - 0.05, x + 0.05, -0.6, 0.6, 0.05, 0.15)
    return _boxes(c, s), L + 0.4, W


def _cabinet(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Electrical cabinet row (1-3 bays) with plinth and door handles; back at local -y."""
    n = rng.integers(1, 4)
    bw, D, H = 0.8, rng.uniform(0.4, 0.6), rng.uniform(1.8, 2.2)
    L = n * bw
    xs = -L / 2 + bw * (np.arange(n) + 0.5)
    c = list(np.c_[xs, np.zeros(n), np.full(n, 0.1 + H / 2)])
    s = [[bw - 0.01, D, H]] * n
    c.append([0, 0, 0.05])
    s.append([L, D - 0.05, 0.1])
    c += list(np.c_[xs + 0.3, np.full(n, D / 2 + 0.015), np.full(n, 1.1)])
    s += [[0.03, 0.03, 0.25]] * n
    return _boxes(c, s), L, D


def _pallet(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Euro pallet with a stack of cartons or a wire-mesh box."""
    L, W, h = 1.2, 0.8, 0.144
    c = [[0, 0, h - 0.011], [0, 0, 0.011]]
    s = [[L, W, 0.022], [L, W, 0.022]]
    for x in (-0.5, 0, 0.5):
        for y in (-0.3, 0, 0.3):
            c.append([x, y, h / 2])
            s.append([0.14, 0.1, h - 0.04])
    n = rng.integers(0, 4)
    if n:
        sz = np.c_[rng.uniform(0.4, 1.1, n), rng.uniform(0.3, 0.75, n), rng.uniform(0.2, 0.5, n)]
        z = h + np.concatenate([[0], np.cumsum(sz[:-1, 2])]) + sz[:, 2] / 2
        off = rng.uniform(-0.05, 0.05, (n, 2))
        c += list(np.c_[off, z])
        s += list(sz)
    return _boxes(c, s), L, W


def _screen(rng: np.random.Generator) -> tuple[Mesh, float, float]:
    """Welding screen: an opaque panel on a tube frame with two feet. Returns mesh, width, depth."""
    L, H, D = rng.uniform(1.0, 2.4), rng.uniform(1.8, 2.4), 0.5
    c = [[0, 0, 0.15 + (H - 0.15) / 2], [0, 0, H], [-L / 2, 0, H / 2], [L / 2, 0, H / 2]]
    s = [[L, 0.01, H - 0.15], [L, 0.04, 0.04], [0.04, 0.04, H], [0.04, 0.04, H]]
    for x in (-L / 2 + 0.02, L / 2 - 0.02):
        c.append([x, 0, 0.02])
        s.append([0.05, D, 0.04])
    return _boxes(c, s), L, D


def _cable_tray(length: float, height: float) -> Mesh:
    """Overhead U-channel tray on two floor posts, along local x."""
    w, side = 0.3, 0.08
    c = [
        [0, 0, height],
        [0, w / 2, height + side / 2],
        [0, -w / 2, height + side / 2],
    ]
    s = [[length, w, 0.005], [length, 0.005, side], [length, 0.005, side]]
    for x in (-length / 2 + 0.1, length / 2 - 0.1):
        c += [[x, 0, height / 2], [x, 0, height - 0.03]]
        s += [[0.08, 0.08, height], [0.08, w + 0.1, 0.05]]
    # cables lying in the tray
    c += [[0, y, height + 0.02] for y in (-0.08, 0.0, 0.07)]
    s += [[length - 0.2, 0.03, 0.03]] * 3
    return _boxes(c, s)


def _rail(cfg: CellConfig, length: float, offset: float, carriage_len: float) -> Mesh:
    """Linear track along local x (centred at the origin) with a carriage at ``offset``.

    Sleepers across the width carry two beams whose tops are at ``rail_height_m``;
    the carriage plate lies on the beams, its top at rail height + carriage height.
    """
    W, H, ch = cfg.rail_width_m, cfg.rail_height_m, cfg.rail_carriage_height_m
    hs = 0.3 * H  # sleeper height
    n = max(2, int(np.ceil(length / 0.6)) + 1)
    xs = np.linspace(-length / 2 + 0.05, length / 2 - 0.05, n)
    bw = min(0.12, W / 4)
    c = list(np.c_[xs, np.zeros(n), np.full(n, hs / 2)])
    s = [[0.1, W, hs]] * n
    for sy in (-1, 1):
        c.append([0, sy * (W / 2 - bw / 2), hs + (H - hs) / 2])
        s.append([length, bw, H - hs])
    c.append([offset, 0, H + ch / 2])
    s.append([carriage_len, W + 0.06, ch])
    return _boxes(c, s)


# ----------------------------------------------------------------------------


def _robot_geometry(v: np.ndarray) -> tuple[float, float, float]:
    """(bounding-circle radius about the base axis, base radius, height) of a model (V,3)."""
    rxy = np.linalg.norm(v[:, :2], axis=1)
    low = v[:, 2] < v[:, 2].min() + 0.03
    return float(rxy.max()), float(rxy[low].max()), float(v[:, 2].max())


def build_cell(
    cfg: CellConfig,
    target: Mesh,
    distractors: list[Mesh],
    rng: np.random.Generator,
    extra_targets: list[Mesh] | None = None,
    extra_counts: list[int] | None = None,
) -> CellLayout:
    """Lay out a robot cell.

    Args:
        cfg: layout parameters.
        target: target robot model ``(vertices (V,3) float64 metres, faces (F,3) int64)``,
            base at the origin, z up; ``cfg.n_instances`` instances are placed.
        distractors: other robot models, each as ``target``; ``cfg.n_distractors``
            robots are placed, cycling through this list, and labelled -2.
        rng: the only source of randomness.
        extra_targets: further target models, each as ``target``. Their instances
            are target instances too: labels j >= 0 count over all targets, the
            main target's instances first, then each extra model's in order
            (see ``CellLayout.instance_models``).
        extra_counts: instances of each extra target (same length as
            ``extra_targets``); None places ``cfg.n_instances`` of each.

    Returns:
        :class:`CellLayout` in world coordinates (floor centre at origin).

    Raises:
        ValueError: the target instances do not fit on the floor, or
            ``extra_counts`` does not match ``extra_targets``.
    """
    tv = np.asarray(target[0], np.float64)
    tf = np.asarray(target[1], np.int64)
    extras = [(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f in (extra_targets or [])]
    if extra_counts is None:
        extra_counts = [cfg.n_instances] * len(extras)
    extra_counts = [int(n) for n in extra_counts]
    if len(extra_counts) != len(extras) or any(n < 0 for n in extra_counts):
        raise ValueError(
            f"extra_counts {extra_counts} must give one count >= 0 per extra target ({len(extras)})"
        )
    n_targets = cfg.n_instances + sum(extra_counts)
    floor_x, floor_y = cfg.floor_x_m, cfg.floor_y_m
    if cfg.floor_robot_area_factor > 0:
        radii = [_robot_geometry(tv)[0]] * cfg.n_instances
        radii += [_robot_geometry(v)[0] for (v, _), n in zip(extras, extra_counts) for _ in range(n)]
        radii += [_robot_geometry(np.asarray(distractors[i % len(distractors)][0], float))[0]
                  for i in range(cfg.n_distractors)] if distractors else []
        needed = cfg.floor_robot_area_factor * np.pi * np.sum((np.asarray(radii) + cfg.instance_clearance_m) ** 2)
        margin = 2 * (cfg.fence_inset_m + 0.1 + cfg.wall_margin_m) if cfg.fences else 2 * (0.1 + cfg.wall_margin_m)
        grow = 1.0
        while (floor_x * grow - margin) * (floor_y * grow - margin) < needed:
            grow *= 1.1
        # the widest robot must fit across the fence too
        while min(floor_x, floor_y) * grow - margin < 2.5 * (max(radii, default=0.0) + cfg.instance_clearance_m):
            grow *= 1.1
        floor_x, floor_y = floor_x * grow, floor_y * grow
    hx, hy = floor_x / 2, floor_y / 2
    fence = np.array([-hx, hx, -hy, hy], float)
    if cfg.fences:
        fence += [cfg.fence_inset_m, -cfg.fence_inset_m, cfg.fence_inset_m, -cfg.fence_inset_m]
    inner = fence + [0.1, -0.1, 0.1, -0.1]  # keep clear of posts

    meshes: list[Mesh] = []
    labels: list[int] = []
    names: list[str] = []

    def emit(mesh: Mesh, label: int, name: str) -> None:
        meshes.append((np.asarray(mesh[0], np.float64), np.asarray(mesh[1], np.int64)))
        labels.append(label)
        names.append(name)

    footprints: list[np.ndarray] = []
    tries = cfg.max_placement_tries

    # floor: two triangles are exact for a plane and cost nothing to ray cast
    emit(_ribbons([[-hx, -hy, 0.0]], [2 * hx, 0, 0], [0, 2 * hy, 0]), LABEL_BACKGROUND, "floor")
    if cfg.fences:
        emit(_fence(cfg, fence, rng), LABEL_BACKGROUND, "fence")

    # robots: targets first so that they get space before distractors
    # (vertices, faces, label, kind, model index)
    robot_models = [(tv, tf, k, "instance", 0) for k in range(cfg.n_instances)]
    for m, ((ev, ef), n) in enumerate(zip(extras, extra_counts), start=1):
        robot_models += [(ev, ef, len(robot_models) + k, "instance", m) for k in range(n)]
    if distractors:
        robot_models += [(np.asarray(distractors[i % len(distractors)][0], float),
                          np.asarray(distractors[i % len(distractors)][1], np.int64),
                          LABEL_DISTRACTOR, "distractor", -1) for i in range(cfg.n_distractors)]
    robot_inside = inner + [cfg.wall_margin_m, -cfg.wall_margin_m, cfg.wall_margin_m, -cfg.wall_margin_m]

    # The workpiece goes first, near the middle, so robots end up around it;
    # if the targets then do not fit, the layout is redone without it.
    mid = (0.5 * (inner[0] + inner[1]), 0.5 * (inner[2] + inner[3]))
    for with_car in (True, False):
        occ = _Occupancy()
        placed: list[tuple] = []  # (mesh, label, name, circles)
        if with_car:
            for _ in range(cfg.n_car_bodies):
                mesh, L, W = _car_body(rng)
                sx, sy = 0.25 * (inner[1] - inner[0]), 0.25 * (inner[3] - inner[2])
                got = _place(rng, occ, _rect_circles(L, W),
                             _uniform((mid[0] - sx, mid[0] + sx), (mid[1] - sy, mid[1] + sy)),
                             inner, 0.3, True, tries)
                if got is not None:
                    xy, yaw, circ = got
                    occ.add(circ)
                    placed.append(((_rigid(mesh[0], yaw, [*xy, 0]), mesh[1]), LABEL_BACKGROUND, "car_body", circ))
        robots: list[tuple[np.ndarray, float, float]] = []  # (xy, hard radius, top z)
        inst_poses, inst_radii, inst_models, distr_poses = [], [], [], []
        failed = None
        for v, f, label, kind, model in robot_models:
            r_body, r_base, height = _robot_geometry(v)
            r_body = max(r_body, r_base + 0.2)  # covers a pedestal's anchor plate
            got = None
            # no draw at all without rails: scenes of rail-free configs stay as they were
            if cfg.rail_probability > 0 and rng.random() < cfg.rail_probability:
                carriage = 2 * r_base + 0.2
                length = max(float(rng.uniform(cfg.rail_length_min_m, cfg.rail_length_max_m)),
                             carriage + 0.2)
                offset = float(rng.uniform(-(length - carriage) / 2, (length - carriage) / 2))
                # composite footprint in the rail frame: the robot circle, then the track
                local = np.concatenate([[[offset, 0.0, r_body]], _rect_circles(length, cfg.rail_width_m)])
                got = _place(rng, occ, local, _uniform(robot_inside[:2], robot_inside[2:]),
                             robot_inside, cfg.instance_clearance_m, False, tries)
            mount = None
            if got is None and (cfg.ceiling_mount_probability > 0 or cfg.wall_mount_probability > 0):
                u = rng.random()
                if u < cfg.ceiling_mount_probability:
                    mount = "ceiling"
                elif u < cfg.ceiling_mount_probability + cfg.wall_mount_probability:
                    mount = "wall"
            if mount is not None:
                T, structure, circ = _mounted(cfg, mount, v, r_body, height, rng, occ, robot_inside, tries)
                if T is None:
                    mount = None  # no spot for the structure: placed as on the floor below
                else:
                    placed.append((structure, LABEL_BACKGROUND, "gantry" if mount == "ceiling" else "wall_column",
                                   circ[1:]))
                    xy = T[:2, 3].copy()
                    placed.append(((v @ T[:3, :3].T + T[:3, 3], f), label,
                                   f"{kind}_{label}" if label >= 0 else kind, circ[:1]))
                    robots.append((circ[0, :2], float(circ[0, 2]), float((v @ T[:3, :3].T + T[:3, 3])[:, 2].max())))
                    if label >= 0:
                        inst_poses.append(T)
                        inst_radii.append(r_body)
                        inst_models.append(model)
                    else:
                        distr_poses.append(T)
                    continue
            if got is not None:
                rail_xy, rail_yaw, rail_circ = got
                occ.add(rail_circ[:1], soft_extra=cfg.robot_envelope_margin_m)
                occ.add(rail_circ[1:])
                xy, circ = rail_circ[0, :2].copy(), rail_circ[:1]
                yaw = float(rng.uniform(-np.pi, np.pi))  # independent of the rail direction
                z = cfg.rail_height_m + cfg.rail_carriage_height_m
                rail = _rail(cfg, length, offset, carriage)
                placed.append(((_rigid(rail[0], rail_yaw, [*rail_xy, 0]), rail[1]),
                               LABEL_BACKGROUND, "rail", rail_circ[1:]))
            else:  # no rail, or none fits: the robot stands on the floor or a pedestal
                got = _place(rng, occ, np.array([[0.0, 0.0, r_body]]),
                             _uniform(robot_inside[:2], robot_inside[2:]),
                             robot_inside, cfg.instance_clearance_m, False, tries)
                if got is None:
                    if kind == "instance":
                        failed = (label, r_body)
                        break
                    continue
                xy, yaw, circ = got
                occ.add(circ, soft_extra=cfg.robot_envelope_margin_m)
                z = 0.0
                if rng.random() < cfg.pedestal_probability:
                    z = float(rng.uniform(cfg.pedestal_height_min_m, cfg.pedestal_height_max_m))
                    a = 2 * r_base + 0.1
                    ped = _merge([
                        _boxes([[0, 0, z / 2]], [[a, a, z]]),
                        _boxes([[0, 0, 0.01]], [[a + 0.2, a + 0.2, 0.02]]),  # anchor plate
                    ])
                    placed.append(((_rigid(ped[0], yaw, [*xy, 0]), ped[1]), LABEL_BACKGROUND, "pedestal", None))
            T = _pose(yaw, [*xy, z])
            placed.append(((v @ T[:3, :3].T + T[:3, 3], f), label,
                           f"{kind}_{label}" if label >= 0 else kind, circ))
            robots.append((xy, r_body, z + height))
            if label >= 0:
                inst_poses.append(T)
                inst_radii.append(r_body)
                inst_models.append(model)
            else:
                distr_poses.append(T)
        if failed is None:
            break
        if not with_car or cfg.n_car_bodies == 0:
            raise ValueError(
                f"could not place target instance {failed[0]} of {n_targets} (radius "
                f"{failed[1]:.2f} m) on a {floor_x:.1f} x {floor_y:.1f} m floor; raise "
                "cell.floor_x_m / floor_y_m or set cell.floor_robot_area_factor (e.g. 4)"
            )
    for mesh, label, name, circ in placed:
        emit(mesh, label, name)
        if circ is not None:
            footprints.append(circ)

    # tables and fixtures stand right next to a robot, facing it
    def near_robot(robot_i: int, depth: float):
        rxy, rr, _ = robots[robot_i]

        def gen(rng, n):
            ang = rng.uniform(-np.pi, np.pi, n)
            dist = rr + depth / 2 + rng.uniform(0.05, 0.4, n)
            xy = rxy + dist[:, None] * np.c_[np.cos(ang), np.sin(ang)]
            return xy, ang + np.pi / 2  # long side tangential to the robot

        return gen

    order = rng.permutation(len(robots)) if robots else np.zeros(0, int)
    k = 0
    for maker, count, name in ((_welding_table, cfg.n_welding_tables, "table"),
                               (_fixture, cfg.n_fixtures, "fixture"),
                               (_screen, cfg.n_screens, "screen")):
        for _ in range(count):
            mesh, L, W = maker(rng)
            local = _rect_circles(L, W)
            if len(order):
                gen = near_robot(int(order[k % len(order)]), W)
                k += 1
            else:
                gen = _uniform(inner[:2], inner[2:])
            got = _place(rng, occ, local, gen, inner, 0.1, False, tries)
            if got is None:
                continue
            xy, yaw, circ = got
            occ.add(circ)
            footprints.append(circ)
            emit((_rigid(mesh[0], yaw, [*xy, 0]), mesh[1]), LABEL_BACKGROUND, name)

    # cabinets stand with their back to the fence
    def along_fence(depth: float):
        def gen(rng, n):
            side = rng.integers(4, size=n)
            t = rng.uniform(0, 1, n)
            x = np.where(side < 2, inner[0] + t * (inner[1] - inner[0]),
                         np.where(side == 2, inner[0] + depth / 2 + 0.05, inner[1] - depth / 2 - 0.05))
            y = np.where(side >= 2, inner[2] + t * (inner[3] - inner[2]),
                         np.where(side == 0, inner[2] + depth / 2 + 0.05, inner[3] - depth / 2 - 0.05))
            # local +y (front) points into the cell
            yaw = np.choose(side, [0.0, np.pi, -np.pi / 2, np.pi / 2])
            return np.c_[x, y], yaw

        return gen

    for _ in range(cfg.n_cabinets):
        mesh, L, D = _cabinet(rng)
        local = _rect_circles(L, D)
        # circles of a thin row overhang its depth; allow them to reach the fence line
        got = _place(rng, occ, local, along_fence(D), fence + [-1, 1, -1, 1], 0.1, True, tries)
        if got is None:
            continue
        xy, yaw, circ = got
        occ.add(circ)
        footprints.append(circ)
        emit((_rigid(mesh[0], yaw, [*xy, 0]), mesh[1]), LABEL_BACKGROUND, "cabinet")

    for _ in range(cfg.n_pallets):
        mesh, L, W = _pallet(rng)
        got = _place(rng, occ, _rect_circles(L, W), _uniform(inner[:2], inner[2:]), inner, 0.2, True, tries)
        if got is None:
            continue
        xy, yaw, circ = got
        occ.add(circ)
        footprints.append(circ)
        emit((_rigid(mesh[0], yaw, [*xy, 0]), mesh[1]), LABEL_BACKGROUND, "pallet")

    # overhead trays: only the two posts need floor space; the tray clears every robot top
    top = max([r[2] for r in robots], default=0.0)
    tray_h = max(cfg.cable_tray_height_m, top + 0.3)
    for _ in range(cfg.n_cable_trays):
        length = float(rng.uniform(3.0, 6.0))
        post = np.array([[-length / 2 + 0.1, 0, 0.1], [length / 2 - 0.1, 0, 0.1]])
        axis_aligned = lambda rng, n: (
            rng.uniform([inner[0], inner[2]], [inner[1], inner[3]], (n, 2)),
            rng.integers(2, size=n) * (np.pi / 2),
        )
        got = _place(rng, occ, post, axis_aligned, inner, 0.2, True, tries)
        if got is None:
            continue
        xy, yaw, circ = got
        occ.add(circ)
        footprints.append(circ)
        mesh = _cable_tray(length, tray_h)
        emit((_rigid(mesh[0], yaw, [*xy, 0]), mesh[1]), LABEL_BACKGROUND, "cable_tray")

    fp = np.concatenate(footprints) if footprints else np.zeros((0, 3))
    return CellLayout(
        meshes=meshes,
        mesh_labels=np.asarray(labels, np.int32),
        mesh_names=names,
        instance_poses=np.asarray(inst_poses, np.float64).reshape(-1, 4, 4),
        model_vertices=tv,
        model_faces=tf,
        instance_radii=np.asarray(inst_radii, np.float64),
        distractor_poses=np.asarray(distr_poses, np.float64).reshape(-1, 4, 4),
        footprints=fp,
        fence_xy=fence,
        instance_models=np.asarray(inst_models, np.int64),
        extra_models=extras,
        floor_xy_m=np.array([floor_x, floor_y]),
    )


def _mounted(cfg: CellConfig, mount: str, v: np.ndarray, r_body: float, height: float,
             rng: np.random.Generator, occ: "_Occupancy", inside, tries: int):
    """A robot (model vertices (V, 3)) hung from a gantry or fixed to a column side.

    Returns (model-to-world pose (4, 4) of the robot base, structure mesh, circles (k, 3): the
    robot's floor disc first, then the structure's), or (None, None, None) when nothing fits.
    The pose is the robot's base frame: z down under a gantry, horizontal on a column.
    """
    if mount == "ceiling":
        beam_z = height + float(rng.uniform(0.2, 1.0))  # base plane; lowest link 0.2-1.0 m up
        half = r_body + 0.3
        local = np.array([[0.0, 0.0, r_body], [-half, 0.0, 0.15], [half, 0.0, 0.15]])
        flip = np.diag([1.0, -1.0, -1.0])                # rotation by pi about x: z points down
        offset = np.zeros(3)
    else:
        mount_z = r_body + float(rng.uniform(0.1, 0.8))  # base centre height on the column
        # rotation by pi/2 about y: the base z axis points along the column's outward x
        flip = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
        offset = np.array([0.2, 0.0, mount_z])
        reach = v @ flip.T + offset
        lo, hi = reach[:, :2].min(axis=0), reach[:, :2].max(axis=0)
        centre = (lo + hi) / 2
        radius = float(np.linalg.norm(reach[:, :2] - centre, axis=1).max())
        local = np.array([[centre[0], centre[1], radius], [0.0, 0.0, 0.3]])
    got = _place(rng, occ, local, _uniform(inside[:2], inside[2:]), inside, cfg.instance_clearance_m, False, tries)
    if got is None:
        return None, None, None
    xy, yaw, circ = got
    occ.add(circ[:1], soft_extra=cfg.robot_envelope_margin_m)
    occ.add(circ[1:])
    if mount == "ceiling":
        a = 0.3
        structure = _merge([
            _boxes([[0, 0, beam_z + 0.02]], [[a, a, 0.04]]),                         # mounting plate
            _boxes([[0, 0, beam_z + 0.14]], [[2 * half, 0.2, 0.2]]),                  # beam
            _boxes([[-half, 0, (beam_z + 0.24) / 2], [half, 0, (beam_z + 0.24) / 2]],
                   [[0.2, 0.2, beam_z + 0.24], [0.2, 0.2, beam_z + 0.24]]),           # posts
        ])
        base = np.array([0.0, 0.0, beam_z])
    else:
        top = offset[2] + r_body + 0.3
        structure = _merge([_boxes([[0, 0, top / 2]], [[0.4, 0.4, top]]),             # column
                            _boxes([[0.19, 0, offset[2]]], [[0.02, 0.5, 0.5]])])        # plate
        base = offset
    T = _pose(yaw, [*xy, 0.0])
    T[:3, :3] = T[:3, :3] @ flip
    T[:3, 3] = _rigid(base[None], yaw, [*xy, 0.0])[0]
    structure = (_rigid(structure[0], yaw, [*xy, 0.0]), structure[1])
    return T, structure, circ
