"""URDF models: the robot's kinematic tree with its link meshes, and the rigid mesh at one configuration.

yourdfpy parses the URDF and loads its meshes; this module only resolves mesh URIs (relative to the
URDF, ``package://`` through configured search paths, the URDF's ancestors and the installed robot
data packages) and turns the result into a :class:`KinematicModel` whose link meshes sit in their
own link frames. The rigid model the pipeline matches is that model posed at its nominal
configuration (:func:`posed_mesh`), so the rigid registration and the articulated fit share frames.
"""

from __future__ import annotations

import functools
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List, Optional

import numpy as np

from mrg_pipeline.artefacts import KinematicModel
from plugins.lib.meshes import decimate
from plugins.lib.urdf import MAX_FACES, data_root, mesh_resolver, scene_triangles

from .readers import InputError

log = logging.getLogger(__name__)

# Surface samples per link model, area-weighted, at least MIN_LINK_SAMPLES on a link with a mesh:
# the articulated fit's residuals are point-to-plane distances to them.
DEFAULT_SAMPLES = 8000
MIN_LINK_SAMPLES = 60
# Installed distributions whose robot data `package://` URIs may point into.
DATA_PACKAGES = ("example-robot-data", "pybullet_data")


@dataclass
class UrdfConfig:
    """How a URDF model is read (``input.urdf``)."""

    # Folders searched for ``package://PKG/...``: a folder holding PKG, or PKG itself.
    package_paths: List[str] = field(default_factory=list)
    # Joint name -> value (rad, m) of the rigid model; joints not named are at 0.
    joints: Optional[Any] = None


def is_urdf(path: Any) -> bool:
    return isinstance(path, (str, Path)) and str(path).lower().endswith(".urdf")


def read_urdf_kinematics(path: str, package_paths=(), joints: dict | None = None, name: str = "model",
                         samples: int = DEFAULT_SAMPLES) -> KinematicModel:
    """The kinematic model of the URDF at ``path``, its nominal configuration set by ``joints``.

    Raises InputError naming the file (or the mesh URI) and the fix.
    """
    file = Path(path)
    if not file.is_file():
        raise InputError(f"model file '{path}' does not exist (paths are relative to the directory you run from)")
    try:
        joints = {str(k): float(v) for k, v in dict(joints or {}).items()}
    except (TypeError, ValueError) as error:
        raise InputError(f"input.urdf.joints must map joint names to values (rad, m), e.g. "
                         f"input.urdf.joints={{elbow_joint:0.8}}; got {joints!r}") from error
    stat = file.stat()
    model = _build(str(file.resolve()), stat.st_mtime_ns, stat.st_size, tuple(str(p) for p in package_paths or ()),
                   tuple(sorted(joints.items())), int(samples))
    return _renamed(model, name)


def read_urdf_mesh(path: str, package_paths=(), joints: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The URDF as one rigid mesh at its nominal configuration, in its root link's frame.

    Returns (V, 3) float64 vertices, metres, and (F, 3) int64 faces.
    """
    model = read_urdf_kinematics(path, package_paths, joints)
    vertices, faces = posed_mesh(model, model.nominal)
    return decimate(vertices, faces, MAX_FACES)


def mesh_files(path: str, package_paths=()) -> list[Path]:
    """The mesh files the URDF at ``path`` names, resolved as when it is read (sorted, each once)."""
    import yourdfpy

    file = Path(path).resolve()
    resolve = _handler(file, tuple(str(p) for p in package_paths or ()))
    try:
        urdf = yourdfpy.URDF.load(str(file), build_scene_graph=False, load_meshes=False)
    except Exception as error:  # yourdfpy raises many types for malformed files
        raise InputError(f"model file '{path}' could not be read as a URDF: {error}") from error
    names = {resolve(element.geometry.mesh.filename) for link in urdf.robot.links
             for element in [*link.visuals, *link.collisions]
             if element.geometry is not None and element.geometry.mesh is not None}
    return sorted(Path(name) for name in names)


def link_transforms(model: KinematicModel, q: np.ndarray) -> np.ndarray:
    """(L, 4, 4) float64 every link's frame in the root frame at the full joint vector ``q`` (J,)."""
    q = _with_mimic(model, np.asarray(q, np.float64))
    frames = np.tile(np.eye(4), (len(model.link_names), 1, 1))
    for j in range(len(model.joint_names)):
        frames[model.joint_child[j]] = frames[model.joint_parent[j]] @ model.joint_origins[j] @ _motion(
            model.joint_types[j], model.joint_axes[j], q[j])
    return frames


def posed_mesh(model: KinematicModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices in the root frame at ``q`` (J,), and (F, 3) int64 faces."""
    frames = link_transforms(model, q)[model.vertex_link]
    vertices = np.einsum("vij,vj->vi", frames[:, :3, :3], model.vertices.astype(np.float64)) + frames[:, :3, 3]
    return vertices, model.faces.astype(np.int64)


def _with_mimic(model: KinematicModel, q: np.ndarray) -> np.ndarray:
    q = q.copy()
    for j in np.flatnonzero(model.joint_mimic >= 0):
        q[j] = model.mimic_multiplier[j] * q[model.joint_mimic[j]] + model.mimic_offset[j]
    return q


def _motion(kind: str, axis: np.ndarray, value: float) -> np.ndarray:
    motion = np.eye(4)
    if kind in ("revolute", "continuous"):
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        motion[:3, :3] = np.eye(3) + np.sin(value) * k + (1 - np.cos(value)) * k @ k
    elif kind == "prismatic":
        motion[:3, 3] = axis * value
    return motion


def _renamed(model: KinematicModel, name: str) -> KinematicModel:
    if model.name == name:
        return model
    import dataclasses

    return dataclasses.replace(model, name=name)


def _handler(urdf: Path, package_paths: tuple[str, ...]):
    """Map a mesh URI of ``urdf`` to a file path (the file may not exist): ``package://`` under the
    configured search paths, the URDF's ancestors, then the installed robot data packages."""
    roots = [Path(p).expanduser().resolve() for p in package_paths]
    roots += list(urdf.parents)
    for package in DATA_PACKAGES:
        try:
            roots.append(data_root(package))
        except ValueError:
            pass
    return mesh_resolver(urdf, roots)


def _check_meshes(urdf, resolve, path: str) -> None:
    for link in urdf.robot.links:
        for element in [*link.visuals, *link.collisions]:
            mesh = element.geometry.mesh if element.geometry is not None else None
            if mesh is None:
                continue
            if not Path(resolve(mesh.filename)).is_file():
                raise InputError(f"model file '{path}': link '{link.name}' mesh '{mesh.filename}' not found; add the "
                                 "folder holding its package to input.urdf.package_paths=[...]")


@functools.lru_cache(maxsize=8)
def _build(path: str, mtime_ns: int, size: int, package_paths: tuple[str, ...], joints: tuple[tuple[str, float], ...],
           samples: int) -> KinematicModel:
    import yourdfpy

    del mtime_ns, size  # part of the cache key only: an edited file is read again
    file = Path(path)
    resolve = _handler(file, package_paths)
    try:
        with warnings.catch_warnings():
            # yourdfpy calls a trimesh API that trimesh deprecates; not ours to fix
            warnings.simplefilter("ignore", DeprecationWarning)
            urdf = yourdfpy.URDF.load(path, filename_handler=resolve, build_scene_graph=False, load_meshes=False)
            _check_meshes(urdf, resolve, path)
            urdf = yourdfpy.URDF.load(path, filename_handler=resolve, build_scene_graph=True, load_meshes=True,
                                      build_collision_scene_graph=True, load_collision_meshes=True)
    except InputError:
        raise
    except Exception as error:  # yourdfpy raises many types for malformed files
        raise InputError(f"model file '{path}' could not be read as a URDF: {error}") from error
    return _kinematic_model(urdf, path, dict(joints), samples)


def _kinematic_model(urdf, path: str, nominal: dict, samples: int, geometry: str = "visual") -> KinematicModel:
    robot = urdf.robot
    root = urdf.base_link
    by_parent: dict[str, list] = {}
    for joint in robot.joints:
        by_parent.setdefault(joint.parent, []).append(joint)
    links, joints = [root], []
    frontier = [root]
    while frontier:  # breadth first: a joint comes after the joint that moves its parent
        parent = frontier.pop(0)
        for joint in by_parent.get(parent, []):
            if joint.child in links:
                raise InputError(f"model file '{path}': link '{joint.child}' has two parents; a URDF is a tree")
            links.append(joint.child)
            joints.append(joint)
            frontier.append(joint.child)
    link_index = {name: i for i, name in enumerate(links)}
    joint_index = {joint.name: i for i, joint in enumerate(joints)}
    unknown = sorted(set(nominal) - {j.name for j in joints if j.type != "fixed" and j.mimic is None})
    if unknown:
        raise InputError(f"input.urdf.joints names {unknown}, not moving joints of '{path}'; its joints: "
                         f"{[j.name for j in joints if j.type != 'fixed' and j.mimic is None]}")

    types, axes, origins, limits, mimic, multiplier, offset = [], [], [], [], [], [], []
    for joint in joints:
        kind = joint.type if joint.type in KinematicModel.JOINT_TYPES else "fixed"
        if kind != joint.type:
            log.warning("%s: joint '%s' of type %s is held fixed (only revolute, continuous and prismatic move)",
                        path, joint.name, joint.type)
        axis = np.array(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), np.float64)
        types.append(kind)
        axes.append(axis / (np.linalg.norm(axis) or 1.0))
        origins.append(np.eye(4) if joint.origin is None else np.asarray(joint.origin, np.float64))
        lower, upper = -np.inf, np.inf
        if kind in ("revolute", "prismatic") and joint.limit is not None:
            lower = joint.limit.lower if joint.limit.lower is not None else -np.inf
            upper = joint.limit.upper if joint.limit.upper is not None else np.inf
        limits.append((lower, upper) if kind != "fixed" else (0.0, 0.0))
        followed = joint.mimic.joint if (joint.mimic is not None and kind != "fixed") else None
        mimic.append(joint_index.get(followed, -1) if followed else -1)
        multiplier.append(float(joint.mimic.multiplier or 1.0) if followed else 1.0)
        offset.append(float(joint.mimic.offset or 0.0) if followed else 0.0)
    q = np.array([nominal.get(joint.name, 0.0) for joint in joints], np.float64)

    vertices, faces, vertex_link = _link_meshes(urdf, link_index, path, geometry)
    points, normals, point_link = _surface_samples(vertices, faces, vertex_link, len(links), samples)
    model = KinematicModel(
        name=Path(path).stem, link_names=links, joint_names=[j.name for j in joints], joint_types=types,
        joint_parent=[link_index[j.parent] for j in joints], joint_child=[link_index[j.child] for j in joints],
        joint_origins=np.reshape(origins, (-1, 4, 4)), joint_axes=np.reshape(axes, (-1, 3)),
        joint_limits=np.reshape(limits, (-1, 2)), joint_mimic=mimic, mimic_multiplier=multiplier,
        mimic_offset=offset, nominal=q, vertices=vertices, faces=faces, vertex_link=vertex_link,
        samples=points, sample_normals=normals, sample_link=point_link)
    model.nominal[:] = _with_mimic(model, model.nominal)
    # a mimic joint's value is its leader's business: only the joints given a value of their own
    outside = [(joints[j].name, float(q[j])) for j in range(len(joints))
               if model.joint_mimic[j] < 0 and not model.joint_limits[j, 0] <= q[j] <= model.joint_limits[j, 1]]
    if outside:
        raise InputError(f"input.urdf.joints puts {outside} outside the limits in '{path}'; give values within them")
    return model


def _link_meshes(urdf, link_index: dict[str, int], path: str, geometry: str = "visual"):
    """Every link's visual (else, in the whole URDF, collision) meshes in the link's own frame,
    decimated link by link past MAX_FACES faces in all (scan points cannot resolve finer detail).
    geometry "collision": the collision meshes first (a catalogue robot whose visual meshes are in
    another unit than its kinematics, as the scene generator reads it: plugins/synth/robots.py)."""
    scenes = (urdf.scene, urdf.collision_scene)
    for scene in (scenes[::-1] if geometry == "collision" else scenes):
        if scene is None:
            continue
        parents = scene.graph.transforms.parents
        owner = {}
        for node in scene.graph.nodes_geometry:
            link = parents.get(node)
            while link is not None and link not in link_index:
                link = parents.get(link)
            owner[node] = link

        def to_link(node: str, scene=scene, owner=owner) -> np.ndarray | None:
            # geometry in the link frame: the link's root-frame pose undone (both at the same q)
            link = owner[node]
            return None if link is None else np.linalg.inv(scene.graph.get(link)[0]) @ scene.graph[node][0]

        vertices, faces, nodes, piece = scene_triangles(scene, to_link)
        if nodes:
            owners = np.array([link_index[owner[node]] for node in nodes], np.int32)[piece]
            if len(faces) > MAX_FACES:
                vertices, faces, owners = _decimate_per_link(vertices, faces, owners)
            return vertices, faces, owners
    raise InputError(f"model file '{path}' has no visual or collision meshes; a URDF model needs link geometry")


def _decimate_per_link(vertices, faces, owners):
    link_of_face = owners[faces[:, 0]]
    keep = MAX_FACES / len(faces)
    out_v, out_f, out_o, offset = [], [], [], 0
    for link in np.unique(link_of_face):  # a loop over links, not points
        sub = faces[link_of_face == link]
        used, inverse = np.unique(sub, return_inverse=True)
        v, f = decimate(vertices[used], inverse.reshape(-1, 3), max(int(len(sub) * keep), 100))
        out_v.append(v)
        out_f.append(f + offset)
        out_o.append(np.full(len(v), link, np.int32))
        offset += len(v)
    return np.concatenate(out_v), np.concatenate(out_f), np.concatenate(out_o)


def _surface_samples(vertices, faces, vertex_link, links: int, count: int):
    """Area-weighted samples of every link's surface, at least MIN_LINK_SAMPLES per meshed link,
    with their faces' outward normals; a fixed seed, so a model always samples alike."""
    rng = np.random.default_rng(0)
    triangles = vertices[faces]
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face_link = vertex_link[faces[:, 0]]
    link_area = np.bincount(face_link, weights=area, minlength=links)
    per_link = np.where(link_area > 0, np.maximum(np.round(count * link_area / link_area.sum()), MIN_LINK_SAMPLES), 0)
    # choose faces link by link: each link's share of its samples, by area within the link
    weight = area * (per_link[face_link] / np.maximum(link_area[face_link], 1e-12))
    picks = rng.choice(len(faces), size=int(per_link.sum()), p=weight / weight.sum())
    u, v = rng.random(len(picks)), rng.random(len(picks))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = triangles[picks]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[picks] / np.maximum(np.linalg.norm(cross[picks], axis=1, keepdims=True), 1e-12)
    return points, normals, face_link[picks]
