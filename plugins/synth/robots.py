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
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plugins.lib.meshes import decimate as _decimate
from plugins.lib.urdf import MAX_FACES, data_root, expand_xacro, mesh_resolver, scene_triangles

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
    return mesh_resolver(urdf_path, roots, renamed_package=True)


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
            v, f, _, _ = scene_triangles(scene)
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
