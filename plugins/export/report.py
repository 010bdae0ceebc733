"""Stage ``report``: pictures and a Markdown report of one run, for people.

Files of the bundle:

``top.png``          top view of the scan (grey) with each instance's model in its colour and
                     name; misses and false positives marked in red when ground truth is known
                     (see ``plugins.export.render``).
``perspective.png``  the same from above a corner of the scene.
``report.md``        summary line, the pictures, inputs, the instance table (pose, score,
                     and with ground truth: RE, TE, matched ground truth, hit / FP), the missed
                     ground-truth instances, the metrics. Per-stage timings and cache hits are
                     only known once the run is over: the CLI appends them with
                     :func:`append_manifest_section`.

Misses and false positives come from the evaluate stage's one-to-one assignment
(``Metrics.matched_ground_truth``): a prediction assigned -1 is a false positive, a
ground-truth instance no prediction is assigned to is a miss. Without ground truth (or with
metrics that do not describe these registrations) nothing is marked and the report says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mrg_pipeline.artefacts import FileBundle, GroundTruth, Metrics, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.geometry import rotation_to_euler_xyz_deg
from mrg_pipeline.registry import stage, run_file_finaliser

from .common import ERROR_COLOR, PlacedInstances, check_transforms, gather_instances, instance_colors, sample_surface
from .render import FALSE_POSITIVE, INSTANCE, MISS, Drawing, Marked, perspective_png, top_view_png


@dataclass
class ReportConfig:
    # Scan points drawn (random subsample): 200 000 show a cell's structure; more add no visible
    # detail at about 1300 px across (render.py splats them into the picture's pixels).
    max_scan_points: int = 200_000
    # Surface samples drawn per instance: enough for a robot to read as solid at 1 px each.
    model_points: int = 6_000
    # Picture resolution: 120 dpi makes the top view about 1300 px wide.
    dpi: int = 120
    # Perspective camera: azimuth from +x towards +y and elevation above the floor, degrees.
    azimuth_deg: float = -60.0
    elevation_deg: float = 35.0
    # Seed of the subsample and surface samples (pictures are reproducible).
    seed: int = 0


@stage(
    "report",
    version="1",
    inputs={"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
            "ground_truth": GroundTruth, "metrics": Metrics},
    outputs={"files": FileBundle},
    config=ReportConfig,
    optional_inputs=("ground_truth", "metrics"),
    fan_in=("registrations", "model"),
)
def report(config: ReportConfig, registrations: list[Registrations], scene: PointCloud, model: list[TriangleMesh],
           ground_truth: GroundTruth | None = None, metrics: Metrics | None = None) -> dict:
    """Draw top.png and perspective.png and write report.md for J registrations in an N-point scan.

    registrations / model: per model of the run, aligned. ground_truth (G poses) and metrics
    (the evaluate stage's, for these J registrations) are optional; with both, misses and
    false positives are marked. Returns ``{"files": FileBundle}``.
    """
    if config.max_scan_points < 0 or config.model_points < 1 or config.dpi < 10:
        raise ValueError(f"report: max_scan_points ({config.max_scan_points}) must be >= 0, model_points "
                         f"({config.model_points}) >= 1 and dpi ({config.dpi}) >= 10")
    placed_instances = gather_instances("report", registrations, model)
    registrations = placed_instances.registrations
    check_transforms("report", registrations.transforms)
    names = placed_instances.names
    colors = instance_colors(len(registrations))
    rng = np.random.default_rng(config.seed)
    model_names = [m.name or "model" for m in placed_instances.models]
    evaluation = _evaluation(registrations, ground_truth, metrics, model_names)

    keep = np.arange(len(scene))
    if len(scene) > config.max_scan_points:
        keep = np.sort(rng.choice(len(scene), size=config.max_scan_points, replace=False))
    scan = scene.points[keep].astype(np.float64) + scene.origin
    model_points = [sample_surface(m.vertices.astype(np.float64) + m.origin, m.faces, config.model_points, rng)
                    for m in placed_instances.models]

    def placed(model_index: int, transform: np.ndarray) -> np.ndarray:
        return model_points[model_index] @ transform[:3, :3].T + transform[:3, 3]

    instances = []
    for index, (name, transform, color) in enumerate(zip(names, registrations.transforms, colors)):
        false_positive = evaluation is not None and evaluation.matched[index] < 0
        instances.append(Marked(placed(placed_instances.model_index[index], transform),
                                f"{name} FP" if false_positive else name, tuple(color),
                                FALSE_POSITIVE if false_positive else INSTANCE))
    misses = []
    if evaluation is not None:
        gt_model = _ground_truth_models(ground_truth, model_names)
        misses = [Marked(placed(gt_model[g], ground_truth.transforms[g]), f"missed GT {g + 1}", ERROR_COLOR, MISS)
                  for g in evaluation.missed]
    title = _title(model_names, len(registrations), evaluation)
    drawing = Drawing(scan, instances, misses, scene.origin.copy(), title)
    files = {
        "top.png": top_view_png(drawing, config.dpi),
        "perspective.png": perspective_png(drawing, config.dpi, config.azimuth_deg, config.elevation_deg),
        "report.md": report_markdown(placed_instances, scene, ground_truth, metrics, evaluation,
                                     title).encode("utf-8"),
    }
    return {"files": FileBundle(files)}


@dataclass(frozen=True)
class _Evaluation:
    matched: np.ndarray  # (J,) int64 ground-truth index per prediction, -1 = false positive
    missed: list[int]  # ground-truth indices no prediction is matched to


def _evaluation(registrations: Registrations, ground_truth: GroundTruth | None,
                metrics: Metrics | None, model_names: list[str]) -> _Evaluation | None:
    """The one-to-one matching, when ground truth is known and the metrics describe these registrations."""
    if ground_truth is None or not ground_truth.known or metrics is None or not metrics.scalars:
        return None
    matched = metrics.matched_ground_truth
    if len(matched) != len(registrations) or (len(matched) and matched.max() >= len(ground_truth)):
        return None
    try:
        targets = ground_truth.target_rows(model_names)
    except ValueError:
        return None
    missed = sorted(set(targets.tolist()) - set(matched[matched >= 0].tolist()))
    return _Evaluation(matched.copy(), missed)


def _ground_truth_models(ground_truth: GroundTruth, model_names: list[str]) -> np.ndarray:
    """(G,) int64 index into model_names of each ground-truth instance's model (-1: not a run model)."""
    if ground_truth.model_names is None:
        return np.zeros(len(ground_truth), np.int64)
    return np.array([model_names.index(n) if n in model_names else -1 for n in ground_truth.model_names], np.int64)


def _title(model_names: list[str], count: int, evaluation: _Evaluation | None) -> str:
    title = f"{count} instance{'s' if count != 1 else ''} of {' and '.join(model_names)}"
    if evaluation is not None:
        false_positives = int((evaluation.matched < 0).sum())
        plural = "s" if false_positives != 1 else ""
        title += f": {len(evaluation.missed)} missed, {false_positives} false positive{plural}"
    return title


# --- report.md -------------------------------------------------------------------------------

def _number(value: float, digits: int = 3) -> str:
    """Fixed ``digits`` decimals, "–" for NaN / infinity (undefined, e.g. an error without ground truth)."""
    value = float(value)
    if not math.isfinite(value):
        return "–"
    return f"{round(value, digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.000"


# Metrics that count things: shown as integers.
_COUNTS = ("n_", "successes_", "recalled_")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _extent(points: np.ndarray) -> str:
    if len(points) == 0:
        return "empty"
    size = points.max(axis=0) - points.min(axis=0)
    return " × ".join(f"{v:.2f}" for v in size) + " m"


def report_markdown(placed: PlacedInstances, scene: PointCloud, ground_truth: GroundTruth | None,
                    metrics: Metrics | None, evaluation: _Evaluation | None, title: str) -> str:
    """report.md text (module docstring); the pictures are referenced as top.png / perspective.png."""
    registrations, names = placed.registrations, placed.names
    model_names = [m.name or "model" for m in placed.models]
    lines = [f"# Registration report: {', '.join(model_names)}", "", title + ".", ""]
    scalars = metrics.scalars if metrics is not None else {}
    if evaluation is not None:
        lines += [f"Against {len(ground_truth)} ground-truth instance(s), one-to-one at the evaluate stage's "
                  f"thresholds: recall {_number(scalars.get('recall_o2o', float('nan')))}, precision "
                  f"{_number(scalars.get('precision_o2o', float('nan')))}, F1 "
                  f"{_number(scalars.get('f1_o2o', float('nan')))}.", ""]
    lines += ["![Top view](top.png)", "", "![Perspective view](perspective.png)", ""]

    lines += ["## Inputs", ""]
    origin = ", ".join(f"{v:.3f}" for v in scene.origin)
    attributes = [label for label, value in (("normals", scene.normals), ("colours", scene.colors),
                                             ("labels", scene.labels)) if value is not None]
    if ground_truth is None or not ground_truth.known:
        truth = "unknown (no misses or false positives can be marked)"
    else:
        truth = f"{len(ground_truth)} instance(s)"
        if ground_truth.model_names is not None:
            counts = {n: ground_truth.model_names.count(n) for n in dict.fromkeys(ground_truth.model_names)}
            truth += " (" + ", ".join(f"{n}: {c}" for n, c in counts.items()) + ")"
        if evaluation is None:
            truth += "; no metrics for these registrations, so nothing is marked"
    lines += _table(["input", "value"], [
        ["scan", f"{len(scene):,} points, extent {_extent(scene.points)}, origin ({origin}) m"
                 + (f", with {', '.join(attributes)}" if attributes else "")],
        *(["model", f"{model.name or 'model'}: {len(model.vertices):,} vertices, {len(model.faces):,} faces, "
                    f"extent {_extent(model.vertices)}"] for model in placed.models),
        ["ground truth", truth],
    ]) + [""]

    lines += ["## Instances", ""]
    if len(registrations) == 0:
        lines += ["No instance was registered.", ""]
    else:
        header = ["name", "model", "x m", "y m", "z m", "roll °", "pitch °", "yaw °", "score", "overlap", "rmse mm",
                  "inliers"]
        if evaluation is not None:
            header += ["RE °", "TE cm", "GT", "result"]
        rows = []
        for index, name in enumerate(names):
            transform = registrations.transforms[index]
            row = [name, model_names[placed.model_index[index]], *(f"{v:.3f}" for v in transform[:3, 3]),
                   *(_number(v, 1) for v in rotation_to_euler_xyz_deg(transform[:3, :3])),
                   _number(registrations.scores[index]), _number(registrations.overlap[index]),
                   _number(registrations.rmse[index] * 1000, 1), str(int(registrations.inlier_counts[index]))]
            if evaluation is not None:
                matched = int(evaluation.matched[index])
                row += [_number(metrics.rotation_error_deg[index], 2),
                        _number(metrics.translation_error_m[index] * 100, 2),
                        str(matched + 1) if matched >= 0 else "–", "hit" if matched >= 0 else "**false positive**"]
            rows.append(row)
        lines += _table(header, rows)
        note = "Pose: T maps model to scan coordinates; angles are R = Rz(yaw) Ry(pitch) Rx(roll)."
        if evaluation is not None:
            note += " RE/TE are against the matched ground truth, or the nearest one (by TE) for a false positive."
        lines += ["", note, ""]

    if evaluation is not None and evaluation.missed:
        lines += ["## Missed ground truth", ""]
        rows = [[str(g + 1), *(f"{v:.3f}" for v in ground_truth.transforms[g][:3, 3]),
                 _number(rotation_to_euler_xyz_deg(ground_truth.transforms[g][:3, :3])[2], 1),
                 _number(ground_truth.visible_fraction[g], 2)] for g in evaluation.missed]
        lines += _table(["GT", "x m", "y m", "z m", "yaw °", "visible fraction"], rows) + [""]

    if scalars:
        lines += ["## Metrics", ""]
        lines += _table(["metric", "value"], [
            [f"`{key}`", str(int(value)) if key.startswith(_COUNTS) and math.isfinite(value) else _number(value, 4)]
            for key, value in scalars.items()])
        lines += [""]
    return "\n".join(lines)


# --- appended by the CLI after the run ------------------------------------------------------

STAGES_HEADING = "## Stages"
SETTINGS_HEADING = "## Settings"


@run_file_finaliser("report.md")
def append_manifest_section(report_md: str, manifest: dict, config: dict | None = None) -> str:
    """``report_md`` with a ``## Stages`` section (and ``## Settings`` when ``config`` is given) at the end.

    manifest: the run's ``manifest.json`` dict (``{"stages": [{"name", "stage", "key", "status",
    "seconds"}], "total_seconds", "cache_dir"}``). config: the resolved run config as plain
    containers (``OmegaConf.to_container(cfg, resolve=True)``); each manifest node's entry is
    listed with its fields (``stage`` and ``inputs`` aside). Sections already present from an
    earlier call are replaced, so calling it twice does not duplicate them. Pure: returns a
    new string.
    """
    text = _without_sections(report_md, (STAGES_HEADING, SETTINGS_HEADING)).rstrip("\n")
    stages = manifest.get("stages", [])
    cached = sum(entry.get("status") == "cached" for entry in stages)
    ran = sum(entry.get("status") == "ran" for entry in stages)
    rows = [[f"`{entry.get('name', '')}`", f"`{entry.get('stage', '')}`", str(entry.get("status", "")),
             f"{float(entry.get('seconds', 0.0)):.2f}", f"`{str(entry.get('key', ''))[:12]}`"] for entry in stages]
    lines = ["", "", STAGES_HEADING, ""]
    lines += _table(["node", "stage", "status", "seconds", "cache key"], rows) if rows else ["No stage ran."]
    total = manifest.get("total_seconds")
    summary = f"{len(stages)} stage(s): {ran} ran, {cached} from the cache"
    if total is not None:
        summary += f", {float(total):.2f} s in all"
    if manifest.get("cache_dir"):
        summary += f"; cache `{manifest['cache_dir']}`"
    lines += ["", summary + "."]
    if config is not None:
        lines += ["", SETTINGS_HEADING, ""]
        rows = []
        for entry in stages:
            node = config.get(entry.get("name"), {})
            if not isinstance(node, dict):
                continue
            fields = [f"{key}={_setting(value)}" for key, value in
                      _flatten({k: v for k, v in node.items() if k not in ("stage", "inputs")})]
            inputs = node.get("inputs") or {}
            wiring = ", ".join(f"{port} ← {source}" for port, source in inputs.items())
            rows.append([f"`{entry.get('name', '')}`", ", ".join(fields) or "(defaults)", wiring or "–"])
        lines += _table(["node", "settings", "inputs"], rows) if rows else ["No settings recorded."]
        lines += ["", "Settings are `key=value` as on the command line (`<node>.<key>=value` overrides one)."]
    return text + "\n".join(lines) + "\n"


def _flatten(mapping: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested config mappings as dotted keys (``demo.cell.fence_height_m``), the way they are overridden."""
    items: list[tuple[str, object]] = []
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            items += _flatten(value, f"{prefix}{key}.")
        else:
            items.append((f"{prefix}{key}", value))
    return items


def _setting(value) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    return text.replace("|", "\\|")  # a pipe would split the Markdown table cell


def _without_sections(text: str, headings: tuple[str, ...]) -> str:
    """``text`` without the level-2 sections whose heading line is one of ``headings``."""
    kept, skipping = [], False
    for line in text.split("\n"):
        if line.startswith("## "):
            skipping = line.strip() in headings
        if not skipping:
            kept.append(line)
    return "\n".join(kept)
