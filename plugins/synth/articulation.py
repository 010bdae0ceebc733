"""Robot arms in their own joint configurations: forward kinematics of a URDF's link meshes.

:func:`arm_model` loads a URDF once (link meshes decimated once, each in its own frame); then
``model.mesh(q)`` poses the whole arm as one rigid mesh in the base frame in milliseconds, and
``model.sample_configuration(rng, spread)`` draws a configuration within the joint limits around
the home pose that keeps every link above the base plane and adds no self-contact the home pose
does not have (cheap checks on surface samples; no exact collision test).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import numpy as np

from .robots import MAX_FACES, RobotSpec, _decimate, _make_filename_handler, expand_xacro, resolve_urdf

__all__ = ["ArmModel", "arm_model", "SPREADS"]

# Named spreads (rad, the amplitude of the uniform draw about home per joint; wrist joints
# get twice this): "medium" is the +-0.35 rad (wrist +-0.7) of issue 20's posed cells.
SPREADS = {"none": 0.0, "small": 0.15, "medium": 0.35, "large": 0.8}

# Surface samples per link geometry for the self-contact check, and the contact distance.
_CONTACT_SAMPLES = 96
_CONTACT_M = 0.01
# A link may reach this far below the base plane (metres): base plates sit at z ~ 0.
_FLOOR_TOLERANCE_M = 0.005


@dataclass
class ArmModel:
    """A URDF's actuated joints and link meshes, posable.

    joint_names: (A,) actuated joints, in the URDF's order.
    limits:      (A, 2) float64 lower, upper (rad or m); (-pi, pi) for continuous joints.
    home:        (A,) float64 the spec's configuration (joints it does not list: 0, clipped into the limits).
    wrist, fixed: (A,) bool, joints drawn twice as far / never moved by sample_configuration.
    """

    name: str
    joint_names: list[str]
    limits: np.ndarray
    home: np.ndarray
    wrist: np.ndarray
    fixed: np.ndarray
    _urdf: object = field(repr=False)
    _nodes: list[str] = field(repr=False)
    _vertices: list[np.ndarray] = field(repr=False)   # per geometry node, node frame
    _faces: list[np.ndarray] = field(repr=False)
    _samples: np.ndarray = field(repr=False)          # (S, 3) contact samples, node frames
    _sample_node: np.ndarray = field(repr=False)      # (S,) node index of each sample
    _checked: np.ndarray = field(repr=False)          # (N, N) bool node pairs the contact check looks at
    _home_zmin: float = 0.0
    _use_collision: bool = False                     # the URDF's collision meshes are the geometry

    def transforms(self, q: np.ndarray) -> np.ndarray:
        """(N, 4, 4) base-frame transform of every geometry node at configuration q (A,)."""
        self._urdf.update_cfg(np.asarray(q, np.float64))
        graph = self._urdf_scene().graph
        return np.stack([graph[node][0] for node in self._nodes])

    def mesh(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The arm at q (A,) as one mesh: vertices (V, 3) float64 metres, base frame; faces (F, 3) int64."""
        T = self.transforms(q)
        verts, faces, offset = [], [], 0
        for k, (v, f) in enumerate(zip(self._vertices, self._faces)):
            verts.append(v @ T[k, :3, :3].T + T[k, :3, 3])
            faces.append((f[:, ::-1] if np.linalg.det(T[k, :3, :3]) < 0 else f) + offset)
            offset += len(v)
        return np.concatenate(verts), np.concatenate(faces)

    def admissible(self, q: np.ndarray) -> bool:
        """Every link above the base plane and no link pair in contact that is apart at home."""
        T = self.transforms(q)
        points = np.einsum("sij,sj->si", T[self._sample_node, :3, :3], self._samples) + T[self._sample_node, :3, 3]
        zmin = min(float((v @ T[k, 2, :3] + T[k, 2, 3]).min()) for k, v in enumerate(self._vertices))
        if zmin < min(self._home_zmin, 0.0) - _FLOOR_TOLERANCE_M:
            return False
        return not self._contacts(points).any()

    def _contacts(self, points: np.ndarray) -> np.ndarray:
        from scipy.spatial import cKDTree

        pairs = cKDTree(points).query_pairs(_CONTACT_M, output_type="ndarray")
        if len(pairs) == 0:
            return np.zeros(0, bool)
        a, b = self._sample_node[pairs[:, 0]], self._sample_node[pairs[:, 1]]
        return self._checked[a, b]

    def sample_configuration(self, rng: np.random.Generator, spread: float, wrist_factor: float = 2.0,
                             tries: int = 12) -> np.ndarray:
        """(A,) float64 q: home + spread * U(-1, 1) per joint (wrist joints x wrist_factor, fixed
        joints 0), clipped to the limits, redrawn until :meth:`admissible` (the spread halves
        after every ``tries`` rejections; home itself after three halvings)."""
        amplitude = np.where(self.fixed, 0.0, np.where(self.wrist, wrist_factor, 1.0)) * float(spread)
        if not amplitude.any():
            return self.home.copy()
        for _ in range(4):
            for _ in range(tries):
                q = np.clip(self.home + amplitude * rng.uniform(-1.0, 1.0, len(self.home)),
                            self.limits[:, 0], self.limits[:, 1])
                if self.admissible(q):
                    return q
            amplitude = amplitude / 2
        return self.home.copy()

    def _urdf_scene(self):
        return self._urdf.collision_scene if self._use_collision else self._urdf.scene


def _link_hops(urdf) -> tuple[list[str], np.ndarray]:
    """Link names and (L, L) count of movable joints on the path between every two links."""
    links = [link.name for link in urdf.robot.links]
    index = {name: i for i, name in enumerate(links)}
    hops = np.full((len(links), len(links)), 10 ** 6, np.int64)
    np.fill_diagonal(hops, 0)
    for joint in urdf.robot.joints:
        a, b = index[joint.parent], index[joint.child]
        hops[a, b] = hops[b, a] = 0 if joint.type == "fixed" else 1
    for k in range(len(links)):  # Floyd-Warshall on a tree of a few dozen links
        hops = np.minimum(hops, hops[:, k, None] + hops[None, k, :])
    return links, hops


@functools.lru_cache(maxsize=32)
def arm_model(spec: RobotSpec) -> ArmModel:
    """The posable model of a robot spec (cached: loading a URDF takes 0.1-2 s)."""
    import trimesh
    import yourdfpy
    from scipy.spatial import cKDTree

    from .catalogue import CATALOGUE
    from plugins.lib.meshes import sample_mesh_surface

    path = resolve_urdf(spec)
    if not path.is_file():
        raise ValueError(f"robot {spec.name!r}: URDF not found: {path}")
    collision = spec.geometry == "collision"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            urdf = yourdfpy.URDF.load(
                expand_xacro(path) if path.suffix == ".xacro" else str(path),
                filename_handler=_make_filename_handler(path, spec.package), build_scene_graph=True,
                load_meshes=True, build_collision_scene_graph=True, load_collision_meshes=True)
    except Exception as e:  # yourdfpy raises many types for malformed files
        raise ValueError(f"robot {spec.name!r}: cannot load URDF {path}: {e}") from e
    names = list(urdf.actuated_joint_names)
    joints = {j.name: j for j in urdf.robot.joints}
    limits = np.array([
        (-np.pi, np.pi) if joints[n].type == "continuous" or joints[n].limit is None
        or joints[n].limit.lower is None or joints[n].limit.upper is None
        else (joints[n].limit.lower, joints[n].limit.upper) for n in names], np.float64).reshape(-1, 2)
    given = dict(spec.joints)
    unknown = set(given) - set(names)
    if unknown:
        raise ValueError(f"robot {spec.name!r}: joints {sorted(unknown)} not actuated in {path}; known: {names}")
    home = np.clip(np.array([given.get(n, 0.0) for n in names], np.float64), limits[:, 0], limits[:, 1])
    entry = CATALOGUE.get(spec.name)
    if entry is not None:
        wrist = np.array([n in entry.wrist for n in names], bool)
        fixed = np.array([n in entry.fixed for n in names], bool)
    else:  # a user URDF: the last three joints are the hand's, grippers stay as they are
        fixed = np.array([("finger" in n or "gripper" in n) for n in names], bool)
        wrist = np.zeros(len(names), bool)
        wrist[np.flatnonzero(~fixed)[-3:]] = True

    scene = urdf.collision_scene if collision else urdf.scene
    if scene is None or not scene.graph.nodes_geometry:
        collision, scene = True, urdf.collision_scene
    nodes, verts, faces, parents = [], [], [], []
    for node in scene.graph.nodes_geometry:
        _, geometry = scene.graph[node]
        g = scene.geometry.get(geometry)
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            nodes.append(node)
            verts.append(np.asarray(g.vertices, np.float64))
            faces.append(np.asarray(g.faces, np.int64))
            parents.append(scene.graph.transforms.parents.get(node))
    if not nodes:
        raise ValueError(f"robot {spec.name!r}: no visual or collision meshes in {path}")
    total = sum(len(f) for f in faces)
    for k in range(len(nodes)):
        target = max(64, int(len(faces[k]) * MAX_FACES / total)) if total > MAX_FACES else len(faces[k]) + 1
        verts[k], faces[k] = _decimate(verts[k], faces[k], target)

    links, hops = _link_hops(urdf)
    index = {name: i for i, name in enumerate(links)}
    node_link = np.array([index.get(_owning_link(scene, node, index), 0) for node in nodes])
    rng = np.random.default_rng(0)
    samples = [sample_mesh_surface(v, f, _CONTACT_SAMPLES, rng) for v, f in zip(verts, faces)]
    model = ArmModel(spec.name, names, limits, home, wrist, fixed, urdf, nodes, verts, faces,
                     np.concatenate(samples), np.repeat(np.arange(len(nodes)), _CONTACT_SAMPLES),
                     np.zeros((len(nodes), len(nodes)), bool))
    model._use_collision = collision
    # contacts between links two or more movable joints apart count, unless they touch at home
    far = hops[node_link[:, None], node_link[None, :]] >= 2
    T = model.transforms(home)
    points = np.einsum("sij,sj->si", T[model._sample_node, :3, :3], model._samples) + T[model._sample_node, :3, 3]
    touching = np.zeros_like(far)
    pairs = cKDTree(points).query_pairs(_CONTACT_M, output_type="ndarray")
    if len(pairs):
        a, b = model._sample_node[pairs[:, 0]], model._sample_node[pairs[:, 1]]
        touching[a, b] = touching[b, a] = True
    model._checked = far & ~touching
    model._checked = model._checked | model._checked.T
    home_mesh, _ = model.mesh(home)
    model._home_zmin = float(home_mesh[:, 2].min())
    return model


def _owning_link(scene, node: str, links: dict[str, int]) -> str | None:
    """The URDF link a geometry node hangs from (the first ancestor frame that is a link)."""
    parents = scene.graph.transforms.parents
    current = parents.get(node)
    while current is not None and current not in links:
        current = parents.get(current)
    return current

