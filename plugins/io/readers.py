"""Readers for scans and CAD models. Each raises :class:`InputError` naming the file on failure.

Coordinates are read in float64 (georeferenced scans reach 1e6 m, beyond
float32's millimetre precision) and handed to the caller as float64.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SCENE_FORMATS = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".txt", ".las", ".laz", ".e57")
MESH_FORMATS = (".stl", ".obj", ".ply", ".glb", ".gltf", ".off")
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}


class InputError(ValueError):
    """A user file cannot be used; the message names the file and says what to do."""


@dataclass
class RawCloud:
    """points (N, 3) float64 metres-as-stored; colors (N, 3) uint8 or None; normals (N, 3) float64 or None."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None


@dataclass
class RawMesh:
    """vertices (V, 3) float64; faces (F, 3) int64, (0, 3) for a point-cloud model."""

    vertices: np.ndarray
    faces: np.ndarray


def _check_file(path: str, what: str, formats: tuple[str, ...]) -> Path:
    file = Path(path)
    if not file.is_file():
        raise InputError(f"{what} file '{path}' does not exist (paths are relative to the directory you run from)")
    if file.stat().st_size == 0:
        raise InputError(f"{what} file '{path}' is empty")
    if file.suffix.lower() not in formats:
        raise InputError(f"{what} file '{path}': unsupported format '{file.suffix}'; use one of {', '.join(formats)}")
    return file


def read_scene(path: str) -> RawCloud:
    file = _check_file(path, "scene", SCENE_FORMATS)
    suffix = file.suffix.lower()
    try:
        if suffix in (".las", ".laz"):
            cloud = _read_las(file)
        elif suffix == ".e57":
            cloud = _read_e57(file)
        elif suffix == ".ply" and _ply_has_faces(file):
            # a meshed scan: only its vertices are points, so its faces need no checking
            cloud = RawCloud(_load_mesh(file, path, "scene").vertices)
        else:
            cloud = _read_open3d_cloud(file)
    except InputError:
        raise
    except Exception as error:  # readers raise anything from struct errors to RuntimeError
        raise InputError(f"scene file '{path}' could not be read as {suffix}: {error}") from error
    if len(cloud.points) == 0:
        raise InputError(f"scene file '{path}' contains no points (is it truncated or not a {suffix} file?)")
    return cloud


def _read_open3d_cloud(file: Path) -> RawCloud:
    import open3d as o3d

    if file.suffix.lower() in (".txt", ".xyz", ".pts"):
        return _read_ascii_cloud(file)
    if file.suffix.lower() == ".ply":
        shortfall = _ply_shortfall(file)
        if shortfall:
            raise InputError(f"scene file '{file}' {shortfall}: it is truncated; export it again")
    cloud = o3d.io.read_point_cloud(str(file), remove_nan_points=False, remove_infinite_points=False)
    points = np.asarray(cloud.points, dtype=np.float64)
    declared = _declared_point_count(file)
    if declared is not None and declared != len(points):
        raise InputError(f"scene file '{file}' declares {declared} points but holds {len(points)}: "
                         "it is truncated or corrupt; export it again")
    colors = (np.asarray(cloud.colors) * 255).round().astype(np.uint8) if cloud.has_colors() else None
    normals = np.asarray(cloud.normals, dtype=np.float64) if cloud.has_normals() else None
    return RawCloud(points, colors, normals)


def _read_ascii_cloud(file: Path) -> RawCloud:
    """x y z [...] per line (XYZ, PTS with point-count lines, TXT); commas or spaces.

    Extra columns are attributes: "x y z r g b", "x y z nx ny nz", both in either order, or the
    PTS "x y z intensity r g b"; anything else past x y z is ignored.
    """
    text = file.read_text(errors="strict")
    numbers, rows = [], []
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith(("#", "//")):  # "//X,Y,Z,R,G,B" is CloudCompare's header
            continue
        row = stripped.replace(",", " ").split()
        # a PTS file is sections, each after a line with its point count
        if len(row) == 1 and file.suffix.lower() == ".pts" and row[0].isdigit():
            continue
        numbers.append(number)
        rows.append(row)
    if not rows:
        return RawCloud(np.zeros((0, 3)))
    widths = np.array([len(r) for r in rows])
    if widths.min() < 3:
        bad = int(np.argmax(widths < 3))
        raise InputError(f"scene file '{file}' line {numbers[bad]}: each line needs at least x y z, found "
                         f"{widths[bad]} value(s); the line is cut short or the file is not a point list")
    width = int(widths[0])
    if (widths != width).any():
        # Mixed widths are a cut or merged line (or two files joined): reading on would shift
        # colours or normals onto the wrong points, or lose points, without anyone noticing.
        bad = int(np.argmax(widths != width))
        raise InputError(f"scene file '{file}' line {numbers[bad]} has {widths[bad]} values where line "
                         f"{numbers[0]} has {width}: every line must have the same columns; the file is "
                         "truncated or corrupt there: repair or remove that line, or export the scan again")
    try:
        table = np.array(rows, dtype=np.float64)
    except ValueError as error:
        bad = next((i for i, row in enumerate(rows) if not _all_numbers(row)), 0)
        raise InputError(f"scene file '{file}' line {numbers[bad]} has a non-numeric value ({error}); "
                         "remove header lines or comment them out with '#'") from error
    colors, normals = None, None
    if width == 7:
        colors = _as_colors(table[:, 4:7])  # PTS: x y z intensity r g b
    else:
        for start in (3, 6):
            if width >= start + 3:
                triple = table[:, start:start + 3]
                if normals is None and _are_normals(triple):
                    normals = triple
                elif colors is None:
                    colors = _as_colors(triple)
    return RawCloud(table[:, :3], colors, normals)


def _all_numbers(row: list[str]) -> bool:
    try:
        [float(value) for value in row]
    except ValueError:
        return False
    return True


def _are_normals(triple: np.ndarray) -> bool:
    """Unit vectors on every row (to the precision of a six-decimal export)."""
    return bool(np.isfinite(triple).all() and np.allclose(np.linalg.norm(triple, axis=1), 1.0, atol=1e-3))


def _as_colors(triple: np.ndarray) -> np.ndarray | None:
    """(N, 3) uint8 from integer 0-255 or fractional 0-1 columns; None when they are no colours."""
    if not np.isfinite(triple).all() or triple.min() < 0:
        return None
    if triple.max() <= 1.0 and not np.all(triple == np.round(triple)):
        return np.round(triple * 255).astype(np.uint8)  # 0-1 floats, as open3d writes them
    if triple.max() <= 255:
        return np.round(triple).astype(np.uint8)
    return None


def _read_las(file: Path) -> RawCloud:
    import laspy

    data = laspy.read(str(file))
    points = np.stack([np.asarray(data.x, np.float64), np.asarray(data.y, np.float64), np.asarray(data.z, np.float64)], 1)
    colors = None
    if {"red", "green", "blue"} <= set(data.point_format.dimension_names):
        rgb = np.stack([np.asarray(data.red), np.asarray(data.green), np.asarray(data.blue)], 1).astype(np.float64)
        scale = 257.0 if rgb.max(initial=0) > 255 else 1.0  # LAS stores 16-bit colour
        colors = np.clip(rgb / scale, 0, 255).round().astype(np.uint8)
    return RawCloud(points, colors)


def _read_e57(file: Path) -> RawCloud:
    import pye57

    reader = pye57.E57(str(file))
    clouds, colors = [], []
    for index in range(reader.scan_count):
        # transform=True applies each station's registration pose: one merged survey cloud
        scan = reader.read_scan(index, ignore_missing_fields=True, colors=True, transform=True)
        clouds.append(np.stack([scan["cartesianX"], scan["cartesianY"], scan["cartesianZ"]], 1).astype(np.float64))
        if "colorRed" in scan:
            colors.append(np.stack([scan["colorRed"], scan["colorGreen"], scan["colorBlue"]], 1).astype(np.uint8))
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    return RawCloud(points, np.concatenate(colors) if len(colors) == len(clouds) and colors else None)


def _ply_elements(file: Path) -> dict[str, int]:
    """Element counts declared in a PLY header ({"vertex": N, "face": F, ...})."""
    with open(file, "rb") as stream:
        header = stream.read(65536)
    if not header.startswith(b"ply"):
        raise InputError(f"file '{file}' has a .ply extension but is not a PLY file")
    end = header.find(b"end_header")
    if end < 0:
        raise InputError(f"PLY file '{file}' has no end_header line: it is truncated or not a PLY file")
    counts = {}
    for line in header[:end].splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"element":
            counts[parts[1].decode(errors="replace")] = int(parts[2])
    return counts


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _ply_shortfall(file: Path) -> str | None:
    """Why a PLY file's body is shorter than its header promises, or None if it is long enough.

    Open3D returns zero-filled points for a truncated PLY with only a warning, so check the
    size ourselves: binary bodies by their minimum byte count (list entries counted as at
    least their length byte), ASCII bodies by their line count.
    """
    with open(file, "rb") as stream:
        header = stream.read(65536)
    end = header.find(b"end_header")
    body_start = header.find(b"\n", end) + 1
    lines = header[:end].decode(errors="replace").splitlines()
    binary = any(line.startswith("format binary") for line in lines)
    minimum, rows, current = 0, 0, None
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"] and len(parts) == 3:
            current = int(parts[2])
            rows += current
        elif parts[:1] == ["property"] and current is not None:
            size_of = parts[2] if parts[1] == "list" else parts[1]
            minimum += current * _PLY_SIZES.get(size_of, 4)
    body = file.stat().st_size - body_start
    if binary and body < minimum:
        return f"holds {body} bytes of data where its header needs at least {minimum}"
    if not binary:
        with open(file, "rb") as stream:
            stream.seek(body_start)
            found = sum(1 for line in stream if line.strip())
        if found < rows:
            return f"holds {found} data lines where its header declares {rows}"
    return None


def _ply_has_faces(file: Path) -> bool:
    return _ply_elements(file).get("face", 0) > 0


def _declared_point_count(file: Path) -> int | None:
    """The point count a PLY or PCD header promises, to catch truncated files that readers
    silently return in part."""
    suffix = file.suffix.lower()
    if suffix == ".ply":
        return _ply_elements(file).get("vertex")
    if suffix == ".pcd":
        with open(file, "rb") as stream:
            for line in stream.read(65536).splitlines():
                if line.startswith(b"POINTS"):
                    return int(line.split()[1])
                if line.startswith(b"DATA"):
                    break
    return None


def read_model(path: str, urdf=None) -> RawMesh:
    """A CAD model as a mesh, or as a point cloud (faces (0, 3)) for point formats.

    Degenerate faces (repeated vertices, zero area) and duplicated faces (the same three corner
    positions, either winding) are dropped with a warning: they add nothing to the surface, and a
    duplicate would count its area twice when the surface is sampled. Non-manifold edges (three or
    more faces on one edge) are kept: CAD exports have them legitimately (fins, touching parts)
    and the surface sampling needs no manifold. Out-of-range face indices and a mesh whose faces
    are all degenerate raise :class:`InputError`.
    """
    if str(path).lower().endswith(".urdf"):
        # A kinematic tree (plugins/io/urdf.py): the rigid model is the tree at its nominal configuration.
        from .urdf import read_urdf_mesh

        return RawMesh(*read_urdf_mesh(path, getattr(urdf, "package_paths", ()), getattr(urdf, "joints", None)))
    file = _check_file(path, "model", tuple(sorted(set(MESH_FORMATS) | set(SCENE_FORMATS))))
    suffix = file.suffix.lower()
    if suffix not in MESH_FORMATS or (suffix == ".ply" and not _ply_has_faces(file)):
        cloud = read_scene(path)
        return RawMesh(cloud.points, np.zeros((0, 3), np.int64))
    mesh = _load_mesh(file, path, "model")
    return RawMesh(mesh.vertices, clean_faces(mesh.vertices, mesh.faces, path))


def _load_mesh(file: Path, path: str, what: str) -> RawMesh:
    import trimesh

    suffix = file.suffix.lower()
    try:
        loaded = trimesh.load(str(file), force="mesh", process=False)
    except Exception as error:
        raise InputError(f"{what} file '{path}' could not be read as {suffix}: {error}") from error
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(vertices) == 0:
        raise InputError(f"{what} file '{path}' contains no triangles (is it truncated, not a {suffix} file, or "
                         "a point cloud? point-cloud models are read from .ply, .pcd, .xyz, .txt or .pts)")
    return RawMesh(vertices, faces)


# Twice a face's area below this fraction of its longest edge squared: collinear corners, to the
# rounding of float64 coordinates (a real sliver of 1e-4 m on a 1 m edge is 1e-4, far above).
DEGENERATE_AREA_RATIO = 1e-10


def clean_faces(vertices: np.ndarray, faces: np.ndarray, path: str) -> np.ndarray:
    """``faces`` without degenerate and duplicated faces, in their file order (see :func:`read_model`).

    vertices (V, 3) float64, faces (F, 3) int. Raises InputError naming ``path`` for indices outside
    [0, V) and for a mesh with faces of which none has an area.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return faces
    if not np.isfinite(vertices).all():
        # said here, before the faces touching them would all read as degenerate
        raise InputError(f"model file '{path}' has NaN or Inf coordinates; repair the model")
    outside = (faces < 0) | (faces >= len(vertices))
    if outside.any():
        row = int(np.flatnonzero(outside.any(axis=1))[0])
        raise InputError(f"model file '{path}': face {row} refers to vertex {int(faces[row][outside[row]][0])} but "
                         f"the file holds {len(vertices)} vertices (0-based): it is corrupt; export it again")
    # Compare corners by position, not index: STL (and process=False) keeps one vertex per corner,
    # so a duplicated STL triangle has new indices, and two indices can name the same point.
    _, position = np.unique(vertices, axis=0, return_inverse=True)
    corners = position.reshape(-1)[faces]
    repeated = (corners[:, 0] == corners[:, 1]) | (corners[:, 1] == corners[:, 2]) | (corners[:, 0] == corners[:, 2])
    triangles = vertices[faces]
    edges = triangles[:, [1, 2, 0]] - triangles
    twice_area = np.linalg.norm(np.cross(edges[:, 0], edges[:, 1]), axis=1)
    longest = np.max(np.einsum("fij,fij->fi", edges, edges), axis=1)
    # not (area > ...) so NaN areas count as degenerate too
    degenerate = repeated | ~(twice_area > DEGENERATE_AREA_RATIO * longest)
    if degenerate.all():
        raise InputError(
            f"model file '{path}': all {len(faces)} faces are degenerate (repeated vertices or zero area), so the "
            "model has no surface to match; repair the mesh (or export it again), or give the model as a point "
            "cloud (.ply without faces, .pcd, .xyz)")
    _, first = np.unique(np.sort(corners, axis=1)[~degenerate], axis=0, return_index=True)
    keep = np.flatnonzero(~degenerate)[np.sort(first)]
    dropped_degenerate, dropped_duplicate = int(degenerate.sum()), int((~degenerate).sum() - len(keep))
    if dropped_degenerate or dropped_duplicate:
        log.warning("model file '%s': dropped %d degenerate and %d duplicated faces of %d", path,
                    dropped_degenerate, dropped_duplicate, len(faces))
    return faces[keep]


def read_pose_models(path: str) -> list[str] | None:
    """The ``model`` name of every instance of an instances.json-style file, or None when not every
    instance names one (a single-model ground truth). Call after :func:`read_poses` validated the file."""
    instances = json.loads(Path(path).read_text())["instances"]
    names = [instance.get("model") if isinstance(instance, dict) else None for instance in instances]
    if not instances or any(not isinstance(name, str) or not name for name in names):
        return None
    return names


def read_poses(path: str) -> np.ndarray:
    """Ground-truth poses from a JSON file in the instances.json schema -> (G, 4, 4) float64."""
    file = Path(path)
    if not file.is_file():
        raise InputError(f"ground-truth file '{path}' does not exist")
    try:
        document = json.loads(file.read_text())
        transforms = np.array([instance["T"] for instance in document["instances"]], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as error:
        raise InputError(f"ground-truth file '{path}' is not in the instances.json schema "
                         f"({{\"instances\": [{{\"T\": 4x4}}, ...]}}): {error}") from error
    if len(transforms) == 0:
        return np.zeros((0, 4, 4))
    if transforms.shape[1:] != (4, 4):
        raise InputError(f"ground-truth file '{path}': every T must be 4x4, got {transforms.shape[1:]}")
    return transforms


def model_name_from_path(path: str) -> str:
    stem = Path(path).stem
    cleaned = "".join(c if c.isalnum() or c in "-_" else "_" for c in stem)
    return cleaned or "model"

