"""A finished run in the browser: an interactive 3D page served by viser.

    python -m mrg_pipeline.view RUN_DIR [--port 8080] [--host 127.0.0.1] [--no-browser]
    python -m mrg_pipeline.view --sweep runs/multirun/<date>/<time>

The page shows the scan coloured by height, the residual scan (the points no instance
explains), each instance's model at its pose in its colour with its name, and, each behind a
toggle, the pose hypotheses before the filter, the correspondences, and the misses and false
positives when the ground truth is known; a table lists the instances. With ``--sweep`` a
dropdown picks the job and the sweep's table is shown beside it.

Everything comes from what the run left behind; nothing is recomputed:

* the run dir: ``instances.json`` (names, poses, models, scores), ``scene.glb`` (the models),
  ``scene.xml`` (the instance colours of the pictures), ``residual.ply``, ``metrics.json``;
* the cache, through :class:`mrg_pipeline.api.Run`, chosen by artefact type, not by stage:
  the ``PointCloud`` most nodes take as their ``scene`` input (the scan), every
  ``InstanceHypotheses`` and ``Correspondences`` output (drawn against the ``model`` and
  ``scene`` clouds of the node that made them), ``GroundTruth`` and ``Metrics`` (its one-to-one
  matching says which predictions are false positives and which ground-truth instances were
  missed).

Why viser: it is pip-installable with its web client built into the wheel (no node, no CDN,
nothing fetched at run time), takes numpy arrays for point clouds, meshes, batched axes and
line segments, and its GUI (checkboxes, dropdowns, markdown tables) is plain Python; rerun's
viewer is a separate WASM/native binary with its own recording format, more than a static
scene needs.

Coordinates: georeferenced scans sit far from the origin and the browser draws in float32, so
everything is shown relative to the scan origin rounded to the metre (the page's ``origin``
line gives it).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
import webbrowser
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import Run, Sweep
from .artefacts import Correspondences, GroundTruth, InstanceHypotheses, Metrics, PointCloud
from .codecs import CorruptEntryError, read_metadata

# Scan points sent to the browser (random subsample): a million stays fluid in WebGL.
MAX_SCAN_POINTS = 1_000_000
# Correspondence lines drawn per set (random subsample): beyond a few thousand they are a blur.
MAX_LINES = 3000
# Neutral colours: grey for a model without a known colour, red for misses and false positives
# (the pictures' error colour).
DEFAULT_COLOR = (0.6, 0.6, 0.6)
ERROR_COLOR = (0.839, 0.153, 0.157)
POINT_SIZE_M = 0.008
HYPOTHESIS_AXES_M = 0.25


@dataclass
class Instance:
    """One registered instance as instances.json lists it; ``transform`` (4, 4) float64 world pose."""

    name: str
    model: str
    transform: np.ndarray
    score: float
    rmse: float | None
    color: tuple[float, float, float]
    false_positive: bool = False


@dataclass
class Lines:
    """A correspondence set drawn as segments: ``segments`` (C, 2, 3) float64 world, model point
    (shifted beside the scan) to scan point; ``scores`` (C,) float32 matching confidence."""

    label: str
    segments: np.ndarray
    scores: np.ndarray
    total: int


@dataclass
class RunView:
    """What the page of one run shows (module docstring), every array in world coordinates.

    scan:        (N, 3) float64 scan points (subsampled), or None when the cache lost them.
    residual:    (R, 3) float64 residual scan points, or None.
    meshes:      model name -> (vertices (V, 3) float64 model frame, faces (F, 3) int64).
    hypotheses:  node label -> (H, 4, 4) float64 hypothesis poses.
    misses:      (model name, (4, 4) pose, ground-truth row) of each missed instance.
    """

    run_dir: Path
    origin: np.ndarray
    instances: list[Instance]
    meshes: dict[str, tuple[np.ndarray, np.ndarray]]
    scan: np.ndarray | None = None
    residual: np.ndarray | None = None
    hypotheses: dict[str, np.ndarray] = field(default_factory=dict)
    lines: list[Lines] = field(default_factory=list)
    misses: list[tuple[str, np.ndarray, int]] = field(default_factory=list)
    ground_truth_known: bool = False
    metrics: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


# --- reading a run --------------------------------------------------------------------------

def _port_types(run: Run, notes: list[str]) -> dict[str, dict[str, str]]:
    """node -> {port: artefact type name}, from each cache entry's metadata (nothing decoded); an
    entry that is gone or unreadable has no ports, and a note says so."""
    types = {}
    for node in run.stages:
        path = run.entry(node)
        types[node] = {}
        if not path.is_file():
            notes.append(f"{node}: cache entry {path} is gone; its layers are not shown")
            continue
        try:
            types[node] = read_metadata(path).get("ports", {})
        except CorruptEntryError as error:
            notes.append(f"{node}: {error}; its layers are not shown")
    return types


def _node_inputs(config: dict, node: str, nodes) -> dict:
    """The ``inputs`` of a node from the run's config; a per-model copy (``estimator_ur5``) has
    its template's inputs with each reference to a copied node pointing at that model's copy."""
    entry = config.get(node)
    if isinstance(entry, dict) and "inputs" in entry:
        return entry.get("inputs") or {}
    for template, value in config.items():
        suffix = node[len(template):]
        if isinstance(value, dict) and "inputs" in value and suffix.startswith("_") and node.startswith(template):
            def rename(ref):
                source, _, port = str(ref).partition(".")
                return f"{source}{suffix}.{port}" if f"{source}{suffix}" in nodes else ref
            return {port: [rename(r) for r in ref] if isinstance(ref, list) else rename(ref)
                    for port, ref in (value.get("inputs") or {}).items()}
    return {}


def _load_ref(run: Run, ref: str):
    node, _, port = str(ref).partition(".")
    return run.load(node, port or None)


def _instance_colors(run_dir: Path) -> dict[str, tuple[float, float, float]]:
    """Instance name -> RGB, from scene.xml's geoms (the colours of every export and picture)."""
    path = run_dir / "scene.xml"
    if not path.is_file():
        return {}
    colors = {}
    for geom in ET.parse(path).getroot().iter("geom"):
        name, rgba = geom.get("name"), geom.get("rgba")
        if name and rgba and geom.get("type") == "mesh":
            colors[name] = tuple(float(v) for v in rgba.split()[:3])
    return colors


def _meshes(run_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Model name -> (vertices, faces) in the model frame, from scene.glb (one geometry per model)."""
    import trimesh

    path = run_dir / "scene.glb"
    if not path.is_file():
        return {}
    scene = trimesh.load(path, force="scene")
    return {name: (np.asarray(geometry.vertices, np.float64), np.asarray(geometry.faces, np.int64))
            for name, geometry in scene.geometry.items() if isinstance(geometry, trimesh.Trimesh)}


def _subsample(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    if len(points) <= limit:
        return points
    return points[np.sort(np.random.default_rng(seed).choice(len(points), size=limit, replace=False))]


def load_run(run_dir: str | Path, cache_dir: str | Path | None = None, max_scan_points: int = MAX_SCAN_POINTS,
             max_lines: int = MAX_LINES) -> RunView:
    """Everything the page of ``run_dir`` shows, read from the run dir and its cache (module docstring)."""
    run = Run(run_dir, cache_dir)
    run_dir = run.run_dir
    path = run_dir / "instances.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the run did not export its instances (export node)")
    document = json.loads(path.read_text())
    colors = _instance_colors(run_dir)
    instances = [Instance(item["name"], item.get("model", ""), np.asarray(item["T"], np.float64),
                          float(item.get("score", float("nan"))), item.get("rmse"),
                          colors.get(item["name"], DEFAULT_COLOR)) for item in document["instances"]]
    view = RunView(run_dir, np.zeros(3), instances, _meshes(run_dir))
    config_path = run_dir / ".hydra" / "config.yaml"
    config = {}
    if config_path.is_file():
        import yaml
        config = yaml.safe_load(config_path.read_text()) or {}
    types = _port_types(run, view.notes)
    inputs = {node: _node_inputs(config, node, types) for node in types}

    # The scan: the cloud most nodes take as their "scene" (the input scan, not a voxelised copy).
    scene_refs = Counter(ref for ports in inputs.values() for port, ref in ports.items()
                         if port == "scene" and isinstance(ref, str))
    for ref, _ in scene_refs.most_common():
        try:
            cloud = _load_ref(run, ref)
        except (KeyError, FileNotFoundError, CorruptEntryError) as error:
            view.notes.append(f"scan: {error}")
            continue
        if isinstance(cloud, PointCloud):
            view.origin = np.round(cloud.origin, 0)
            view.scan = _subsample(cloud.world_points(), max_scan_points)
            break
    if view.scan is None and instances:
        view.origin = np.round(instances[0].transform[:3, 3], 0)
    residual_path = run_dir / "residual.ply"
    if residual_path.is_file():
        import trimesh
        loaded = trimesh.load(residual_path)
        vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), np.float64)
        view.residual = _subsample(vertices, max_scan_points) if len(vertices) else None

    ground_truth, matched = None, None
    for node, ports in types.items():
        for port, kind in ports.items():
            label = node if len(ports) == 1 else f"{node}.{port}"
            try:
                if kind == InstanceHypotheses.__name__:
                    view.hypotheses[label] = run.load(node, port).transforms
                elif kind == Correspondences.__name__:
                    lines = _correspondence_lines(run, label, run.load(node, port), inputs[node], view.scan, max_lines)
                    if lines is None:
                        view.notes.append(f"{label}: its model/scene clouds are not known; not drawn")
                    else:
                        view.lines.append(lines)
                elif kind == GroundTruth.__name__:
                    truth = run.load(node, port)
                    if truth.known:
                        view.ground_truth_known = True
                        ground_truth = truth
                elif kind == Metrics.__name__:
                    metrics = run.load(node, port)
                    view.metrics = dict(metrics.scalars)
                    matched = metrics.matched_ground_truth
            except (KeyError, FileNotFoundError, CorruptEntryError) as error:
                view.notes.append(f"{label}: {error}; not shown")
    if ground_truth is not None and matched is not None:
        if len(matched) == len(instances):
            for instance, row in zip(instances, matched):
                instance.false_positive = bool(row < 0)
            only_model = instances[0].model if len({i.model for i in instances}) == 1 and instances else None
            models = ground_truth.model_names or [only_model or next(iter(view.meshes), "")] * len(ground_truth)
            for row in sorted(set(range(len(ground_truth))) - set(int(r) for r in matched if r >= 0)):
                view.misses.append((models[row], ground_truth.transforms[row], row))
        else:
            view.notes.append(f"metrics match {len(matched)} predictions, instances.json lists {len(instances)}; "
                              "misses and false positives not drawn")
    return view


def _correspondence_lines(run: Run, label: str, matches: Correspondences, inputs: dict, scan: np.ndarray | None,
                          max_lines: int) -> Lines | None:
    """The matches of a node as segments: its ``model`` cloud drawn 1 m beyond the scan's +x
    edge, a segment from each matched model point to its point of the ``scene`` cloud."""
    if "model" not in inputs or "scene" not in inputs:
        return None
    model, scene = _load_ref(run, inputs["model"]), _load_ref(run, inputs["scene"])
    if not (isinstance(model, PointCloud) and isinstance(scene, PointCloud)):
        return None
    keep = np.arange(len(matches))
    keep = keep[(matches.model_rows < len(model)) & (matches.scene_rows < len(scene))]
    if len(keep) > max_lines:
        keep = np.sort(np.random.default_rng(0).choice(keep, size=max_lines, replace=False))
    model_points = model.world_points()[matches.model_rows[keep]]
    scan_points = scene.world_points()[matches.scene_rows[keep]]
    reference = scan if scan is not None and len(scan) else scene.world_points()
    if len(reference) and len(model_points):
        low, high = reference.min(axis=0), reference.max(axis=0)
        all_model = model.world_points()
        shift = np.array([high[0] + 1.0 - all_model[:, 0].min(),
                          0.5 * (low[1] + high[1]) - 0.5 * (all_model[:, 1].min() + all_model[:, 1].max()),
                          low[2] - all_model[:, 2].min()])
        model_points = model_points + shift
    return Lines(label, np.stack([model_points, scan_points], axis=1), matches.score[keep], len(matches))


# --- the page --------------------------------------------------------------------------------

def _wxyz(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations as (..., 4) unit quaternions w, x, y, z (viser's order)."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(np.asarray(rotation).reshape(-1, 3, 3)).as_quat()
    return xyzw[:, [3, 0, 1, 2]]


def _height_colors(points: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 viridis colours by z between its 1st and 99th percentile."""
    from matplotlib import colormaps

    if not len(points):
        return np.zeros((0, 3), np.uint8)
    low, high = np.percentile(points[:, 2], [1, 99])
    heights = np.clip((points[:, 2] - low) / max(high - low, 1e-9), 0, 1)
    return (colormaps["viridis"](heights)[:, :3] * 255).astype(np.uint8)


def instance_table(view: RunView) -> str:
    """The instances as a markdown table (and the recall/precision line when ground truth is known)."""
    # Positions are in instances.csv; the panel is narrow.
    rows = ["| instance | model | score | rmse mm |" + (" truth |" if view.ground_truth_known else ""),
            "|---|---|---|---|" + ("---|" if view.ground_truth_known else "")]
    for instance in view.instances:
        rmse = f"{instance.rmse * 1000:.1f}" if instance.rmse is not None else "-"
        row = f"| {instance.name} | {instance.model} | {instance.score:.2f} | {rmse} |"
        if view.ground_truth_known:
            row += " false positive |" if instance.false_positive else " found |"
        rows.append(row)
    for model, transform, row in view.misses:
        rows.append(f"| ground truth {row + 1} | {model} | - | - | missed |")
    text = "\n".join(rows) if view.instances or view.misses else "No instance found."
    if view.metrics:
        keys = [k for k in ("recall_o2o", "precision_o2o", "f1_o2o") if k in view.metrics]
        text += "\n\n" + ", ".join(f"{k} {view.metrics[k]:.3f}" for k in keys)
    return text


def _error_box(scene, name: str, view: RunView, model: str, pose: np.ndarray, origin: np.ndarray):
    """A red wireframe box a little larger than the model's bounding box, at ``pose``."""
    vertices = view.meshes.get(model, (np.zeros((1, 3)), None))[0]
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    centre = pose[:3, :3] @ (0.5 * (low + high)) + pose[:3, 3] - origin
    return scene.add_box(name, color=ERROR_COLOR, dimensions=tuple(1.1 * (high - low) + 0.1), wireframe=True,
                         position=centre, wxyz=_wxyz(pose[:3, :3])[0], cast_shadow=False, receive_shadow=False)


def show_run(server, view: RunView) -> None:
    """Put one run on the page: scene nodes under ``/run`` and a GUI folder of toggles."""
    origin = view.origin
    scene = server.scene
    layers: dict[str, list] = {}

    def add(layer: str, handle) -> None:
        layers.setdefault(layer, []).append(handle)

    # The residual scan (what no instance explains) is shown first: the found robots then stand
    # in their own colours in the cell instead of under their own scan points.
    if view.residual is not None:
        add("residual scan (by height)", scene.add_point_cloud(
            "/run/residual", (view.residual - origin).astype(np.float32), _height_colors(view.residual),
            point_size=POINT_SIZE_M, precision="float32"))
    if view.scan is not None:
        add("whole scan (by height)", scene.add_point_cloud(
            "/run/scan", (view.scan - origin).astype(np.float32), _height_colors(view.scan),
            point_size=POINT_SIZE_M, precision="float32", visible=view.residual is None))
    for instance in view.instances:
        pose = instance.transform
        position, wxyz = pose[:3, 3] - origin, _wxyz(pose[:3, :3])[0]
        top = position + [0, 0, 0.2]
        if instance.model in view.meshes:
            vertices, faces = view.meshes[instance.model]
            add("instances", scene.add_mesh_simple(f"/run/instances/{instance.name}", vertices, faces,
                                                   color=instance.color, position=position, wxyz=wxyz,
                                                   cast_shadow=False, receive_shadow=False))
            world = vertices @ pose[:3, :3].T + position
            top = np.array([world[:, 0].mean(), world[:, 1].mean(), world[:, 2].max() + 0.15])
        add("labels", scene.add_label(f"/run/labels/{instance.name}", instance.name, position=top,
                                      anchor="bottom-center"))
        if instance.false_positive:
            add("misses / false positives", _error_box(scene, f"/run/errors/{instance.name}", view, instance.model,
                                                       pose, origin))
    for model, pose, row in view.misses:
        position, wxyz = pose[:3, 3] - origin, _wxyz(pose[:3, :3])[0]
        top = position + [0, 0, 0.2]
        if model in view.meshes:
            vertices, faces = view.meshes[model]
            add("misses / false positives", scene.add_mesh_simple(
                f"/run/errors/miss_{row + 1}", vertices, faces, color=ERROR_COLOR, opacity=0.45,
                position=position, wxyz=wxyz, cast_shadow=False, receive_shadow=False))
            top = np.array([*(vertices @ pose[:3, :3].T + position)[:, :2].mean(axis=0),
                            (vertices @ pose[:3, :3].T + position)[:, 2].max() + 0.15])
        add("misses / false positives", _error_box(scene, f"/run/errors/miss_{row + 1}_box", view, model, pose,
                                                   origin))
        add("misses / false positives", scene.add_label(f"/run/errors/miss_{row + 1}_label",
                                                        f"missed: ground truth {row + 1}", position=top,
                                                        anchor="bottom-center"))
    for label, transforms in view.hypotheses.items():
        if len(transforms):
            add(f"hypotheses: {label} ({len(transforms)})", scene.add_batched_axes(
                f"/run/hypotheses/{label}", _wxyz(transforms[:, :3, :3]), transforms[:, :3, 3] - origin,
                axes_length=HYPOTHESIS_AXES_M, axes_radius=0.01, visible=False))
    for lines in view.lines:
        if len(lines.segments):
            from matplotlib import colormaps
            colors = (colormaps["plasma"](np.clip(lines.scores, 0, 1))[:, :3] * 255).astype(np.uint8)
            add(f"correspondences: {lines.label} ({len(lines.segments)} of {lines.total})",
                scene.add_line_segments(f"/run/correspondences/{lines.label}",
                                        (lines.segments - origin).astype(np.float32),
                                        np.repeat(colors[:, None], 2, axis=1), thickness=1.5,
                                        thickness_units="screen", visible=False))

    gui = server.gui
    with gui.add_folder("Layers"):
        for layer, handles in layers.items():
            checkbox = gui.add_checkbox(layer, initial_value=handles[0].visible)

            @checkbox.on_update
            def _(event, handles=handles, checkbox=checkbox) -> None:
                for handle in handles:
                    handle.visible = checkbox.value
    with gui.add_folder("Instances"):
        gui.add_markdown(instance_table(view))
    lines = [f"run: `{view.run_dir}`", f"origin: {' '.join(f'{v:.0f}' for v in origin)} (shown at 0 0 0)"]
    gui.add_markdown("\n\n".join(lines + view.notes))
    # Look at the instances (the scan where there are none) from the south-west, from above.
    placed = np.array([i.transform[:3, 3] for i in view.instances] + [p[:3, 3] for _, p, _ in view.misses])
    if not len(placed):
        placed = view.scan if view.scan is not None and len(view.scan) else np.zeros((1, 3))
    placed = placed - origin
    centre = 0.5 * (placed.min(axis=0) + placed.max(axis=0))
    extent = 0.7 * float(np.ptp(placed, axis=0)[:2].max()) + 2.5
    server.initial_camera.look_at = tuple(float(v) for v in centre)
    server.initial_camera.position = tuple(float(v) for v in centre + np.array([-0.45, -0.75, 0.6]) * extent)


def _configure(server) -> None:
    """Z up, and no shadows: they cost the most of a frame without a GPU and show nothing here."""
    server.scene.set_up_direction("+z")
    server.scene.configure_default_lights(cast_shadow=False)


def serve(run_dir: str | Path | None = None, sweep_dir: str | Path | None = None, host: str = "127.0.0.1",
          port: int = 8080):
    """Start the page's server (viser) for a run or a sweep and return it; ``server.stop()`` ends it."""
    import viser

    if (run_dir is None) == (sweep_dir is None):
        raise ValueError("give a run dir or --sweep DIR, not both")
    # The websocket server logs every open and close at INFO from its own thread, also after the
    # caller has stopped it and closed its streams; warnings and errors still show.
    logging.getLogger("websockets").setLevel(logging.WARNING)
    server = viser.ViserServer(host=host, port=port, label="mrg-pipeline", verbose=False)
    _configure(server)
    if run_dir is not None:
        show_run(server, load_run(run_dir))
        return server
    try:
        show_sweep(server, sweep_dir)
    except Exception:
        server.stop()
        raise
    return server


def sweep_table(sweep: Sweep) -> str:
    """The sweep as a markdown table: job, status, each override that varies, the o2o metrics."""
    table = sweep.table()
    varying = [c for c in table.attrs.get("overrides", []) if table[c].map(repr).nunique() > 1 or len(table) == 1]
    columns = ["subdir", "status", *varying, *(c for c in ("recall_o2o", "precision_o2o", "f1_o2o") if c in table)]

    def cell(value) -> str:
        if isinstance(value, float):
            return "-" if value != value else f"{value:.4g}"  # NaN: a failed job's metrics
        return str(value)

    rows = ["| " + " | ".join("job" if c == "subdir" else c for c in columns) + " |",
            "|" + "---|" * len(columns)]
    rows += ["| " + " | ".join(cell(row[c]) for c in columns) + " |" for _, row in table.iterrows()]
    return "\n".join(rows)


class SweepPage:
    """A sweep on the page: a dropdown of its finished jobs, the sweep table, the picked job's run."""

    def __init__(self, server, sweep_dir: str | Path) -> None:
        self.server, self.sweep = server, Sweep(sweep_dir)
        self.runs = {run.run_dir.name: run for run in self.sweep.runs()}
        if not self.runs:
            raise FileNotFoundError(f"sweep '{sweep_dir}' has no finished job (no manifest.json in its job dirs)")
        self.table = sweep_table(self.sweep)
        self.current: str | None = None
        self._lock = threading.Lock()
        self.pick(next(iter(self.runs)))

    def pick(self, job: str) -> None:
        """Show job ``job`` (its dir name): the page is rebuilt around it."""
        if job not in self.runs:
            raise KeyError(f"sweep has no finished job '{job}'; jobs: {', '.join(self.runs)}")
        with self._lock:
            view = load_run(self.runs[job].run_dir, self.runs[job].cache_dir)
            server = self.server
            server.scene.reset()
            server.gui.reset()
            _configure(server)
            chooser = server.gui.add_dropdown("job", tuple(self.runs), initial_value=job)
            chooser.on_update(lambda event: self.pick(chooser.value))
            with server.gui.add_folder("Sweep"):
                server.gui.add_markdown(self.table)
            show_run(server, view)
            self.current = job


def show_sweep(server, sweep_dir: str | Path) -> SweepPage:
    """Put a sweep on the page (:class:`SweepPage`), its first finished job shown."""
    return SweepPage(server, sweep_dir)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mrg_pipeline.view", description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", nargs="?", type=Path, help="a finished run dir (with manifest.json)")
    parser.add_argument("--sweep", type=Path, metavar="DIR", help="a multirun dir: pick its jobs from a dropdown")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: the whole network)")
    parser.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    parser.add_argument("--no-browser", action="store_true", help="do not open a browser tab")
    args = parser.parse_args(argv)
    if (args.run_dir is None) == (args.sweep is None):
        parser.error("give RUN_DIR or --sweep DIR")
    try:
        server = serve(args.run_dir, args.sweep, args.host, args.port)
    except (OSError, ValueError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    url = f"http://{'localhost' if args.host in ('0.0.0.0', '127.0.0.1') else args.host}:{server.get_port()}"
    print(f"serving {args.run_dir or args.sweep} at {url} (Ctrl-C stops)")
    if not args.no_browser:
        webbrowser.open(url)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
