"""The benchmark: the configured pipeline over every scene of a test split, scored per tier.

``python -m mrg_pipeline +experiment=benchmark`` (the CLI calls :func:`run_benchmark_cli` when the
config has a ``benchmark:`` section: the hook this package registers, plugins/benchmark/__init__.py)
composes the usual pipeline config
plus a top-level ``benchmark:`` section (:class:`BenchmarkConfig`, defaults in
``conf/experiment/benchmark.yaml``), then:

1. finds the scenes: with ``input=dataset_scene`` (what the experiment selects) it generates or
   reuses the synthetic split ``benchmark.split`` of ``benchmark.dataset`` (a
   ``plugins.dataset.synthetic.generate.DatasetConfig``) under ``<cache dir>/dataset/<key>/``;
   with ``input=scan2cad_pair`` it lists PointCLM's Scan2CAD pair files of that split in
   ``benchmark.scan2cad.root``;
2. runs the pipeline once per scene with the input node pointed at it, through the engine's
   runner and cache, requesting only the nodes that produce Metrics (exports are not written),
   so a second run or a sweep over a downstream parameter (``filter.theta``) reuses every
   upstream stage of every scene;
3. aggregates the per-scene Metrics per tier and overall with ``plugins.evaluate.metrics.aggregate``
   (MR/MP/MF, one-to-one and PointCLM counting, paper and strict thresholds), adds seconds per
   scene, prints a table and writes ``benchmark.json`` and ``benchmark.md`` into the run dir.

Seconds per scene are the compute time of the pipeline's stages (every node the metrics depend
on except the source node, which only reads the scene): a stage that comes from the cache counts
with the seconds it took when it ran, which the runner records in the entry's metadata, so a
cached re-run reports the method's time, not the cache's. With the cache off, or for an entry
without that record, the scene's time is null and ``seconds_unknown`` counts it.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, List

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from tqdm.auto import tqdm

from mrg_pipeline.artefacts import GroundTruth, InstanceHypotheses, Metrics, Registrations
from mrg_pipeline.cache import Cache, write_bytes_atomic
from mrg_pipeline.cli import command_line_overrides, resolve_cache_dir
from mrg_pipeline.dag import Pipeline, PipelineError, build_pipeline
from mrg_pipeline.registry import load_plugins
from mrg_pipeline.runner import RunResult, StageError, run_pipeline

log = logging.getLogger(__name__)

SYNTHETIC_STAGE = "load_dataset_scene"
SCAN2CAD_STAGE = "load_scan2cad_pair"


@dataclass
class Scan2CadBenchmarkConfig:
    root: str = ""                   # folder of PointCLM's dataNNNNN.npz files
    correspondences_file: str = ""   # optional correspondence_topk_score_5cm.npy
    # PointCLM's split sizes (data/scan2cad.py): consecutive index ranges train, val, test.
    train_size: int = 1528
    val_size: int = 218
    test_size: int = 438


@dataclass
class BenchmarkConfig:
    split: str = "test"
    max_scenes: int = 0               # 0: every scene of the split; else its first max_scenes (tier-stratified)
    tiers: List[str] = field(default_factory=list)  # empty: every tier
    input_node: str = "input"         # the pipeline's source node the scenes are fed to
    # On a stage error: false stops the benchmark; true scores that scene as "no predictions"
    # (every instance missed) and lists it under failed_scenes.
    continue_on_error: bool = False
    dataset: Any = None               # plugins.dataset.synthetic.generate.DatasetConfig fields (synthetic)
    scan2cad: Scan2CadBenchmarkConfig = field(default_factory=Scan2CadBenchmarkConfig)


@dataclass
class BenchmarkScene:
    scene_id: str
    tier: str
    fields: dict              # input-node config fields that select this scene
    info: dict = field(default_factory=dict)


def benchmark_config(value: Any) -> BenchmarkConfig:
    """Validate the ``benchmark:`` section; a wrong key or type fails here with its name."""
    base = OmegaConf.structured(BenchmarkConfig)
    try:
        merged = OmegaConf.merge(base, value if isinstance(value, DictConfig) else OmegaConf.create(value or {}))
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as error:
        known = ", ".join(f.name for f in dataclasses.fields(BenchmarkConfig))
        raise ValueError(f"benchmark: bad config: {str(error).splitlines()[0]} (its fields: {known})") from error


# --- scenes -----------------------------------------------------------------------------------

def synthetic_scenes(bench: BenchmarkConfig, cache_dir: Path, progress: bool) -> tuple[list[BenchmarkScene], dict]:
    """Generate (or reuse) the split and list its scenes."""
    from plugins.dataset.synthetic.format import read_index, scene_path
    from plugins.dataset.synthetic.generate import as_dataset_config, generate_dataset, scene_plan

    dataset = as_dataset_config(bench.dataset)
    # Only the evaluated split is materialised: a benchmark has no use for the training scenes.
    dataset = dataclasses.replace(dataset, splits=[bench.split], progress=progress and dataset.progress)
    root = generate_dataset(dataset, cache_dir=cache_dir)
    index = read_index(root)
    # The root may hold more scenes than this n_scenes plans (a larger run generated them into
    # the same keyed root): the split is the planned scenes only.
    planned = {plan.scene_id for plan in scene_plan(dataset)}
    scenes = []
    for record in index["scenes"]:
        if record["split"] != bench.split or record["scene_id"] not in planned or \
                (bench.tiers and record["tier"] not in bench.tiers):
            continue
        fields = {"root": str(root), "split": bench.split, "scene_id": record["scene_id"],
                  "scene_file": str(scene_path(root, bench.split, record["scene_id"]))}
        info = {k: record[k] for k in ("n_instances", "n_distractors", "n_stations", "n_points", "seed")}
        scenes.append(BenchmarkScene(record["scene_id"], record["tier"], fields, info))
    tier_order = list(dict.fromkeys(dataset.tier_cycle))
    return scenes, {"source": "synthetic", "root": str(root), "key": index["key"], "split": bench.split,
                    "tier_order": tier_order, "config": index["config"]}


def scan2cad_tier(n_instances: int) -> str:
    """Scan2CAD pairs have 2 to 5+ instances (the paper: 2-5, a few up to 12): tier by count."""
    return f"{n_instances} instances" if n_instances < 5 else "5+ instances"


def scan2cad_scenes(bench: BenchmarkConfig) -> tuple[list[BenchmarkScene], dict]:
    from plugins.dataset.scan2cad.layout import instance_count, pair_file, split_range

    config = bench.scan2cad
    if not config.root:
        raise ValueError("benchmark.scan2cad.root is empty; set it to the folder of PointCLM's dataNNNNN.npz files")
    root = Path(config.root).expanduser()
    if not root.is_dir():
        raise ValueError(f"benchmark.scan2cad.root={config.root} is not a folder")
    sizes = {"train": config.train_size, "val": config.val_size, "test": config.test_size}
    scenes = []
    for index in split_range(bench.split, sizes):
        path = pair_file(root, index)
        if not path.is_file():
            continue
        n_instances = instance_count(path)
        tier = scan2cad_tier(n_instances)
        if bench.tiers and tier not in bench.tiers:
            continue
        fields = {"pair_file": str(path), "correspondences_file": config.correspondences_file, "pair_index": index}
        scenes.append(BenchmarkScene(path.stem, tier, fields, {"n_instances": n_instances}))
    if not scenes:
        raise ValueError(f"benchmark: no pair files data{split_range(bench.split, sizes).start:05d}.npz .. of split "
                         f"'{bench.split}' in {root}; check benchmark.scan2cad.root and the split sizes")
    order = [scan2cad_tier(k) for k in (2, 3, 4, 5)]
    return scenes, {"source": "scan2cad", "root": str(root), "split": bench.split, "tier_order": order}


# --- timings ----------------------------------------------------------------------------------

def _method_seconds(pipeline: Pipeline, result: RunResult, targets: list[str]) -> tuple[float | None, int, int]:
    """Compute seconds of every non-source node the targets depend on; (seconds or None, ran, cached).

    A cached stage counts with the time it took when it ran (recorded in its cache entry), so a
    cached re-run reports the method's time, not the cache's.
    """
    needed, stack = set(), list(targets)
    while stack:
        name = stack.pop()
        if name not in needed:
            needed.add(name)
            stack.extend(pipeline.nodes[name].upstream())
    total, known, ran, cached = 0.0, True, 0, 0
    for name in needed:
        node, record = pipeline.nodes[name], result.records[name]
        if not node.spec.inputs:
            continue  # the source node only reads the scene
        ran += record.status == "ran"
        cached += record.status == "cached"
        if record.compute_seconds is None:
            known = False
        else:
            total += record.compute_seconds
    return (total if known else None), ran, cached


# --- one scene --------------------------------------------------------------------------------

def scene_config(cfg: DictConfig, node: str, scene: BenchmarkScene) -> DictConfig:
    """``cfg`` with its input node ``node`` pointed at ``scene`` (a deep copy; ``cfg`` is unchanged)."""
    scene_cfg = copy.deepcopy(cfg)  # DictConfig.copy() is shallow: it would share the input node
    for name, value in scene.fields.items():
        OmegaConf.update(scene_cfg, f"{node}.{name}", value, merge=False)
    return scene_cfg


def metrics_subgraph(cfg: DictConfig) -> tuple[dict[str, dict], list[str]]:
    """The nodes that produce Metrics and every node they depend on, resolved; and the Metrics nodes.

    Only these are resolved and built: exports, pictures and simulator files are not part of a
    benchmark, and a node the metrics do not need cannot break it (an interpolation such as
    ``export.model_path: ${input.model}`` that a dataset input node does not define).
    """
    raw = {name: value for name, value in OmegaConf.to_container(cfg, resolve=False).items()
           if isinstance(value, dict) and "stage" in value}
    registry = load_plugins()
    targets = []
    for name, entry in raw.items():
        stage_name = str(entry["stage"])
        if stage_name in registry and Metrics in registry.get(stage_name).outputs.values():
            targets.append(name)
    if not targets:
        raise PipelineError("benchmark: the pipeline has no node producing Metrics; keep the evaluate node "
                            "(evaluate=default)")
    needed, stack = set(), list(targets)
    while stack:
        name = stack.pop()
        if name in raw and name not in needed:
            needed.add(name)
            for source in (raw[name].get("inputs") or {}).values():
                for one in (source if isinstance(source, list) else [source]):  # fan-in ports list several
                    if one:
                        stack.append(str(one).partition(".")[0])
    entries = {name: OmegaConf.to_container(cfg[name], resolve=True) for name in raw if name in needed}
    return entries, targets


def _metrics_of(result: RunResult, name: str) -> Metrics:
    return next(v for v in result.outputs[name].values() if isinstance(v, Metrics))


def _score_as_empty(pipeline: Pipeline, cache: Cache, node: str, metrics_node: str) -> Metrics:
    """A failed scene counts as no predictions: its ground truth is read and every instance missed.

    The metrics node's models are read too when it is wired to them (several models, or ground
    truth that names its models, need them): one empty Registrations per model."""
    evaluate = pipeline.nodes[metrics_node]
    models_source = evaluate.wiring.get("model")
    sources = [] if models_source is None else (models_source if isinstance(models_source, list) else [models_source])
    requested = list(dict.fromkeys([node, *(source for source, _ in sources)]))
    outputs = run_pipeline(pipeline, cache, requested=requested, progress=False).outputs
    truth = next(v for v in outputs[node].values() if isinstance(v, GroundTruth))
    if not sources:
        return evaluate.spec.func(evaluate.config, registrations=Registrations.empty(), ground_truth=truth)["metrics"]
    models = [outputs[source][port] for source, port in sources]
    return evaluate.spec.func(evaluate.config, registrations=[Registrations.empty() for _ in models],
                              ground_truth=truth, model=models)["metrics"]


def _run_scene(cfg: DictConfig, bench: BenchmarkConfig, cache: Cache, scene: BenchmarkScene) -> dict:
    from plugins.evaluate.metrics import proposed_counts

    tick = time.perf_counter()
    entries, targets = metrics_subgraph(scene_config(cfg, bench.input_node, scene))
    pipeline = build_pipeline(entries)
    entry: dict[str, Any] = {"scene_id": scene.scene_id, "tier": scene.tier, **scene.info}
    proposing = _hypotheses_port(pipeline, bench.input_node)
    try:
        extra = ["estimator", bench.input_node] if proposing else []
        result = run_pipeline(pipeline, cache, requested=[*targets, *extra], progress=False)
        metrics = _metrics_of(result, targets[-1])
        if proposing and metrics.scalars:
            truth = next(v for v in result.outputs[bench.input_node].values() if isinstance(v, GroundTruth))
            metrics.scalars.update(proposed_counts(result.outputs["estimator"][proposing].transforms, truth,
                                                   pipeline.nodes[targets[-1]].config))
        seconds, ran, cached = _method_seconds(pipeline, result, targets)
        entry.update(status="ok", seconds=seconds, stages_ran=ran, stages_cached=cached)
    except (StageError, ValueError, OSError) as error:
        if not bench.continue_on_error:
            raise
        log.warning("scene %s failed (%s); scored as no predictions", scene.scene_id, error)
        metrics = _score_as_empty(pipeline, cache, bench.input_node, targets[-1])
        entry.update(status="failed", error=str(error), seconds=None)
    scene_file = scene.fields.get("scene_file")
    if scene_file and metrics.scalars:
        metrics.scalars.update(_visible_points_counts(scene_file, metrics))
    entry["wall_seconds"] = time.perf_counter() - tick
    entry["metrics"] = metrics
    return entry


def _hypotheses_port(pipeline: Pipeline, input_node: str) -> str | None:
    """The port of the pipeline's ``estimator`` node that holds its hypotheses (the benchmark
    scores what it proposes before the filter: recall_proposed), None without one."""
    estimator = pipeline.nodes.get("estimator")
    if estimator is None or input_node not in pipeline.nodes:
        return None
    return next((port for port, kind in estimator.spec.outputs.items() if kind is InstanceHypotheses), None)


VISIBLE_POINTS_VOXEL_M = 0.01  # the voxel at which a robot's visible points are counted


def visible_points(points: np.ndarray, labels: np.ndarray, n_instances: int,
                   voxel_m: float = VISIBLE_POINTS_VOXEL_M) -> np.ndarray:
    """(G,) int64: the occupied ``voxel_m`` voxels of each instance's scan points (labels j >= 0 =
    ground-truth row j), what a scan exported at that spacing would hold of it.

    points: (N, 3) float, world frame; labels: (N,) int.
    """
    labels = np.asarray(labels).reshape(-1)
    own = (labels >= 0) & (labels < n_instances)
    if not own.any():
        return np.zeros(n_instances, np.int64)
    cells = np.floor(np.asarray(points, np.float64)[own] / voxel_m).astype(np.int64)
    keys = np.unique(np.column_stack([labels[own].astype(np.int64), cells]), axis=0)
    return np.bincount(keys[:, 0], minlength=n_instances).astype(np.int64)


def _visible_points_counts(scene_file: str, metrics: Metrics) -> dict:
    """bucket_counts of the scene's instances by visible points at 1 cm (plugins.evaluate.metrics),
    recalled = hit by the one-to-one assignment at the paper thresholds."""
    from plugins.dataset.synthetic.format import read_scene_file
    from plugins.evaluate.metrics import VISIBLE_POINTS_EDGES, bucket_counts

    artefacts = read_scene_file(scene_file, ("scene", "ground_truth"))
    cloud, truth = artefacts["scene"], artefacts["ground_truth"]
    if cloud.labels is None:
        return {}
    counts = visible_points(cloud.world_points(), cloud.labels, len(truth))
    recalled = np.zeros(len(truth), dtype=bool)
    matched = metrics.matched_ground_truth
    recalled[matched[matched >= 0]] = True
    return bucket_counts(counts, recalled, VISIBLE_POINTS_EDGES, "visible_points")


# --- aggregation and reports ------------------------------------------------------------------

def summarise(entries: list[dict]) -> dict:
    """aggregate() of the scenes' Metrics plus seconds per scene (mean over scenes whose time is known)."""
    from plugins.evaluate.metrics import aggregate

    summary = aggregate([e["metrics"] for e in entries])
    known = [e["seconds"] for e in entries if e.get("seconds") is not None]
    summary["seconds_per_scene"] = float(np.mean(known)) if known else float("nan")
    summary["seconds_unknown"] = len(entries) - len(known)
    summary["n_failed"] = sum(e["status"] == "failed" for e in entries)
    return summary


def _strict(value: Any) -> Any:
    """Strict JSON: NaN and infinities become null, numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


COLUMNS = (
    ("MR", "MR_o2o"), ("MP", "MP_o2o"), ("MF", "MF_o2o"),
    ("MR", "MR_pointclm"), ("MP", "MP_pointclm"), ("MF", "MF_pointclm"),
    ("MR", "MR_o2o_strict"), ("MP", "MP_o2o_strict"), ("MF", "MF_o2o_strict"),
)


def markdown_table(rows: dict[str, dict]) -> str:
    """One row per tier (and 'all'): MR/MP/MF in % for one-to-one and PointCLM counting at the
    paper's thresholds, one-to-one at the strict ones; mean RE/TE of the hits; seconds per scene."""
    def pct(value):
        return "-" if value is None or not math.isfinite(value) else f"{100 * value:.1f}"

    def num(value, scale=1.0, digits=2):
        return "-" if value is None or not math.isfinite(value) else f"{scale * value:.{digits}f}"

    header = ("| tier | scenes | GT | pred | " + " | ".join(f"{label} {'o2o' if i < 3 else 'PointCLM' if i < 6 else 'strict'}"
                                                      for i, (label, _) in enumerate(COLUMNS))
              + " | RE deg | TE cm | s/scene |")
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for tier, row in rows.items():
        cells = [tier, str(int(row["n_scenes"])), str(int(row["n_gt"])), str(int(row["n_pred"]))]
        cells += [pct(row[key]) for _, key in COLUMNS]
        cells += [num(row["mean_re_deg"]), num(row["mean_te_m"], 100.0), num(row["seconds_per_scene"], digits=1)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pose_error_table(rows: dict[str, dict]) -> str:
    """One row per tier (and 'all'): median and p90 of RE and TE over the one-to-one hits, and
    their mean translation error in the robots' base frames (mm), a systematic offset."""
    def num(row, key, scale=1.0, digits=2):
        value = row.get(key)
        return "-" if value is None or not math.isfinite(value) else f"{scale * value:.{digits}f}"

    lines = ["| tier | RE median deg | RE p90 deg | TE median mm | TE p90 mm | mean error x / y / z mm (base frame) |",
             "|---|---|---|---|---|---|"]
    for tier, row in rows.items():
        bias = " / ".join(num(row, f"mean_error_base_{axis}_m", 1000.0, 1) for axis in "xyz")
        lines.append(f"| {tier} | {num(row, 'median_re_deg')} | {num(row, 'p90_re_deg')} | "
                     f"{num(row, 'median_te_m', 1000.0, 1)} | {num(row, 'p90_te_m', 1000.0, 1)} | {bias} |")
    return "\n".join(lines)


def visibility_table(rows: dict[str, dict]) -> str:
    """One row per tier (and 'all'): recall (one-to-one, paper thresholds) in % by bucket of the
    robots' visible surface share and, where the scenes carry them, of their visible points at
    1 cm; then "proposed": the share of robots with an estimator hypothesis within the paper's
    thresholds, before the filter (what the estimator alone can offer it). Each cell
    ``recall (instances)``, '-' for an empty bucket. Empty string without buckets."""
    from plugins.evaluate.metrics import VISIBILITY_EDGES, VISIBLE_POINTS_EDGES, bucket_labels

    groups = [(name, labels) for name, labels in (
        ("visible", [f"{label} % visible" for label in bucket_labels(VISIBILITY_EDGES)]),
        ("visible_points", [f"{label} points" for label in bucket_labels(VISIBLE_POINTS_EDGES, 1.0)]),
        ("proposed", ["proposed"]),
    ) if any(f"n_gt_{name}_0" in row for row in rows.values())]
    if not groups:
        return ""

    def cell(row, name, i):
        total, recall = row.get(f"n_gt_{name}_{i}"), row.get(f"recall_{name}_{i}")
        if not total or recall is None or not math.isfinite(recall):
            return "-"
        return f"{100 * recall:.1f} ({int(total)})"

    labels = [label for _, group in groups for label in group]
    lines = ["| tier | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for tier, row in rows.items():
        cells = [cell(row, name, i) for name, group in groups for i in range(len(group))]
        lines.append(f"| {tier} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _pipeline_description(cfg: DictConfig, node: str) -> dict:
    """The resolved config of every node the metrics depend on (what was benchmarked), less the source node."""
    entries, _ = metrics_subgraph(cfg)
    return {name: entry for name, entry in entries.items() if name != node}


def dataset_line(dataset: dict, cache_setting: str) -> str:
    """The result page's line naming its dataset as a clone finds it, not where it lies on this
    machine: a synthetic split by its key under the cache dir as configured (``cache.dir``,
    which the page's command regenerates or reuses), Scan2CAD pairs by the setting naming their
    folder."""
    if dataset["source"] == "synthetic":
        return f"dataset: `{PurePosixPath(str(cache_setting)) / 'dataset' / dataset['key']}`"
    return "dataset: the Scan2CAD pairs in `benchmark.scan2cad.root`"


# --- entry point ------------------------------------------------------------------------------

def run_benchmark(cfg: DictConfig, output_dir: str | Path) -> dict:
    """Run the configured pipeline over the benchmark split and write benchmark.json/benchmark.md.

    cfg: the composed Hydra config (pipeline nodes, ``cache``, ``progress`` and ``benchmark``).
    Returns the benchmark.json document (``tiers``: per-tier summaries, ``overall``, ``scenes``).
    """
    started = time.perf_counter()
    bench = benchmark_config(cfg.get("benchmark"))
    output_dir = Path(output_dir)
    progress = bool(cfg.get("progress", True))
    cache_cfg = cfg.cache
    cache = Cache(resolve_cache_dir(cache_cfg.dir), enabled=cache_cfg.enabled, refresh=cache_cfg.refresh)

    node = bench.input_node
    if node not in cfg or not isinstance(cfg[node], DictConfig) or "stage" not in cfg[node]:
        raise PipelineError(f"benchmark.input_node={node} is not a pipeline node of this config")
    stage_name = str(cfg[node].stage).partition("@")[0]
    if stage_name == SYNTHETIC_STAGE:
        # The dataset is data the benchmark reads, so it lives under the cache dir even with
        # cache.enabled=false (which then only stops the stage results from being stored).
        scenes, dataset = synthetic_scenes(bench, cache.directory, progress)
    elif stage_name == SCAN2CAD_STAGE:
        scenes, dataset = scan2cad_scenes(bench)
    else:
        raise PipelineError(
            f"benchmark: node '{node}' runs stage '{stage_name}', which reads one fixed input; feed it the "
            f"benchmark's scenes with input=dataset_scene (synthetic, what +experiment=benchmark selects) or "
            f"input=scan2cad_pair (with benchmark.scan2cad.root=...)")
    if bench.max_scenes > 0:
        scenes = scenes[: bench.max_scenes]
    if not scenes:
        raise ValueError(f"benchmark: no scenes in split '{bench.split}'"
                         f"{' of tiers ' + str(bench.tiers) if bench.tiers else ''}")

    entries: list[dict] = []
    bar = tqdm(scenes, desc="benchmark", unit="scene", disable=not progress)
    for scene in bar:
        entries.append(_run_scene(cfg, bench, cache, scene))
        bar.set_postfix_str(f"MF o2o {100 * summarise(entries)['MF_o2o']:.1f}%")
    bar.close()

    order = [t for t in dataset["tier_order"] if any(e["tier"] == t for e in entries)]
    order += sorted({e["tier"] for e in entries} - set(order))
    tiers = {tier: summarise([e for e in entries if e["tier"] == tier]) for tier in order}
    overall = summarise(entries)
    rows = {**tiers, "all": overall}
    table = markdown_table(rows)
    pose_table = pose_error_table(rows)
    visibility = visibility_table(rows)

    scenes_out = []
    for entry in entries:
        metrics: Metrics = entry["metrics"]
        plain = {k: v for k, v in entry.items() if k != "metrics"}
        plain.update(metrics.scalars)
        plain["rotation_error_deg"] = metrics.rotation_error_deg.tolist()
        plain["translation_error_m"] = metrics.translation_error_m.tolist()
        plain["matched_ground_truth"] = metrics.matched_ground_truth.tolist()
        scenes_out.append(plain)
    failed = [e["scene_id"] for e in entries if e["status"] == "failed"]
    document = _strict({
        "dataset": dataset,
        "split": bench.split,
        "overrides": command_line_overrides(),
        "pipeline": _pipeline_description(scene_config(cfg, node, scenes[0]), node),
        "tiers": tiers,
        "overall": overall,
        "failed_scenes": failed,
        "total_seconds": time.perf_counter() - started,
        "scenes": scenes_out,
    })
    output_dir.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(output_dir / "benchmark.json", json.dumps(document, indent=1, allow_nan=False).encode())
    command = "python -m mrg_pipeline " + " ".join(document["overrides"])
    title = f"{dataset['source']} {bench.split} split, {len(entries)} scene(s)"
    markdown = (f"# Benchmark: {title}\n\n`{command.strip()}`\n\n{dataset_line(dataset, cache_cfg.dir)}\n\n{table}\n\n"
                "MR/MP/MF in %: o2o = one-to-one, PointCLM = a prediction is right if it hits any instance "
                "(paper thresholds RE <= 15 deg, TE <= 0.2 m unless overridden); strict = one-to-one at "
                "RE <= 2 deg, TE <= 2 cm. RE/TE: mean over one-to-one hits. s/scene: stage compute time "
                "without reading the scene.\n\nPose errors of the one-to-one hits:\n\n" + pose_table + "\n")
    if visibility:
        markdown += ("\nRecall (one-to-one, paper thresholds) by how much of each robot the scan sees: the "
                     "share of its surface (ground truth visible_fraction) and its points at 1 cm voxels; "
                     "recall % (instances):\n\n" + visibility + "\n")
    if failed:
        markdown += f"\nfailed (scored as no predictions): {', '.join(failed)}\n"
    write_bytes_atomic(output_dir / "benchmark.md", markdown.encode())
    print(f"benchmark: {title} in {document['total_seconds']:.0f} s")
    print(table)
    print(pose_table)
    if visibility:
        print(visibility)
    if failed:
        print(f"failed (scored as no predictions): {', '.join(failed)}")
    print(f"outputs in {output_dir}")
    return document


def run_benchmark_cli(cfg: DictConfig, output_dir: str | Path) -> float:
    """What ``python -m mrg_pipeline`` returns for a config with a ``benchmark:`` section: the
    overall one-to-one MF (0.0 when undefined), the objective a Hydra sweeper maximises."""
    value = run_benchmark(cfg, output_dir)["overall"].get("MF_o2o")
    return float(value) if value is not None else 0.0


def main() -> None:
    """``python -m plugins.benchmark.benchmark +experiment=benchmark ...``: the benchmark without the CLI hook."""
    from mrg_pipeline.cli import hydra_app

    hydra_app(run_benchmark_cli, "benchmark")()


if __name__ == "__main__":
    main()
