"""Reading URDFs, shared by the model readers (plugins/io) and the synthetic robots (plugins/synth):
where the installed robot data packages live, how a mesh URI becomes a file, xacro expansion, and a
loaded model's triangles. yourdfpy, trimesh and xacro are imported where they are used."""

from __future__ import annotations

import functools
import importlib.metadata
import importlib.util
import io
import os
import sys
import sysconfig
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

# A robot mesh above this many faces is decimated: ray casting and surface sampling costs grow with
# the triangle count, and scan points cannot resolve finer detail anyway.
MAX_FACES = 200_000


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
    """Directory that URDF paths of the installed robot data ``package`` are relative to.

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


def mesh_resolver(urdf: Path, roots: Sequence[Path], renamed_package: bool = False) -> Callable[[str], str]:
    """Map a mesh URI of the URDF at ``urdf`` to a file path (the file may not exist), as
    yourdfpy's ``filename_handler``.

    ``package://PKG/rest`` is ``rest`` under the first of ``roots`` that holds it, or under the
    parent of a root named PKG (a root may be PKG itself). ``file://`` and plain paths are taken
    as they are, relative ones from the URDF's folder. A package URI found under no root: with
    ``renamed_package``, ``rest`` without PKG under the folder above the URDF's own folder (the
    URDF's package, when a distribution renamed it: rtb-data ships ``kuka_kr16_support`` as
    ``kuka_kr16``) if it is there, else ``rest`` under the first root; without, the URI itself,
    for the caller to report.
    """
    roots = list(roots)
    base = urdf.parent

    def resolve(fname: str) -> str:  # yourdfpy passes the URI by this keyword
        if fname.startswith("file://"):
            fname = fname[len("file://"):]
        if fname.startswith("package://"):
            rest = fname[len("package://"):]
            package = rest.split("/", 1)[0]
            for root in roots:
                if (root / rest).exists():
                    return str(root / rest)
                if root.name == package and (root.parent / rest).exists():
                    return str(root.parent / rest)
            if not renamed_package:
                return fname
            own = urdf.parent.parent / rest.split("/", 1)[-1]
            if own.exists():
                return str(own)
            return str(roots[0] / rest) if roots else rest
        path = Path(fname)
        return str(path if path.is_absolute() else base / path)

    return resolve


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


def scene_triangles(scene, frame_of: Callable[[str], np.ndarray | None] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """The triangle meshes of a loaded URDF's trimesh scene as one mesh, each geometry node's in
    the frame ``frame_of(node)`` (a (4, 4) transform of its geometry; None leaves the node out),
    by default the scene's root frame.

    Empty geometries and non-triangle ones are left out; a mirroring transform reverses its
    faces, so normals stay outward. Returns vertices (V, 3) float64, faces (F, 3) int64, the
    nodes kept (in the scene's order) and (V,) int64 each vertex's index in that list.
    """
    import trimesh

    vertices, faces, nodes, offset = [], [], [], 0
    for node in scene.graph.nodes_geometry:
        frame = scene.graph[node][0] if frame_of is None else frame_of(node)
        geometry = scene.geometry.get(scene.graph[node][1])
        if frame is None or not isinstance(geometry, trimesh.Trimesh) or len(geometry.faces) == 0:
            continue
        v = np.asarray(geometry.vertices, np.float64) @ frame[:3, :3].T + frame[:3, 3]
        f = np.asarray(geometry.faces, np.int64)
        if np.linalg.det(frame[:3, :3]) < 0:  # mirrored geometry keeps outward normals
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f + offset)
        nodes.append(node)
        offset += len(v)
    if not nodes:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), [], np.zeros(0, np.int64)
    piece = np.repeat(np.arange(len(nodes)), [len(v) for v in vertices])
    return np.concatenate(vertices), np.concatenate(faces), nodes, piece
