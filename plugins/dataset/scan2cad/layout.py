"""PointCLM's Scan2CAD multi-instance benchmark files (github.com/phdymz/PointCLM), read as numpy.

The layout, as PointCLM's scripts write and read it (``make_dataset/make_scan2cad.py``,
``make_dataset/extract_feature.py``, ``make_dataset/make_correspondence.py``, ``data/scan2cad.py``):

``<root>/data{i:05d}.npz``, one file per pair ``i`` (a ScanNet scan and one ShapeNet CAD model
that Scan2CAD aligns to it at least twice), with arrays

* ``scan``  (N, 3) float: the scene, metres, Scan2CAD world frame. make_scan2cad.py removes the
  scan points inside each annotated instance's box and puts CAD surface samples there instead.
* ``shape`` (M, 3) float: the model, metres, CAD frame: 10 000 surface samples of
  ``model_normalized.obj``, scaled by the smallest annotated scale of the instances.
* ``trans`` (K, 4, 4) float: model-to-scene pose of each instance (``x_scan = R x_shape + t``;
  Scan2CAD's translation and rotation, without the scale, which ``shape`` already has).
* after extract_feature.py (its ``--save_root`` folder) also ``scan_ft`` / ``shape_ft``
  (32-d FCGF descriptors), and ``scan`` / ``shape`` are then the 2.5 cm voxel-downsampled points
  those descriptors belong to.

``correspondence_topk_score_5cm.npy`` (make_correspondence.py, written to its working directory):
(P, C, 2) integer array, row ``i`` = pair ``i``, each line ``[shape index, scan index]`` into the
*feature-extracted* file of that pair (C = 10 000, top-k by descriptor similarity; no scores).

Splits are index ranges (data/scan2cad.py): train ``[0, 1528)``, val ``[1528, 1746)``, test
``[1746, 2184)``. (The MRG paper reports 1523/326/326 of 2175 pairs; PointCLM's code is what
produces the files, so its ranges are the defaults here.)
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAIR_PATTERN = re.compile(r"data(\d+)\.npz$")
# PointCLM data/scan2cad.py: train_num, val_num, test_num.
SPLIT_SIZES = {"train": 1528, "val": 218, "test": 438}


class Scan2CadLayoutError(ValueError):
    """A file does not look like PointCLM's Scan2CAD layout."""


@dataclass
class Scan2CadPair:
    """One pair. scan (N, 3) float64 m; shape (M, 3) float64 m; trans (K, 4, 4) float64;
    correspondences (C, 2) int64 ``[shape index, scan index]`` or None."""

    scan: np.ndarray
    shape: np.ndarray
    trans: np.ndarray
    correspondences: np.ndarray | None = None


def pair_file(root: str | os.PathLike, index: int) -> Path:
    return Path(root) / f"data{index:05d}.npz"


def pair_index_from_name(path: str | os.PathLike) -> int:
    match = PAIR_PATTERN.search(Path(path).name)
    if not match:
        raise Scan2CadLayoutError(f"{path}: not a PointCLM pair file name (dataNNNNN.npz); set pair_index explicitly")
    return int(match.group(1))


def split_range(split: str, sizes: dict[str, int] | None = None) -> range:
    """Pair indices of a split: consecutive ranges train, val, test (PointCLM's order)."""
    sizes = dict(SPLIT_SIZES if sizes is None else sizes)
    if split not in sizes:
        raise Scan2CadLayoutError(f"split '{split}' is not one of {', '.join(sizes)}")
    start = 0
    for name in ("train", "val", "test"):
        if name == split:
            return range(start, start + int(sizes[name]))
        start += int(sizes[name])
    raise AssertionError(split)


def read_pair(path: str | os.PathLike) -> Scan2CadPair:
    """Read ``scan``, ``shape`` and ``trans`` of one pair file (other arrays are ignored)."""
    path = Path(path)
    if not path.is_file():
        raise Scan2CadLayoutError(f"Scan2CAD pair file {path} does not exist; check the folder (PointCLM's "
                                  "make_scan2cad.py --output or extract_feature.py --save_root)")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in ("scan", "shape", "trans") if k not in data.files]
            if missing:
                raise Scan2CadLayoutError(f"{path} lacks arrays {missing} (has {data.files}); it is not a "
                                          "PointCLM Scan2CAD pair file")
            scan, shape, trans = (np.asarray(data[k], dtype=np.float64) for k in ("scan", "shape", "trans"))
    except (OSError, ValueError) as error:
        if isinstance(error, Scan2CadLayoutError):
            raise
        raise Scan2CadLayoutError(f"{path}: not a readable .npz ({error})") from error
    if scan.ndim != 2 or scan.shape[1] != 3 or shape.ndim != 2 or shape.shape[1] != 3:
        raise Scan2CadLayoutError(f"{path}: scan {scan.shape} and shape {shape.shape} must be (N, 3)")
    trans = trans.reshape(-1, 4, 4) if trans.size else np.zeros((0, 4, 4))
    return Scan2CadPair(scan, shape, trans)


def instance_count(path: str | os.PathLike) -> int:
    """K of a pair file, reading only ``trans`` (npz members load lazily)."""
    with np.load(path, allow_pickle=False) as data:
        return int(np.asarray(data["trans"]).reshape(-1, 16).shape[0])


def read_correspondences(path: str | os.PathLike, index: int, allow_pickle: bool = False) -> np.ndarray:
    """Row ``index`` of a PointCLM correspondence file as (C, 2) int64 ``[shape, scan]`` indices.

    Memory-mapped, so only that row is read from a file of hundreds of MB.
    """
    path = Path(path)
    try:
        table = np.load(path, mmap_mode=None if allow_pickle else "r", allow_pickle=allow_pickle)
    except ValueError as error:
        if "pickle" in str(error) or "Python objects" in str(error):
            raise Scan2CadLayoutError(
                f"{path} is a pickled object array (pairs with unequal correspondence counts); loading it "
                "runs code from the file: set input.allow_pickle=true only if you trust it") from error
        raise Scan2CadLayoutError(f"{path}: not a readable .npy ({error})") from error
    if not 0 <= index < len(table):
        raise Scan2CadLayoutError(f"{path} has {len(table)} pairs; pair index {index} is out of range")
    row = np.asarray(table[index])
    if row.ndim != 2 or row.shape[1] != 2:
        raise Scan2CadLayoutError(f"{path}: row {index} has shape {row.shape}, expected (C, 2) [shape, scan] indices")
    return row.astype(np.int64)
