"""Fitting one instance's base pose and joint vector to the scan.

The instance is fitted in the frame of its rigid registration T0 (its base prior): scan points
near it are moved into that frame once, and the unknowns are a correction C of the base
(x = T0 C F(q) s for a surface sample s of a link whose frame is F(q)) and the actuated joints q.

1. Coarse, along the kinematic chain: each joint in turn sweeps a grid of values across its search
   range around the nominal value (the last pass: a third of it around the current value), the
   others held, and keeps the value under which most of the surface samples it moves land on the
   scan (within ``coarse_distance``, normals agreeing), the samples of links further down the chain
   counted less (their own joints are not fitted yet); a small distal part also scores the share of
   the scan points around it that it explains.
   A base turning about the first joint's axis while that joint turns back leaves every moving link
   where it is: on a round base (a UR's) the two are one degree of freedom. After the first sweep,
   the turn of the base about that axis is chosen from the base's own surface (the links no
   joint moves): the turn under which most of its samples land on the scan (within
   ``inlier_distance``), the joint turned back by as much; when no turn beats the current one by
   ``YAW_MARGIN`` of the samples (a round base), the split stays the rigid registration's. The
   chosen base then centres the prior.
2. Fine: Gauss-Newton on both trimmed point-to-plane terms, scan-to-model (every scan point's
   nearest posed sample) and model-to-scan (every sample's nearest scan point), Cauchy-weighted,
   each a mean over its pairs, with a Gaussian prior on C (loose on the base's turn about the first
   joint's axis, ``prior_yaw_rad``: the rigid registration fixed the arm's direction, not how it
   splits between base and joint); the trimming distance shrinks from
   ``start_distance`` to ``inlier_distance``; q is clipped to the search range (within the URDF's
   limits) after each step.

A joint the fit leaves at the edge of its search range is searched again as far as
``search_range_max``, and the fit that explains more scan points is kept.

A rigid registration whose base leans from the vertical by a few degrees (up to
``level_start_deg``) is fitted a second time from the base stood upright about its own origin, and
the fit that explains more scan points is kept: robots are mounted level, and a rigid model fitted
to an arm posed otherwise than its model file leans to meet the arm, which the base prior would
keep.

The Jacobian is analytic: a sample p moved by revolute joint a (axis u, through o) has
dp/dq_a = u x (p - o); a prismatic one dp/dq_a = u; the base correction's rows are those of a
rigid left perturbation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mrg_pipeline.artefacts import KinematicModel

from .fk import KinematicChain, moved_by


@dataclass
class FitSettings:
    """The fit's parameters (the stage config's, see ArticulateConfig for their meaning)."""

    search_range: float
    search_range_m: float
    search_steps: int
    search_passes: int
    search_samples: int
    refine_samples: int
    refine_points: int
    coarse_distance: float
    start_distance: float
    inlier_distance: float
    iterations: int
    normal_cos: float
    prior_rotation_rad: float
    prior_translation_m: float
    prior_yaw_rad: float
    min_points: int
    crop_margin_m: float
    level_start_deg: float = 0.0
    search_range_max: float = 0.0
    workers: int = 1


@dataclass
class InstanceFit:
    transform: np.ndarray        # (4, 4) float64 base pose, the fit's frame (scene-local)
    q: np.ndarray                # (A,) float64
    link_frames: np.ndarray      # (L, 4, 4) float64 scene-local
    link_rms: np.ndarray         # (L,) float64 metres, NaN without points
    link_points: np.ndarray      # (L,) int64
    confidence: float
    fitted: bool
    status: str


# The base-yaw sweep: its step, and the share of the base's samples a turn must land on the scan
# beyond the current one to be taken (a round base scores alike at every turn, up to noise).
YAW_STEP_RAD = np.deg2rad(2.0)
YAW_MARGIN = 0.08
# Each link's samples in a coarse sweep, at least (or all it has).
MIN_SWEEP_SAMPLES = 150
# The prior's scale: a correction of one prior sigma costs as much as a mean squared residual of this.
PRIOR_SCALE_M = 0.005
# A base leaning less than this from the vertical is upright (a rigid fit's own noise).
LEVEL_MIN_DEG = 1.0


class ArticulatedModel:
    """A kinematic model prepared for fitting: its chain, samples and joint bookkeeping."""

    def __init__(self, model: KinematicModel, search_samples: int, refine_samples: int) -> None:
        self.model = model
        self.chain = KinematicChain(model)
        self.actuated = model.actuated
        self.samples = model.samples.astype(np.float64)
        self.normals = model.sample_normals.astype(np.float64)
        self.sample_link = model.sample_link.astype(np.int64)
        self.moved = moved_by(model)                                      # (L, A)
        self.limits = model.joint_limits[self.actuated]                   # (A, 2)
        self.nominal = model.nominal[self.actuated]
        self.prismatic = np.array([model.joint_types[j] == "prismatic" for j in self.actuated], bool)
        self.children = model.joint_child[self.actuated]
        self.axes = model.joint_axes[self.actuated]
        # fixed subsets for the coarse sweeps and the refinement (the samples are area-uniform already);
        # a sweep of a small distal link needs enough of its own samples to tell its angles apart
        rng = np.random.default_rng(0)
        order = rng.permutation(len(self.samples))
        self.fine = np.sort(order[:min(refine_samples, len(order))])
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        per_link = np.bincount(self.sample_link, minlength=len(model.link_names))
        share = np.maximum(np.ceil(search_samples * per_link / max(per_link.sum(), 1)), MIN_SWEEP_SAMPLES)
        # a sample's rank among its own link's samples, in the random order
        by_link = np.lexsort((rank, self.sample_link))
        position = np.empty(len(order), np.int64)
        position[by_link] = np.arange(len(order)) - np.repeat(np.cumsum(per_link) - per_link, per_link)
        self.coarse = np.flatnonzero(position < share[self.sample_link])
        self.reach = self._reach()
        # the base: links no actuated joint moves; the first revolute joint on it turns with its yaw
        still = ~self.moved.any(axis=1)
        self.base_samples = np.flatnonzero(still[self.sample_link])
        on_base = [a for a in range(len(self.actuated)) if still[model.joint_parent[self.actuated[a]]]
                   and not self.prismatic[a]]
        self.base_joint = on_base[0] if len(on_base) == 1 and len(self.base_samples) else None

    def _reach(self) -> float:
        """An upper bound (m) on how far any sample can be from the root, in any configuration."""
        model = self.model
        length = np.zeros(len(model.link_names))
        for j in range(len(model.joint_names)):
            travel = 0.0
            if model.joint_types[j] == "prismatic":
                limits = model.joint_limits[j]
                travel = float(np.max(np.abs(np.where(np.isfinite(limits), limits, 0.0))))
            length[model.joint_child[j]] = length[model.joint_parent[j]] + np.linalg.norm(
                model.joint_origins[j][:3, 3]) + travel
        radius = np.zeros(len(model.link_names))
        np.maximum.at(radius, self.sample_link, np.linalg.norm(self.samples, axis=1))
        return float((length + radius)[radius > 0].max()) if (radius > 0).any() else 0.0

    def frames(self, q: np.ndarray) -> np.ndarray:
        """(..., L, 4, 4) float64 link frames at actuated values q (..., A)."""
        return self.chain(q)

    def posed(self, frames: np.ndarray, correction: np.ndarray, index: np.ndarray | None = None):
        """Samples (and normals) at link ``frames`` (..., L, 4, 4) then ``correction`` (4, 4):
        (..., P, 3) points and normals."""
        link = self.sample_link if index is None else self.sample_link[index]
        samples = self.samples if index is None else self.samples[index]
        normals = self.normals if index is None else self.normals[index]
        world = correction[None] @ frames if frames.ndim == 3 else correction @ frames
        chosen = world[..., link, :3, :]
        # R s as three column products: einsum's generic broadcasting loop is several times slower here
        columns = [chosen[..., :, c] for c in range(3)]
        points = chosen[..., :, 3] + columns[0] * samples[:, 0:1] + columns[1] * samples[:, 1:2] \
            + columns[2] * samples[:, 2:3]
        turned = columns[0] * normals[:, 0:1] + columns[1] * normals[:, 1:2] + columns[2] * normals[:, 2:3]
        return points, turned


def fit_instance(model: ArticulatedModel, scene_points: np.ndarray, scene_normals: np.ndarray | None,
                 scene_tree: cKDTree, base: np.ndarray, settings: FitSettings) -> InstanceFit:
    """Fit one instance whose rigid registration is ``base`` (4, 4), scene-local coordinates.

    scene_points: (N, 3) float64 scene-local; scene_normals: (N, 3) or None; scene_tree over them.
    """
    q0 = model.nominal.copy()
    rigid = _rigid_result(model, base, q0)
    near = np.asarray(scene_tree.query_ball_point(base[:3, 3], model.reach + settings.crop_margin_m,
                                                  workers=settings.workers), dtype=np.int64)
    if len(near) < settings.min_points:
        return _kept(rigid, f"rigid: {len(near)} scan points within reach, fewer than min_points={settings.min_points}")
    inverse = np.linalg.inv(base)
    points = scene_points[near] @ inverse[:3, :3].T + inverse[:3, 3]
    normals = None if scene_normals is None else scene_normals[near] @ inverse[:3, :3].T

    start = _explained(model, points, normals, np.eye(4), q0, settings)
    if start[0] < settings.min_points:
        return _kept(rigid, f"rigid: {start[0]} scan points on the rigid model, fewer than "
                            f"min_points={settings.min_points}")

    widths = _widths(model, settings)
    starts = [(base, points, normals)]
    level = _levelled(base, settings.level_start_deg)
    if level is not None:
        # the rigid fit may lean with the arm's pose: also fit from the base stood upright (below)
        inverse = np.linalg.inv(level)
        starts.append((base @ level, points @ inverse[:3, :3].T + inverse[:3, 3],
                       None if normals is None else normals @ inverse[:3, :3].T))
    fits = [_fit_from(model, *one, q0, settings, widths) for one in starts]
    # the start that explains most scan points (the same scan points, each fit in its own frame);
    # on a tie the rigid registration's own
    best = max(range(len(fits)), key=lambda i: fits[i][2][0])
    edge = _at_the_edge(model, fits[best][1], widths, settings)
    if edge.any():
        # a joint the fit left at the edge of its search range may stand beyond it: search those
        # joints again as far as search_range_max
        wider = np.where(edge, settings.search_range_max, widths)
        fits.append(_fit_from(model, *starts[best], q0, settings, wider))
        best = max(range(len(fits)), key=lambda i: fits[i][2][0])
    transform, q, end = fits[best]
    if end[0] < start[0]:
        return _kept(rigid, f"rigid: the articulated fit explains {end[0]} scan points, the rigid pose {start[0]}")
    link_points, link_rms, confidence = end[1], end[2], end[3]
    frames = transform[None] @ model.frames(q)
    return InstanceFit(transform, q, frames, link_rms, link_points, confidence, True, "fitted")


def _levelled(base: np.ndarray, max_tilt_deg: float) -> np.ndarray | None:
    """(4, 4) the turn about the base frame's origin that stands ``base``'s z axis on the world's
    vertical, up or down, when it leans from it by more than LEVEL_MIN_DEG and at most
    ``max_tilt_deg``; None otherwise (an upright base, a wall mount, the start off).

    Robots are mounted level (floors, pedestals, rails, ceilings), but a rigid model fitted to an arm
    posed otherwise than its model file leans to meet the arm, and the base prior would hold that
    lean. The turn is about the base's own origin, where it stands on its mount."""
    axis = base[:3, 2]
    vertical = np.array([0.0, 0.0, 1.0 if axis[2] >= 0 else -1.0])
    tilt = np.degrees(np.arccos(np.clip(abs(axis[2]), -1.0, 1.0)))
    if max_tilt_deg <= 0 or tilt <= LEVEL_MIN_DEG or tilt > max_tilt_deg:
        return None
    # the world turn taking the axis to the vertical, expressed in the base frame
    cross = np.cross(axis, vertical)
    turn = Rotation.from_rotvec(cross / np.linalg.norm(cross) * np.radians(tilt)).as_matrix()
    level = np.eye(4)
    level[:3, :3] = base[:3, :3].T @ turn @ base[:3, :3]
    return level


def _widths(model: ArticulatedModel, settings: FitSettings) -> np.ndarray:
    """(A,) each joint's search range about its nominal value (rad, or m for a prismatic joint)."""
    return np.where(model.prismatic, settings.search_range_m, settings.search_range)


def _at_the_edge(model: ArticulatedModel, q: np.ndarray, widths: np.ndarray, settings: FitSettings) -> np.ndarray:
    """(A,) bool: revolute joints whose fitted value lies within a coarse step of their search
    range's edge, where the URDF's limits and search_range_max would let the range grow."""
    if settings.search_range_max <= settings.search_range:
        return np.zeros(len(q), bool)
    step = 2.0 * widths / max(settings.search_steps - 1, 1)
    offset = q - model.nominal
    room_low = model.nominal - widths - model.limits[:, 0] > step
    room_high = model.limits[:, 1] - (model.nominal + widths) > step
    low = (offset <= -widths + step) & room_low
    high = (offset >= widths - step) & room_high
    return ~model.prismatic & (low | high)


def _fit_from(model: ArticulatedModel, base: np.ndarray, points, normals, q0: np.ndarray, settings: FitSettings,
              widths: np.ndarray):
    """The coarse-to-fine fit (module docstring) from the base prior ``base`` (4, 4), with the scan
    points near the instance given in its frame, each joint searched within ``widths`` (A,) of its
    nominal value. Returns (the fitted base pose (4, 4) scene-local, q, ``_explained`` of the fit)."""
    bounds = _bounds(model, widths)
    identity = np.eye(4)
    scan = _Scan(points, normals)
    correction, q = identity.copy(), q0.copy()
    passes = max(settings.search_passes, 0)
    fine_iterations = max(settings.iterations // max(passes, 1), 1)
    for step in range(max(passes, 1)):
        # the last sweep looks closer around the previous answer
        shrink = 3.0 if (step and step == passes - 1) else 1.0
        if passes:
            q = _sweep(model, scan, points, normals, correction, q, settings, shrink, bounds, widths)
        if step == 0 and model.base_joint is not None:
            turn, q = _base_yaw(model, scan, correction, q, settings, bounds)
            if turn is not None:
                # the turned base is the prior from here: the frame the points are held in moves with it
                base = base @ turn
                inverse = np.linalg.inv(turn)
                points = points @ inverse[:3, :3].T + inverse[:3, 3]
                normals = None if normals is None else normals @ inverse[:3, :3].T
                scan = _Scan(points, normals)
                correction = identity.copy()
        first = settings.start_distance / shrink ** 0.5
        correction, q = _refine(model, points, normals, correction, q, settings, fine_iterations,
                                max(first, settings.inlier_distance), bounds)
    return base @ correction, q, _explained(model, points, normals, correction, q, settings)


class _Scan:
    """Nearest scan points of points given in the instance's frame: a tree over the scan points within
    the robot's reach plus ``crop_margin_m`` of its base, in that frame. Every sample lies within the
    reach of the corrected base, so while the base moves less than the margin less the hit distance
    (centimetres against a 0.1 m margin) these are the whole scene's nearest points, from a tree of
    one robot's surroundings."""

    def __init__(self, points: np.ndarray, normals: np.ndarray | None) -> None:
        self.tree, self.normals = cKDTree(points), normals

    def hits(self, points: np.ndarray, normals: np.ndarray, distance: float, settings: FitSettings) -> np.ndarray:
        """(...,) bool: a scan point lies within ``distance`` of each point, its normal agreeing."""
        d, nearest = self.tree.query(points.reshape(-1, 3), distance_upper_bound=distance, workers=settings.workers)
        hit = np.isfinite(d)
        if self.normals is not None:
            agree = np.einsum("ij,ij->i", normals.reshape(-1, 3)[hit], self.normals[nearest[hit]])
            hit[hit] = np.abs(agree) >= settings.normal_cos
        return hit.reshape(points.shape[:-1])


def _rigid_result(model: ArticulatedModel, base: np.ndarray, q: np.ndarray) -> InstanceFit:
    links = len(model.model.link_names)
    return InstanceFit(base.copy(), q.copy(), base[None] @ model.frames(q), np.full(links, np.nan),
                       np.zeros(links, np.int64), 0.0, False, "")


def _kept(rigid: InstanceFit, status: str) -> InstanceFit:
    rigid.status = status
    return rigid


def _compatible(model_normals: np.ndarray, scene_normals: np.ndarray | None, index: np.ndarray, cos: float):
    if scene_normals is None:
        return np.ones(len(index), bool)
    return np.abs(np.einsum("ij,ij->i", model_normals, scene_normals[index])) >= cos


def _bounds(model: ArticulatedModel, width: np.ndarray) -> np.ndarray:
    """(A, 2) the values the fit may give each joint: within the URDF's limits and within the search
    range ``width`` (A,) of the nominal configuration. A symmetric distal part (a wrist turned half
    a turn looks alike) must not walk off to a twin pose pass by pass."""
    low = np.maximum(model.limits[:, 0], model.nominal - width)
    high = np.minimum(model.limits[:, 1], model.nominal + width)
    return np.stack([low, np.maximum(high, low)], axis=1)


def _base_yaw(model: ArticulatedModel, scan: _Scan, correction, q, settings: FitSettings, bounds: np.ndarray):
    """The base's turn about the first joint's axis, that joint turned back (module docstring, step 1).

    Returns (turn, q): the (4, 4) turn to apply to the instance frame, ``correction`` folded in, with
    the joint's new value; (None, q) when the current split stays.
    """
    a = model.base_joint
    frames = correction[None] @ model.frames(q)
    child = frames[model.children[a]]
    axis = child[:3, :3] @ model.axes[a]
    centre = child[:3, 3]
    # turns that keep the joint within its bounds once it is turned back
    low, high = q[a] - bounds[a, 1], q[a] - bounds[a, 0]
    turns = np.arange(np.ceil(low / YAW_STEP_RAD), np.floor(high / YAW_STEP_RAD) + 1) * YAW_STEP_RAD
    if len(turns) < 2:
        return None, q
    rotations = Rotation.from_rotvec(turns[:, None] * axis[None]).as_matrix()          # (T, 3, 3)
    moves = np.tile(np.eye(4), (len(turns), 1, 1))
    moves[:, :3, :3] = rotations
    moves[:, :3, 3] = centre - np.einsum("tij,j->ti", rotations, centre)
    index = model.base_samples
    posed, posed_normals = model.posed(frames, np.eye(4), index)
    turned = posed @ moves[:, :3, :3].transpose(0, 2, 1) + moves[:, None, :3, 3]
    turned_normals = posed_normals @ moves[:, :3, :3].transpose(0, 2, 1)
    score = scan.hits(turned, turned_normals, settings.inlier_distance, settings).mean(axis=1)
    current = score[int(np.argmin(np.abs(turns)))]
    best = int(np.argmax(score - 1e-6 * np.abs(turns)))
    if score[best] < current + YAW_MARGIN:
        return None, q
    q = q.copy()
    q[a] = np.clip(q[a] - turns[best], *bounds[a])
    return moves[best] @ correction, q


def _sweep(model: ArticulatedModel, scan: _Scan, points, normals, correction, q, settings: FitSettings,
           shrink: float, bounds: np.ndarray, widths: np.ndarray):
    """One coarse pass along the chain (module docstring, step 1): a full pass tries the whole search
    range around the nominal value, a shrunk one a part of it around the current value."""
    q = q.copy()
    steps = max(int(settings.search_steps), 1)
    offsets = np.linspace(-1.0, 1.0, steps) if steps > 1 else np.zeros(1)
    coarse_links = model.sample_link[model.coarse]
    for a in range(len(q)):
        moved = model.moved[coarse_links, a]
        index = model.coarse[moved]
        if len(index) == 0:
            continue
        width = widths[a] / shrink
        centre = model.nominal[a] if shrink == 1 else q[a]
        values = np.clip(centre + width * offsets, *bounds[a])
        batch = np.repeat(q[None], len(values), axis=0)
        batch[:, a] = values
        posed, posed_normals = model.posed(model.frames(batch), correction, index)
        hit = scan.hits(posed, posed_normals, settings.coarse_distance, settings)
        # links below further actuated joints count less: those joints are not fitted yet
        deeper = model.moved[model.sample_link[index], a + 1:].sum(axis=1)
        weight = 0.5 ** deeper
        score = (hit * weight).sum(axis=1) / weight.sum()
        if len(index) <= settings.search_samples // 2:
            # a small distal part: also the share of the scan points around it each value explains, which
            # tells apart values whose samples all land on the scan, some of them on other links' points
            score = score + _explained_share(posed, posed_normals, weight, points, normals, settings)
        # among equal scores, the value nearest the current one
        score = score - 1e-6 * np.abs(values - q[a])
        q[a] = values[int(np.argmax(score))]
    return q


# Scan points a sweep's scan-to-model share is counted on, at most.
SWEEP_POINTS = 1500


def _explained_share(posed, posed_normals, weight, points, normals, settings: FitSettings) -> np.ndarray:
    """(G,) weighted share of the scan points around the posed samples (G, n, 3) that lie within
    coarse_distance of them, one value per candidate: one tree over every candidate's samples, each
    candidate's copy moved far from the others, so the queries of all candidates are one call."""
    candidates, count = posed.shape[:2]
    low, high = posed.reshape(-1, 3).min(axis=0), posed.reshape(-1, 3).max(axis=0)
    margin = settings.coarse_distance
    around = np.flatnonzero(np.all((points >= low - margin) & (points <= high + margin), axis=1))
    if len(around) == 0:
        return np.zeros(candidates)
    if len(around) > SWEEP_POINTS:
        around = np.random.default_rng(0).choice(around, SWEEP_POINTS, replace=False)
    spread = 10.0 * (float(np.max(high - low)) + 1.0)
    shift = np.zeros((candidates, 1, 3))
    shift[:, 0, 0] = spread * np.arange(candidates)
    tree = cKDTree((posed + shift).reshape(-1, 3))
    queries = points[around][None] + shift
    d, nearest = tree.query(queries.reshape(-1, 3), distance_upper_bound=margin, workers=settings.workers)
    hit = np.isfinite(d)
    sample = np.where(hit, nearest, 0) % count
    credit = np.where(hit, weight[sample], 0.0)
    if normals is not None:
        flat_normals = posed_normals.reshape(-1, 3)[np.where(hit, nearest, 0)]
        scan_normals = np.tile(normals[around], (candidates, 1))
        agree = np.abs(np.einsum("ij,ij->i", flat_normals, scan_normals)) >= settings.normal_cos
        credit = credit * agree
    return credit.reshape(candidates, -1).sum(axis=1) / len(around)


def _refine(model: ArticulatedModel, points, normals, correction, q, settings: FitSettings,
            iterations: int, first_distance: float, bounds: np.ndarray):
    """Gauss-Newton on both point-to-plane terms (module docstring, step 2)."""
    distances = np.geomspace(first_distance, settings.inlier_distance, max(iterations, 1))
    # only scan points that can pair up take part: those near the model where the refinement starts
    posed, _ = model.posed(model.frames(q), correction, model.fine)
    d, _ = cKDTree(posed).query(points, distance_upper_bound=2 * first_distance, workers=settings.workers)
    active = np.flatnonzero(np.isfinite(d))
    if len(active) > settings.refine_points:  # an even subset: the fit's cost stays bounded
        active = np.sort(np.random.default_rng(0).choice(active, settings.refine_points, replace=False))
    points = points[active]
    normals = None if normals is None else normals[active]
    tree = cKDTree(points)
    joints = len(q)
    prior = np.r_[np.full(3, 1.0 / settings.prior_rotation_rad ** 2),
                  np.full(3, 1.0 / settings.prior_translation_m ** 2), np.zeros(joints)] * PRIOR_SCALE_M ** 2
    for distance in distances:
        frames = model.frames(q)
        posed, posed_normals = model.posed(frames, correction, model.fine)
        rows = []
        # model-to-scan: each sample and its nearest scan point, along the scan normal where known
        d, nearest = tree.query(posed, distance_upper_bound=distance, workers=settings.workers)
        keep = np.flatnonzero(np.isfinite(d))
        keep = keep[_compatible(posed_normals[keep], normals, nearest[keep], settings.normal_cos)]
        if len(keep):
            direction = posed_normals[keep] if normals is None else normals[nearest[keep]]
            rows.append((keep, points[nearest[keep]], direction))
        # scan-to-model: each scan point and its nearest posed sample, along the sample's normal
        d, nearest = cKDTree(posed).query(points, distance_upper_bound=distance, workers=settings.workers)
        scan = np.flatnonzero(np.isfinite(d))
        sample = nearest[scan]
        ok = _compatible(posed_normals[sample], normals, scan, settings.normal_cos)
        if ok.any():
            rows.append((sample[ok], points[scan[ok]], posed_normals[sample[ok]]))
        if not rows:
            break
        world = correction @ frames                                       # (L, 4, 4)
        axes = np.einsum("aij,aj->ai", world[model.children, :3, :3], model.axes)
        origins = world[model.children, :3, 3]
        prior_matrix = np.diag(prior)
        if model.base_joint is not None:
            # the base's turn about the first joint's axis: the rigid registration fixed the arm's
            # direction, the sum of that turn and the joint, not the split; only the base's own
            # surface tells it, so the prior holds it loosely (prior_yaw_rad)
            axis = axes[model.base_joint] / np.linalg.norm(axes[model.base_joint])
            yaw = PRIOR_SCALE_M ** 2 / settings.prior_yaw_rad ** 2
            prior_matrix[:3, :3] += (yaw - prior[0]) * np.outer(axis, axis)
        hessian = prior_matrix.copy()
        total = np.r_[Rotation.from_matrix(correction[:3, :3]).as_rotvec(), correction[:3, 3], np.zeros(joints)]
        gradient = prior_matrix @ total
        for sample_index, target, direction in rows:
            p = posed[sample_index]
            residual = np.einsum("ij,ij->i", direction, p - target)
            weight = 1.0 / (1.0 + (residual / (distance / 3.0)) ** 2)
            weight = weight / weight.sum()
            jacobian = np.empty((len(p), 6 + joints))
            jacobian[:, :3] = np.cross(p, direction)
            jacobian[:, 3:6] = direction
            # u . ((p - o) x n) = (p x n) . u - n . (u x o)
            revolute = jacobian[:, :3] @ axes.T - direction @ np.cross(axes, origins).T
            prismatic = direction @ axes.T
            jacobian[:, 6:] = np.where(model.prismatic[None], prismatic, revolute) * model.moved[
                model.sample_link[model.fine[sample_index]]]
            weighted = jacobian * weight[:, None]
            hessian += weighted.T @ jacobian
            gradient += weighted.T @ residual
        hessian += 1e-3 * np.diag(np.diag(hessian)) + 1e-12 * np.eye(len(hessian))
        delta = -np.linalg.solve(hessian, gradient)
        delta[6:] = np.clip(delta[6:], -0.2, 0.2)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(delta[:3]).as_matrix()
        step[:3, 3] = delta[3:6]
        correction = step @ correction
        q = np.clip(q + delta[6:], bounds[:, 0], bounds[:, 1])
    return correction, q


def _explained(model: ArticulatedModel, points, normals, correction, q, settings: FitSettings):
    """How well the model at (correction, q) explains the scan points near it.

    Returns (scan points within inlier_distance, (L,) int64 per link, (L,) RMS point-to-plane
    distance per link, confidence: that count over the scan points within three times the distance).
    """
    posed, posed_normals = model.posed(model.frames(q), correction)
    links = len(model.model.link_names)
    d, nearest = cKDTree(posed).query(points, distance_upper_bound=3 * settings.inlier_distance,
                                      workers=settings.workers)
    around = np.flatnonzero(np.isfinite(d))
    sample = nearest[around]
    plane = np.abs(np.einsum("ij,ij->i", posed_normals[sample], points[around] - posed[sample]))
    inlier = (d[around] < settings.inlier_distance) & _compatible(posed_normals[sample], normals, around,
                                                                  settings.normal_cos)
    link = model.sample_link[sample[inlier]]
    counts = np.bincount(link, minlength=links).astype(np.int64)
    squares = np.bincount(link, weights=plane[inlier] ** 2, minlength=links)
    rms = np.where(counts > 0, np.sqrt(squares / np.maximum(counts, 1)), np.nan)
    confidence = float(inlier.sum() / len(around)) if len(around) else 0.0
    return int(inlier.sum()), counts, rms, confidence
