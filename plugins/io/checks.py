"""Checks of a scan against the model searched for in it, made once at load so that no later stage
computes on data that cannot give an answer: non-finite rows, a scan in the wrong units, and a
scan too sparse to show the model."""

from __future__ import annotations

import logging

import numpy as np

from .readers import InputError, RawCloud

log = logging.getLogger(__name__)

# The model must span at least this many point spacings (its bounding-box diagonal over the scan's
# spacing). A robot's thinnest structural parts are about a sixteenth of its size (a UR10's
# forearm is ~0.09 m across, its diagonal 1.44 m), and a part coarser than the spacing between
# points is no longer sampled as a surface: it is a stray point or nothing. Below this the
# matcher and the filter's overlap see scattered points that any placement "overlaps".
MIN_MODEL_SPANS = 16
# The spacing is measured on this many scan points, drawn with a fixed seed: the median of a few
# thousand distances is stable to about a percent, and the cost does not grow with the scan.
SPACING_SAMPLES = 4000
SPACING_SEED = 0
# Neighbours looked at to find a sample's nearest *distinct* point: LAS files repeat points
# (multiple returns, merged flight lines), and a zero distance says nothing about the spacing.
DISTINCT_NEIGHBOURS = 8
# a millimetre file read as metres is this many times too large
UNIT_FACTOR_MM = 1000.0


def drop_non_finite(cloud: RawCloud, path: str) -> RawCloud:
    """``cloud`` without the rows whose coordinates are NaN or +-Inf (colours and normals with them).

    Scanners and converters write such rows for missed returns; they are dropped here, once, with a
    warning that counts them, so every later stage sees finite data. The file itself is not touched.
    Raises :class:`InputError` naming ``path`` when no row is finite.
    """
    finite = np.isfinite(cloud.points).all(axis=1)
    if finite.all():
        return cloud
    if not finite.any():
        raise InputError(f"scene file '{path}' has no finite coordinates (all NaN or Inf)")
    log.warning("scene file '%s': dropped %d of %d points with NaN or Inf coordinates (the file is unchanged)",
                path, int((~finite).sum()), len(finite))
    return RawCloud(cloud.points[finite],
                    None if cloud.colors is None else cloud.colors[finite],
                    None if cloud.normals is None else cloud.normals[finite])


def point_spacing(points: np.ndarray, samples: int = SPACING_SAMPLES, seed: int = SPACING_SEED) -> float:
    """The scan's point spacing: the median distance from ``samples`` random points (fixed seed) to
    their nearest distinct neighbour in the whole scan. points (N, 3) finite float64, metres.

    NaN when no sampled point has a distinct neighbour (all points identical).
    """
    from scipy.spatial import cKDTree

    if len(points) < 2:
        return float("nan")
    # an unbalanced tree builds several times faster on millions of points and queries as well
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    rng = np.random.default_rng(seed)
    probes = points[rng.choice(len(points), size=min(samples, len(points)), replace=False)]
    distances, _ = tree.query(probes, k=min(len(points), DISTINCT_NEIGHBOURS + 1))
    distances = distances.reshape(len(probes), -1)
    nearest = np.where(distances > 0, distances, np.inf).min(axis=1)
    nearest = nearest[np.isfinite(nearest)]
    return float(np.median(nearest)) if len(nearest) else float("nan")


def check_sampling(scene_points: np.ndarray, model_size: float, scene_path: str, model_path: str,
                   units: str, model_units: str | None = None) -> float:
    """Refuse a scan whose point spacing is too coarse for a model ``model_size`` metres across.

    scene_points (N, 3) finite float64, metres. When the scan read in millimetres would be a
    plausible cell (at least the model's size across, fine enough for it), the message says
    ``input.units=mm``: a millimetre file read as metres is a thousand times too large and too
    sparse. ``model_units`` is the model's own unit when it was given apart from ``units`` (None:
    the model is read in ``units`` too, so the fix must keep it in metres). Returns the spacing
    (metres) of a scan that passes.
    """
    spacing = point_spacing(scene_points)
    need = model_size / MIN_MODEL_SPANS
    scene_size = float(np.linalg.norm(np.ptp(scene_points, axis=0)))
    log.info("scene file '%s': %d points, %s across, point spacing %s (model '%s' %s across needs at most %s)",
             scene_path, len(scene_points), _metres(scene_size), _metres(spacing), model_path,
             _metres(model_size), _metres(need))
    if not spacing > need:  # NaN (all points identical) is reported by the extent check
        return spacing
    coarse = (f"point spacing {_metres(spacing)} is too coarse for model '{model_path}' ({_metres(model_size)} "
              f"across), which needs a spacing of at most {_metres(need)} (it must span {MIN_MODEL_SPANS} spacings, "
              f"here {model_size / spacing:.2g})")
    where = f"scene file '{scene_path}' ({len(scene_points)} points, {_metres(scene_size)} across in units '{units}')"
    mm = UNIT_FACTOR_MM
    # input.units is the model's unit too unless input.model_units says otherwise
    fix = "input.units=mm" if model_units else "input.units=mm input.model_units=m"
    if units == "m" and spacing / mm <= need and scene_size / mm >= model_size:
        raise InputError(f"{where}: {coarse}; read as millimetres it is a {_metres(scene_size / mm)} cell at "
                         f"{_metres(spacing / mm)} spacing: if the file is in millimetres, set {fix}")
    raise InputError(f"{where}: {coarse}; no instance can be found in it: give a denser scan (or check "
                     "input.units and input.model_units)")


def _metres(value: float) -> str:
    if not np.isfinite(value):
        return "undefined"
    if value >= 100:
        return f"{value:.0f} m"
    return f"{value:.2f} m" if value >= 0.1 else f"{value:.3f} m"
