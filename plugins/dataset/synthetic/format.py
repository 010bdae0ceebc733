"""The on-disk format of a generated dataset (documented in ``plugins/dataset/FORMAT.md``).

    <root>/index.json                      every generated scene (written last, atomically)
    <root>/<split>/<scene_id>.mcap         one scene: ports scene, model, ground_truth, stations

Scene files are written with the engine's own codecs (``mrg_pipeline.codecs``) through
``mrg_pipeline.cache.write_atomic``, so a reader only ever sees complete files and any MCAP
tool (Foxglove) opens them.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
from typing import Any, Iterator

from mrg_pipeline.artefacts import GroundTruth, PointCloud, TriangleMesh
from mrg_pipeline.cache import write_atomic, write_bytes_atomic
from mrg_pipeline.codecs import CorruptEntryError, has_footer, read_artefacts, write_artefacts

# Bump when the layout or the meaning of a port changes; it enters the dataset key.
FORMAT_NAME = "mrg-dataset"
FORMAT_VERSION = 1
INDEX_NAME = "index.json"
SPLITS = ("train", "val", "test")

# Ports of a scene file, and their types (what read_scene_file checks).
SCENE_PORTS = {"scene": PointCloud, "model": TriangleMesh, "ground_truth": GroundTruth, "stations": PointCloud}


class DatasetFormatError(ValueError):
    """A dataset folder or scene file does not follow FORMAT.md."""


def scene_id(split: str, index: int) -> str:
    """``test_00003``: unique across splits, sorts in generation order."""
    return f"{split}_{index:05d}"


def scene_path(root: str | os.PathLike, split: str, scene: str) -> Path:
    return Path(root) / split / f"{scene}.mcap"


def write_scene_file(path: str | os.PathLike, artefacts: dict, metadata: dict[str, Any]) -> None:
    """Write one scene's artefacts (the SCENE_PORTS) atomically."""
    missing = set(SCENE_PORTS) - set(artefacts)
    if missing:
        raise DatasetFormatError(f"scene file {path}: missing ports {sorted(missing)}")
    write_atomic(path, lambda stream: write_artefacts(stream, artefacts, metadata))


def read_scene_file(path: str | os.PathLike, ports: tuple[str, ...] | None = None) -> dict:
    """Read a scene file (all SCENE_PORTS, or only ``ports``), typed.

    Raises DatasetFormatError naming the file when it is missing, truncated or fails its CRCs.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"scene file {path} does not exist; check the dataset root, split and "
                                 "scene id (the root's index.json lists every scene)")
    wanted = {port: SCENE_PORTS[port] for port in (ports or tuple(SCENE_PORTS))}
    try:
        return read_artefacts(path, wanted)
    except CorruptEntryError as error:
        # A ValueError, so the runner reports it as a stage error naming the node, not a traceback.
        raise DatasetFormatError(f"{error}; delete {path} and generate the dataset again (only missing scenes "
                                 "are regenerated)") from error


def scene_file_complete(path: str | os.PathLike) -> bool:
    return has_footer(path)


def read_index(root: str | os.PathLike) -> dict:
    """The parsed ``index.json`` of a dataset root."""
    path = Path(root) / INDEX_NAME
    if not path.is_file():
        raise DatasetFormatError(f"{path} does not exist: '{root}' is not a generated dataset root "
                                 "(or its generation did not finish; run it again to resume)")
    index = json.loads(path.read_text())
    if index.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path}: format {index.get('format')!r} is not {FORMAT_NAME!r}")
    if int(index.get("format_version", -1)) > FORMAT_VERSION:
        raise DatasetFormatError(f"{path}: format version {index['format_version']} is newer than this code "
                                 f"reads ({FORMAT_VERSION}); update mrg-pipeline")
    return index


def write_index(root: str | os.PathLike, index: dict) -> None:
    write_bytes_atomic(Path(root) / INDEX_NAME, (json.dumps(index, indent=1, sort_keys=False) + "\n").encode())


@contextlib.contextmanager
def root_lock(root: str | os.PathLike) -> Iterator[None]:
    """Exclusive advisory lock on a dataset root: two generators of one root take turns on the
    index (their scene files are identical and written atomically, so those need no lock)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "a+b") as handle:
        with contextlib.suppress(OSError):  # no flock (some NFS): atomic renames still keep files valid
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
