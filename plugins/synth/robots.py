"""Robot CAD models for synthetic scenes, composed from URDFs shipped in installed packages.

A robot is described by a :class:`RobotSpec` (URDF + joint configuration).
:func:`robot_mesh` forward-kinematises the URDF with yourdfpy and returns the
whole posed arm as a single rigid triangle mesh in the robot base frame, which
is what a registration pipeline sees in a static scan.

Model data is never downloaded: URDFs are resolved inside installed
distributions (``example-robot-data`` ships a cmeel prefix with
``share/example-robot-data/robots``; ``pybullet`` ships ``pybullet_data``).
"""

from __future__ import annotations

import functools
import io
import importlib.metadata
import importlib.util
import os
import sys
import sysconfig
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "RobotSpec",
    "BUILTIN_ROBOTS",
    "available_robots",
    "data_root",
    "resolve_urdf",
    "robot_mesh",
    "load_robot",
    "is_builtin",
    "builtin_spec",
]

# A robot mesh above this is decimated: ray casting and surface sampling costs
# grow with triangle count and scan points cannot resolve finer detail anyway.
MAX_FACES = 200_000


@dataclass(frozen=True)
class RobotSpec:
    """A robot model at a fixed joint configuration.

    Attributes:
        name: human-readable identifier.
        urdf: URDF path relative to the data root of ``package``, or absolute
            when ``package`` is None.
        package: ``"example-robot-data"``, ``"pybullet_data"``, ``"rtb-data"`` or None.
        joints: ``(joint_name, value)`` pairs, radians (metres for prismatic
            joints); actuated joints not listed are 0. A tuple (not a dict) so
            the spec is hashable and can key the mesh cache.
        geometry: ``"visual"`` (the default; collision meshes only when no link
            has a visual one) or ``"collision"``, for URDFs whose visual meshes
            are in another unit than their kinematics (rtb-data's KR 210).
    """

    name: str
    urdf: str
    package: str | None = None
    joints: tuple[tuple[str, float], ...] = ()
    geometry: str = "visual"


_ERD = "example-robot-data/robots"

# Configurations are "mid-task" poses: elbow bent, wrist pitched down, away
# from singularities, with all links above the base plane (z >= 0) so the robot
# does not intersect the floor it stands on.
BUILTIN_ROBOTS: dict[str, RobotSpec] = {
    "ur10": RobotSpec(
        name="ur10",
        urdf=f"{_ERD}/ur_description/urdf/ur10_robot.urdf",
        package="example-robot-data",
        joints=(
            ("shoulder_pan_joint", 0.3),
            ("shoulder_lift_joint", -1.5),
            ("elbow_joint", 0.8),
            ("wrist_1_joint", -0.9),
            ("wrist_2_joint", -1.57),
            ("wrist_3_joint", 0.4),
        ),
    ),
    "ur5": RobotSpec(
        name="ur5",
        urdf=f"{_ERD}/ur_description/urdf/ur5_robot.urdf",
        package="example-robot-data",
        joints=(
            ("shoulder_pan_joint", -0.4),
            ("shoulder_lift_joint", -1.3),
            ("elbow_joint", 1.1),
            ("wrist_1_joint", -1.4),
            ("wrist_2_joint", -1.57),
            ("wrist_3_joint", 0.0),
        ),
    ),
    "xarm7": RobotSpec(
        name="xarm7",
        urdf=f"{_ERD}/xarm_description/urdf/xarm7.urdf",
        package="example-robot-data",
        joints=(
            ("joint2", 0.3),
            ("joint4", 1.1),
            ("joint6", 0.8),
        ),
    ),
    "panda": RobotSpec(
        name="panda",
        urdf=f"{_ERD}/panda_description/urdf/panda.urdf",
        package="example-robot-data",
        joints=(
            ("panda_joint2", -0.4),
            ("panda_joint4", -2.2),
            ("panda_joint6", 1.8),
            ("panda_joint7", 0.785),
            ("panda_finger_joint1", 0.03),
        ),
    ),
    "kuka_iiwa": RobotSpec(
        name="kuka_iiwa",
        urdf="kuka_iiwa/model.urdf",
        package="pybullet_data",
        joints=(
            ("lbr_iiwa_joint_2", 0.6),
            ("lbr_iiwa_joint_4", -1.3),
            ("lbr_iiwa_joint_6", 0.9),
        ),
    ),
}


def _site_dirs() -> list[Path]:
    """Directories where distributions may have put data files."""
    cands: list[str] = []
    for key in ("purelib", "platlib", "data"):
        try:
            cands.append(sysconfig.get_paths()[key])
        except KeyError:
            pass
    cands += [p for p in sys.path if p]
    cands += [sys.prefix, os.path.join(sys.prefix, "local")]
    out: list[Path] = []
    for c in cands:
        p = Path(c)
        if p.is_dir() and p not in out:
            out.append(p)
    return out


@functools.lru_cache(maxsize=None)
def data_root(package: str) -> Path:
    """Directory that ``RobotSpec.urdf`` paths of ``package`` are relative to.

    For ``example-robot-data`` this is the ``share`` folder that contains
    ``example-robot-data/robots`` (also the root of its ``package://`` URIs).

    Raises:
        ValueError: package unknown or not installed.
    """
    if package == "example-robot-data":
        marker = Path("example-robot-data") / "robots"
        # The distribution's own file list is authoritative (works for any
        # install prefix); the directory scan covers editable/odd layouts.
        try:
            dist = importlib.metadata.distribution("example-robot-data")
            for f in dist.files or ():
                s = str(f).replace("\\", "/")
                i = s.find("/example-robot-data/robots/")
                if i >= 0:
                    share = Path(str(dist.locate_file(s[:i])))
                    if (share / marker).is_dir():
                        return share.resolve()
        except importlib.metadata.PackageNotFoundError:
            pass
        for d in _site_dirs():
            for share in (d / "cmeel.prefix" / "share", d / "share"):
                if (share / marker).is_dir():
                    return share.resolve()
        raise ValueError(
            "example-robot-data is not installed (pip install example-robot-data)"
        )
    if package == "pybullet_data":
        spec = importlib.util.find_spec("pybullet_data")
        if spec is not None and spec.submodule_search_locations:
            return Path(list(spec.submodule_search_locations)[0]).resolve()
        raise ValueError("pybullet_data is not installed (pip install pybullet)")
    if package == "rtb-data":
        spec = importlib.util.find_spec("rtbdata")
        if spec is not None and spec.submodule_search_locations:
            return Path(list(spec.submodule_search_locations)[0]).resolve()
        raise ValueError("rtb-data is not installed (pip install rtb-data)")
    raise ValueError(f"unknown robot data package {package!r}")


def resolve_urdf(spec: RobotSpec) -> Path:
    """Absolute path of the spec's URDF (not checked for existence)."""
    if spec.package is None:
        return Path(spec.urdf).expanduser().resolve()
    return data_root(spec.package) / spec.urdf


def available_robots() -> list[str]:
    """Names in :data:`BUILTIN_ROBOTS` whose URDF is installed on this machine."""
    out = []
    for name, spec in BUILTIN_ROBOTS.items():
        try:
            if resolve_urdf(spec).is_file():
                out.append(name)
        except ValueError:
            pass
    return out


def _make_filename_handler(urdf_path: Path, package: str | None):
    """Map URDF mesh URIs to files.

    ``package://PKG/rest`` is looked up under the spec's data root and under
    every ancestor of the URDF (ROS layout: PKG is a folder above the URDF);
    failing that, ``rest`` under the folder above the URDF's own folder (the
    URDF's package, when a distribution renamed it: rtb-data ships
    ``kuka_kr16_support`` as ``kuka_kr16``).
    """
    roots: list[Path] = []
    if package is not None:
        roots.append(data_root(package))
    roots += list(urdf_path.parents)
    base = urdf_path.parent

    def handler(fname: str) -> str:
        if fname.startswith("file://"):
            fname = fname[len("file://") :]
        if fname.startswith("package://"):
            rest = fname[len("package://") :]
            pkg = rest.split("/", 1)[0]
            for r in roots:
                if (r / rest).exists():
                    return str(r / rest)
                if r.name == pkg and (r.parent / rest).exists():
                    return str(r.parent / rest)
            own = urdf_path.parent.parent / rest.split("/", 1)[-1]
            if own.exists():
                return str(own)
            return str(roots[0] / rest) if roots else rest
        p = Path(fname)
        return str(p if p.is_absolute() else base / p)

    return handler


def _scene_to_arrays(scene) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate every geometry node of a trimesh scene in its root frame."""
    import trimesh

    verts, faces, off = [], [], 0
    for node in scene.graph.nodes_geometry:
        T, geom_name = scene.graph[node]
        g = scene.geometry.get(geom_name)
        if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        f = np.asarray(g.faces, dtype=np.int64)
        if np.linalg.det(T[:3, :3]) < 0:  # mirrored links keep outward normals
            f = f[:, ::-1]
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(verts), np.concatenate(faces)


def _decimate(
    v: np.ndarray, f: np.ndarray, max_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32))
    )
    m = m.merge_close_vertices(1e-6)
    if len(m.triangles) > max_faces:
        m = m.simplify_quadric_decimation(max_faces)
    m.remove_degenerate_triangles()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)


def expand_xacro(path: Path) -> io.StringIO:
    """The URDF a ``.xacro`` file expands to, as a stream for yourdfpy.

    ``$(find PKG)`` resolves to a sibling folder of the file's package (``PKG``, or ``PKG``
    without ``_support``, as rtb-data names the ROS-Industrial support packages), not through
    a ROS installation, which this project does not have.
    """
    try:
        import xacro
        import xacro.substitution_args as substitution
    except ImportError as error:  # pragma: no cover - xacro is a dependency
        raise ValueError(f"{path}: reading .xacro files needs the xacro package (pip install xacro)") from error
    packages = path.resolve().parent.parent.parent

    def find(package: str) -> str:
        for candidate in (packages / package, packages / package.replace("_support", "")):
            if candidate.is_dir():
                return str(candidate)
        raise ValueError(f"{path}: $(find {package}) names no folder beside {packages}")

    saved = substitution._eval_find
    substitution._eval_find = find
    try:
        return io.StringIO(xacro.process_file(str(path)).toxml())
    finally:
        substitution._eval_find = saved


@functools.lru_cache(maxsize=32)
def robot_mesh(spec: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """Posed robot as one rigid triangle mesh.

    Visual meshes are used; links without visual meshes in the whole URDF fall
    back to collision meshes. Meshes over :data:`MAX_FACES` are decimated.

    Returns:
        vertices: (V, 3) float64, metres, robot base (URDF root) frame, z up.
        faces: (F, 3) int64 indices into ``vertices``.
        Both arrays are read-only because they are shared through the cache.

    Raises:
        ValueError: URDF missing, unreadable, unknown joint names, or no meshes.
    """
    import yourdfpy

    path = resolve_urdf(spec)
    if not path.is_file():
        raise ValueError(f"robot {spec.name!r}: URDF not found: {path}")
    handler = _make_filename_handler(path, spec.package)
    try:
        with warnings.catch_warnings():
            # yourdfpy calls a trimesh API that trimesh deprecates; not ours to fix
            warnings.simplefilter("ignore", DeprecationWarning)
            urdf = yourdfpy.URDF.load(
                expand_xacro(path) if path.suffix == ".xacro" else str(path),
                filename_handler=handler,
                build_scene_graph=True,
                load_meshes=True,
                build_collision_scene_graph=True,
                load_collision_meshes=True,
            )
            joints = dict(spec.joints)
            unknown = set(joints) - set(urdf.actuated_joint_names)
            if not unknown:
                cfg = np.array([joints.get(n, 0.0) for n in urdf.actuated_joint_names])
                if len(cfg):
                    urdf.update_cfg(cfg)
    except Exception as e:  # yourdfpy raises many types for malformed files
        raise ValueError(f"robot {spec.name!r}: cannot load URDF {path}: {e}") from e

    if unknown:
        raise ValueError(
            f"robot {spec.name!r}: joints {sorted(unknown)} not actuated in {path}; "
            f"known: {urdf.actuated_joint_names}"
        )

    v, f = (np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    scenes = (urdf.scene, urdf.collision_scene)
    if spec.geometry == "collision":
        scenes = scenes[::-1]
    for scene in scenes:
        if scene is not None:
            v, f = _scene_to_arrays(scene)
            if len(f):
                break
    if len(f) == 0:
        raise ValueError(f"robot {spec.name!r}: no visual or collision meshes in {path}")
    v, f = _decimate(v, f, MAX_FACES)
    v.flags.writeable = False
    f.flags.writeable = False
    return v, f


def is_builtin(name: str) -> bool:
    """True for a name of :data:`BUILTIN_ROBOTS` or of the arm catalogue (``plugins.synth.catalogue``)."""
    from .catalogue import CATALOGUE

    return name in BUILTIN_ROBOTS or name in CATALOGUE


def builtin_spec(name: str) -> RobotSpec:
    """The :class:`RobotSpec` of a builtin or catalogue name, at its working (home) configuration."""
    from .catalogue import CATALOGUE

    if name in BUILTIN_ROBOTS:
        return BUILTIN_ROBOTS[name]
    if name in CATALOGUE:
        return CATALOGUE[name].spec
    raise ValueError(f"{name!r} is neither a builtin robot {sorted(BUILTIN_ROBOTS)} nor a catalogue arm "
                     "(python -m plugins.synth.catalogue lists them)")


def load_robot(
    name_or_urdf: str, joints: dict[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of a builtin robot (by name) or of a user URDF (by path).

    Args:
        name_or_urdf: key of :data:`BUILTIN_ROBOTS` or a path to a ``.urdf``.
        joints: joint values (rad) that override / replace the builtin
            configuration; for a user URDF, unspecified joints are 0.

    Returns:
        ``(vertices (V,3) float64 metres, faces (F,3) int64)`` as :func:`robot_mesh`.
    """
    if is_builtin(name_or_urdf):
        spec = builtin_spec(name_or_urdf)
        if joints is not None:
            merged = dict(spec.joints) | {k: float(x) for k, x in joints.items()}
            spec = RobotSpec(spec.name, spec.urdf, spec.package, tuple(sorted(merged.items())), spec.geometry)
        return robot_mesh(spec)
    p = Path(name_or_urdf).expanduser()
    if p.suffix.lower() in (".stl", ".obj", ".ply", ".glb", ".gltf", ".off"):
        # A plain mesh is already one rigid robot in its working pose: no joints to apply.
        if joints:
            raise ValueError(f"joints were given for the plain mesh {name_or_urdf!r}; a mesh has no joints")
        return _plain_mesh(str(p.resolve()))
    if p.suffix.lower() != ".urdf" and not p.exists():
        raise ValueError(
            f"{name_or_urdf!r} is neither a builtin robot {sorted(BUILTIN_ROBOTS)}, "
            "a catalogue arm (python -m plugins.synth.catalogue lists them) nor a URDF path"
        )
    spec = RobotSpec(
        name=p.stem,
        urdf=str(p.resolve()),
        package=None,
        joints=tuple(sorted((k, float(x)) for k, x in (joints or {}).items())),
    )
    return robot_mesh(spec)


@functools.lru_cache(maxsize=16)
def _plain_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """A robot given as one mesh file (base at the origin, z up, metres), read-only arrays."""
    import trimesh

    if not Path(path).is_file():
        raise ValueError(f"robot mesh {path!r} does not exist")
    mesh = trimesh.load(path, force="mesh", process=False)
    vertices = np.array(mesh.vertices, np.float64)
    faces = np.array(mesh.faces, np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError(f"robot mesh {path!r} has no faces")
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces
