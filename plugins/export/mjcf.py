"""``scene.xml``: the registered scene as a MuJoCo (MJCF) world.

Layout of the world (scan's world frame, metres, Z up)::

    <mujoco model="mrg_scene">
      <asset>
        <mesh name="<model>" file="model.stl"/>      the CAD model, shared by its instances
                                                     (model_<name>.stl each, with several models)
        <hfield name="residual_scan" .../>           the residual scan as a height field
      </asset>
      <worldbody>
        <geom name="floor" type="plane"/>            at the height field's floor level
        <geom name="residual_scan" type="hfield"/>
        <body name="ur10_01" pos="x y z" quat="w x y z">   one per instance, pose = T
          <geom name="ur10_01" type="mesh" mesh="<model>"/>
        </body> ...

Instance bodies of a mesh model have no joints: they are welded to the world, as bolted robots
are (a user swaps in the robot's articulated MJCF at the same pose to simulate it).

An instance of a URDF model with the articulate stage's fit is its kinematic tree instead: the
instance body (at T, still welded) is the root link, and every other link is a body
``<instance>/<link>`` below its parent link's body with the URDF joint between them
(``<instance>/<joint>``: ``hinge`` for revolute and continuous, ``slide`` for prismatic, none for
fixed; the URDF's limits as ``range``), its link mesh (``<model>/<link>``, file
``link_<model>_<link>.stl``) as a geom. Each body sits where the fit put its link, and each
joint's ``ref`` is its fitted value, so the model's ``qpos0`` is the fitted q and
``mj_forward`` on fresh data places the links as the fit did; the keyframe ``fitted`` holds the
same qpos. Mimic joints follow their leader through a joint equality. The scan says nothing about
masses, so every link body gets a placeholder inertial (``LINK_MASS``) that lets MuJoCo compile
moving bodies; simulating dynamics needs the robot maker's inertials. ``pos`` is T's
translation and ``quat`` its rotation in MuJoCo's (w, x, y, z) order, both at full double
precision, so ``MjModel.body_pos`` / ``body_quat`` reproduce instances.json. Georeferenced
scans keep their world coordinates (MuJoCo computes in double; only its OpenGL viewer,
single precision, may jitter that far from the origin).

Why a height field for the residual scan: MuJoCo collides a mesh geom as its convex hull,
so the scan as one mesh would fill the whole cell; a height field is MuJoCo's non-convex
static terrain, cheap and robust in collision. It is 2.5-D: each grid vertex holds a high
quantile (95 %) of the heights of the residual points nearest to it, so overhangs (cable
trays, tables) become solid down to the floor, and stray points do not stand as spikes.
Points higher than ``max_height`` above the floor are left out so that a scanned hall
ceiling does not turn the cell into a block.

The document is built with ``mujoco.MjSpec`` and compiled (with the STL files given as
in-memory assets) before it is written, so a world MuJoCo would refuse never leaves the stage,
and the XML is MuJoCo's own (``MjSpec.to_xml``). MuJoCo's XML writer prints 6 significant
digits by default, which would move a georeferenced body by decimetres; :func:`_exact_numbers`
switches it to the shortest text that reads back as the same double for the duration of the
write (libmujoco's exported ``_mjPRIVATE__set_xml_precision``, the switch MuJoCo's own
round-trip tests use), and the stage refuses to write when that switch is missing.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mrg_pipeline.geometry import rotation_to_quaternion

if TYPE_CHECKING:
    import mujoco

# mujoco (half a second to import) is imported inside the functions that build the world, so that
# loading the registry (``--help``, listing the stages) does not pay for it.

MODEL_FILE = "model.stl"
FITTED_KEY = "fitted"
# Placeholder inertial of a link body (kg, kg m^2): see the module docstring.
LINK_MASS, LINK_INERTIA = 1.0, 0.01
RESIDUAL_NAME = "residual_scan"
# Depth of the solid box MuJoCo puts under a height field (hfield size[3]); only needs to be
# positive and thick enough that nothing tunnels through the terrain.
HFIELD_BASE = 0.1
FLOOR_OFFSET = 0.001


@dataclass(frozen=True)
class HeightField:
    """A regular grid of heights over the scan's XY plane.

    heights: (nrow, ncol) float64 metres above ``floor_z``, >= 0; row 0 is the lowest y,
             column 0 the lowest x.
    origin:  (2,) float64 world x, y of grid vertex (row 0, column 0).
    cell:    metres between neighbouring grid vertices.
    floor_z: world z of height 0.
    """

    heights: np.ndarray
    origin: np.ndarray
    cell: float
    floor_z: float

    @property
    def center(self) -> np.ndarray:
        """(2,) world x, y of the grid's centre (the MuJoCo geom's position)."""
        nrow, ncol = self.heights.shape
        return self.origin + 0.5 * self.cell * np.array([ncol - 1, nrow - 1])


def residual_heightfield(points: np.ndarray, cell: float, max_cells: int, max_height: float,
                         floor_z: float | None = None, min_points: int = 3,
                         quantile: float = 0.95) -> HeightField | None:
    """Height field of world points (N, 3) float64 metres; None when no point is usable.

    The floor is ``floor_z`` or, when None, the 1st percentile of the points' z (robust to a
    few noise points below the floor). The grid covers the XY bounding box of the points at
    most ``max_height`` above the floor with vertices ``cell`` apart; the spacing grows when
    the grid would exceed ``max_cells`` vertices (MJCF text grows with it). Each vertex gets
    the ``quantile`` of the heights of the points nearest to it, or 0 with fewer than
    ``min_points`` of them: a scan's stray points (mixed pixels at edges, dust) would
    otherwise stand as thin spikes, while a wall or a robot base is many points.
    """
    if cell <= 0 or max_cells < 4 or max_height <= 0 or min_points < 1 or not 0 <= quantile <= 1:
        raise ValueError(f"export_sim: hfield_cell ({cell}) and hfield_max_height ({max_height}) must be "
                         f"positive, hfield_max_cells ({max_cells}) at least 4, hfield_min_points "
                         f"({min_points}) at least 1 and hfield_quantile ({quantile}) in [0, 1]")
    points = np.asarray(points, np.float64)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) == 0:
        return None
    floor = float(np.percentile(points[:, 2], 1.0)) if floor_z is None else float(floor_z)
    points = points[points[:, 2] <= floor + max_height]
    if len(points) == 0:
        return None
    low, high = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    width = high - low
    # Smallest spacing >= cell whose grid fits max_cells: the count (w/c + 1)(h/c + 1) falls
    # as c grows; the closed-form start (area / max_cells) is refined by a few grow steps.
    spacing = max(float(cell), math.sqrt(float(width[0] * width[1]) / max_cells))
    while (math.ceil(width[0] / spacing) + 1) * (math.ceil(width[1] / spacing) + 1) > max_cells:
        spacing *= 1.05
    ncol, nrow = (max(2, math.ceil(w / spacing) + 1) for w in width)
    # Centre the grid on the bounding box so the margin is equal on both sides.
    origin = low - 0.5 * (np.array([ncol - 1, nrow - 1]) * spacing - width)
    column = np.clip(np.rint((points[:, 0] - origin[0]) / spacing).astype(np.int64), 0, ncol - 1)
    row = np.clip(np.rint((points[:, 1] - origin[1]) / spacing).astype(np.int64), 0, nrow - 1)
    # Per-vertex quantile without a loop: sort by (vertex, height); each vertex's points are
    # then one run of the sorted order, and its quantile sits at a fixed rank inside the run.
    vertex = row * ncol + column
    height = np.maximum(points[:, 2] - floor, 0.0)
    order = np.lexsort((height, vertex))
    vertex, height = vertex[order], height[order]
    starts = np.flatnonzero(np.r_[True, vertex[1:] != vertex[:-1]])
    counts = np.diff(np.r_[starts, len(vertex)])
    dense = counts >= min_points
    picked = starts[dense] + np.floor(quantile * (counts[dense] - 1)).astype(np.int64)
    heights = np.zeros(nrow * ncol)
    heights[vertex[picked]] = height[picked]
    return HeightField(heights.reshape(nrow, ncol), origin, spacing, floor)


def model_file(mesh_names: list[str], index: int) -> str:
    """The STL file of model ``index`` beside scene.xml: model.stl for a run's one model."""
    return MODEL_FILE if len(mesh_names) == 1 else f"model_{mesh_names[index]}.stl"


_WRITER_LOCK = threading.Lock()  # the XML precision is a process-wide setting of libmujoco


def _xml_precision_switch():
    """libmujoco's (get, set) of the XML writer's number precision, or None where it is missing."""
    import mujoco

    for path in sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))
                       + glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "*mujoco*.dylib"))
                       + glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "mujoco.dll"))):
        try:
            library = ctypes.CDLL(path)
            return library._mjPRIVATE__get_xml_precision, library._mjPRIVATE__set_xml_precision
        except (OSError, AttributeError):
            continue
    return None


class _exact_numbers:
    """Within the block, MjSpec.to_xml writes every double so that it reads back bit-identical.

    Precision 0 is MuJoCo's "shortest round-trip text"; a MuJoCo without it gets 17
    significant digits, which round-trip too. A MuJoCo without the switch at all is refused:
    6-digit poses are not the instances.json poses.
    """

    def __enter__(self):
        import mujoco

        _WRITER_LOCK.acquire()
        switch = _xml_precision_switch()
        if switch is None:
            _WRITER_LOCK.release()
            raise RuntimeError(f"export_sim: mujoco {mujoco.__version__} has no XML precision switch, so "
                               "scene.xml would round poses to 6 digits; install mujoco>=3.2,<5 (pyproject.toml)")
        self._get, self._set = switch
        self._previous = self._get()
        for precision in (0, 17):
            self._set(precision)
            probe = mujoco.MjSpec()
            probe.worldbody.add_body(name="probe", pos=[1 / 3, 0, 0])
            if f'pos="{1 / 3!r} 0 0"' in probe.to_xml():
                return self
        return self  # 17 digits: always round-trips

    def __exit__(self, *exc):
        self._set(self._previous)
        _WRITER_LOCK.release()
        return False


def link_file(model_name: str, link: str) -> str:
    """The STL file of a URDF model's link beside scene.xml."""
    from .common import file_safe

    return f"link_{file_safe(model_name)}_{file_safe(link)}.stl"


def scene_spec(names: list[str], transforms: np.ndarray, colors: np.ndarray, mesh_names: list[str],
               mesh_index: np.ndarray, heightfield: HeightField | None, floor_z: float | None,
               linked=None) -> mujoco.MjSpec:
    """The world (module docstring) as an uncompiled ``mujoco.MjSpec`` (arguments: :func:`scene_mjcf`)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "mrg_scene"
    spec.comment = (" mrg-pipeline registered scene: one fixed body per instance (pose = instances.json T), "
                    "the residual scan as a height field; metres, scan world frame, Z up ")
    spec.compiler.degree = False
    # Full-HD offscreen buffer: mujoco.Renderer refuses images larger than it (default 640x480).
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 1920, 1080
    spec.visual.headlight.ambient, spec.visual.headlight.diffuse = [0.4] * 3, [0.6] * 3

    # inertia="shell": CAD exports are often not watertight, and MuJoCo's default volume
    # inertia rejects such meshes; the bodies are static, so the inertia itself is unused.
    for index, mesh_name in enumerate(mesh_names):
        spec.add_mesh(name=mesh_name, file=model_file(mesh_names, index),
                      inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    link_mesh = {}
    if linked is not None and len(linked.rows):
        robot = mesh_names[linked.model]
        for link, (_, faces) in zip(linked.kinematics.link_names, linked.link_meshes):
            if len(faces):
                link_mesh[link] = f"{robot}/{link}"
                spec.add_mesh(name=link_mesh[link], file=link_file(robot, link),
                              inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    spec.add_texture(name="floor_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=512, height=512,
                     rgb1=[0.82, 0.84, 0.86], rgb2=[0.72, 0.74, 0.76])
    material = spec.add_material(name="floor_grid", texrepeat=[0.5, 0.5], texuniform=True)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_grid"
    if heightfield is not None:
        nrow, ncol = heightfield.heights.shape
        top = float(heightfield.heights.max())
        scale = top if top > 0 else 1.0  # an all-flat field: any positive elevation scale
        # MuJoCo rescales the elevation to [0, 1]; giving it normalised with size[2] = top
        # makes that rescaling a no-op. userdata is in the model's row order (row 0 = lowest
        # y, as HeightField); MuJoCo flips it to MJCF's image order when it writes the XML.
        half = 0.5 * heightfield.cell * np.array([ncol - 1, nrow - 1])
        spec.add_hfield(name=RESIDUAL_NAME, nrow=nrow, ncol=ncol, size=[half[0], half[1], scale, HFIELD_BASE],
                        userdata=np.round(heightfield.heights / scale, 5).ravel().tolist())

    world = spec.worldbody
    world.add_light(name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, 0, 10], dir=[0.3, 0.2, -1],
                    diffuse=[0.5] * 3)
    if floor_z is not None:
        center = heightfield.center if heightfield is not None else np.zeros(2)
        # A millimetre below the floor level: the height field's flat parts lie exactly at
        # floor_z, and two coplanar surfaces flicker in a viewer (z-fighting).
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], material="floor_grid",
                       pos=[center[0], center[1], floor_z - FLOOR_OFFSET])
    if heightfield is not None:
        center = heightfield.center
        world.add_geom(name=RESIDUAL_NAME, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=RESIDUAL_NAME,
                       rgba=[0.55, 0.55, 0.55, 1], pos=[center[0], center[1], heightfield.floor_z])
    row_of = linked.row_of() if linked is not None else {}
    for index, (name, transform, color, mesh) in enumerate(zip(names, transforms, colors,
                                                               np.asarray(mesh_index, np.int64))):
        qx, qy, qz, qw = rotation_to_quaternion(transform[:3, :3])
        body = world.add_body(name=name, pos=transform[:3, 3].tolist(), quat=[qw, qx, qy, qz])
        rgba = [*np.round(color, 3).tolist(), 1.0]
        if index in row_of:
            _add_robot(spec, body, name, linked, row_of[index], transform, link_mesh, rgba)
        else:
            body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_names[mesh], rgba=rgba)
    return spec


def _joint_type(kind: str):
    """MuJoCo's joint type of a URDF joint type; None for one without a degree of freedom (fixed)."""
    import mujoco

    return {"revolute": mujoco.mjtJoint.mjJNT_HINGE, "continuous": mujoco.mjtJoint.mjJNT_HINGE,
            "prismatic": mujoco.mjtJoint.mjJNT_SLIDE}.get(kind)


def _pose(frame: np.ndarray) -> dict:
    qx, qy, qz, qw = rotation_to_quaternion(frame[:3, :3])
    return {"pos": frame[:3, 3].tolist(), "quat": [qw, qx, qy, qz]}


def _add_robot(spec: mujoco.MjSpec, body, name: str, linked, k: int, transform: np.ndarray,
               link_mesh: dict[str, str], rgba: list[float]) -> None:
    """Instance ``name``'s link tree below its body (module docstring); ``k`` its row of ``linked``."""
    import mujoco

    kinematics = linked.kinematics
    links = kinematics.link_names
    local = linked.local_transforms(k, transform)
    parent = linked.link_parent()
    bodies = {}
    for root in np.flatnonzero(parent < 0):  # the root link is the instance body
        bodies[root] = body
        _add_link_geom(body, name, links[root], link_mesh, rgba, local[root])
    _placeholder_inertial(body)
    for j in range(len(kinematics.joint_names)):  # tree order: the parent's body exists
        child = int(kinematics.joint_child[j])
        link_body = bodies[int(kinematics.joint_parent[j])].add_body(name=f"{name}/{links[child]}",
                                                                     **_pose(local[child]))
        bodies[child] = link_body
        kind = kinematics.joint_types[j]
        joint_type = _joint_type(kind)
        if joint_type is not None:
            low, high = kinematics.joint_limits[j]
            limited = kind != "continuous" and bool(np.isfinite(low) and np.isfinite(high))
            link_body.add_joint(name=f"{name}/{kinematics.joint_names[j]}", type=joint_type,
                                axis=kinematics.joint_axes[j].tolist(), ref=float(linked.joint_values[k, j]),
                                limited=(mujoco.mjtLimited.mjLIMITED_TRUE if limited
                                         else mujoco.mjtLimited.mjLIMITED_FALSE),
                                range=[float(low), float(high)] if limited else [0.0, 0.0])
            leader = int(kinematics.joint_mimic[j])
            if leader >= 0:
                # the offsets from qpos0 (both refs, the fitted values) follow the multiplier
                spec.add_equality(name=f"{name}/{kinematics.joint_names[j]}/mimic", type=mujoco.mjtEq.mjEQ_JOINT,
                                  objtype=mujoco.mjtObj.mjOBJ_JOINT, name1=f"{name}/{kinematics.joint_names[j]}",
                                  name2=f"{name}/{kinematics.joint_names[leader]}",
                                  data=[0.0, float(kinematics.mimic_multiplier[j])] + [0.0] * (mujoco.mjNEQDATA - 2))
        _add_link_geom(link_body, name, links[child], link_mesh, rgba, np.eye(4))
        _placeholder_inertial(link_body)


def _add_link_geom(body, name: str, link: str, link_mesh: dict[str, str], rgba: list[float], offset) -> None:
    import mujoco

    if link in link_mesh:
        extra = {} if np.allclose(offset, np.eye(4), atol=1e-12) else _pose(offset)
        body.add_geom(name=f"{name}/{link}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=link_mesh[link], rgba=rgba,
                      **extra)


def _placeholder_inertial(body) -> None:
    body.explicitinertial = True
    body.mass = LINK_MASS
    body.inertia = [LINK_INERTIA] * 3


def scene_mjcf(names: list[str], transforms: np.ndarray, colors: np.ndarray, mesh_names: list[str],
               mesh_index: np.ndarray, heightfield: HeightField | None, floor_z: float | None,
               mesh_files: dict[str, bytes], linked=None) -> bytes:
    """The MJCF document (module docstring) as UTF-8 bytes, compiled by MuJoCo before it is written.

    names: J body names; transforms: (J, 4, 4) world poses; colors: (J, 3) RGB in [0, 1];
    mesh_names: the mesh assets' names, one per model (files: :func:`model_file`);
    mesh_index: (J,) int index into mesh_names of each instance's model;
    heightfield: the residual scan, or None for none; floor_z: world z of an infinite floor
    plane, or None for no floor; mesh_files: the STL bytes of each :func:`model_file`, which
    the compiler reads from memory (with ``linked``, each link's :func:`link_file` too);
    linked: the instances exported as their kinematic tree (``plugins.export.common.LinkedInstances``)
    or None.
    """
    spec = scene_spec(names, transforms, colors, mesh_names, mesh_index, heightfield, floor_z, linked)
    spec.assets = dict(mesh_files)
    try:
        compiled = spec.compile()
        if compiled.nq:
            spec.add_key(name=FITTED_KEY, qpos=compiled.qpos0.tolist())
            spec.compile()
    except ValueError as error:
        raise ValueError(f"export_sim: MuJoCo refuses scene.xml: {error}") from error
    with _exact_numbers():
        xml = spec.to_xml()
    return b'<?xml version="1.0" encoding="utf-8"?>\n' + xml.encode("utf-8")
