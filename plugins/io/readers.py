"""Readers for scans and CAD models. Each raises :class:`InputError` naming the file on failure.

Coordinates are read in float64 (georeferenced scans reach 1e6 m, beyond
float32's millimetre precision) and handed to the caller as float64.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
            mesh = read_model(path)
            cloud = RawCloud(mesh.vertices)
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
    """x y z [...] per line (XYZ, PTS with an optional count header, TXT); commas or spaces."""
    text = file.read_text(errors="strict")
    rows = [line.replace(",", " ").split() for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if rows and len(rows[0]) == 1 and file.suffix.lower() == ".pts":
        rows = rows[1:]  # PTS files start with the point count
    if not rows:
        return RawCloud(np.zeros((0, 3)))
    width = min(len(r) for r in rows)
    if width < 3:
        raise InputError(f"scene file '{file}': each line needs at least x y z, found {width} column(s)")
    try:
        table = np.array([r[:width] for r in rows], dtype=np.float64)
    except ValueError as error:
        raise InputError(f"scene file '{file}' has a non-numeric value: {error}") from error
    colors = None
    if width >= 6 and file.suffix.lower() != ".xyz":
        rgb = table[:, -3:] if width == 7 else table[:, 3:6]
        if np.all((rgb >= 0) & (rgb <= 255)):
            colors = rgb.round().astype(np.uint8)
    return RawCloud(table[:, :3], colors)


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


def read_model(path: str) -> RawMesh:
    """A CAD model as a mesh, or as a point cloud (faces (0, 3)) for point formats."""
    file = _check_file(path, "model", tuple(sorted(set(MESH_FORMATS) | set(SCENE_FORMATS))))
    suffix = file.suffix.lower()
    if suffix not in MESH_FORMATS or (suffix == ".ply" and not _ply_has_faces(file)):
        cloud = read_scene(path)
        return RawMesh(cloud.points, np.zeros((0, 3), np.int64))
    import trimesh

    try:
        loaded = trimesh.load(str(file), force="mesh", process=False)
    except Exception as error:
        raise InputError(f"model file '{path}' could not be read as {suffix}: {error}") from error
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if len(vertices) == 0:
        raise InputError(f"model file '{path}' contains no vertices (is it truncated or not a {suffix} file?)")
    return RawMesh(vertices, faces)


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

