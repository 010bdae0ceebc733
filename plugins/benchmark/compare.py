"""The method comparison: the benchmark once per estimator on the same correspondences.

``python -m mrg_pipeline +experiment=compare_methods`` (the CLI hands ``compare:`` configs to
:func:`run_compare_cli`, the hook this package registers) composes the usual
benchmark config (``conf/experiment/benchmark.yaml``) plus a top-level ``compare:`` section
(:class:`CompareConfig`, defaults in ``conf/experiment/compare_methods.yaml``), then:

1. runs :func:`plugins.benchmark.benchmark.run_benchmark` once per method and variant, with the
   ``estimator`` node replaced by ``conf/estimator/<method>.yaml`` (plus ``compare.overrides``)
   and, for the ``alone`` variant, the ``filter`` node replaced by ``direct_registrations`` (the
   estimator's own output, as the paper evaluates its baselines; ``filtered`` keeps
   ``filter_optimize``). Every node upstream of the estimator keeps its config, so the engine's
   cache computes the correspondences of each scene once and every method reuses them;
2. writes the paper's Table 1/2 layout (MR, MP, MF, seconds per scene) as ``compare.md`` and
   ``compare.json``, with rows for methods listed as not implemented and a note per method;
3. plots (PNG, matplotlib Agg; plugins/benchmark/figures.py): MR/MP/MF against the number of instances per method (paper
   Fig. 11), mean and standard deviation of MR over ``compare.trials`` seeds on
   ``compare.trial_scenes`` scenes (Fig. 12), MR/MP/MF against the filter's theta on
   ``compare.theta_scenes`` scenes (Table 10, also as a markdown table).

With ``compare.rows`` the rows are settings of one estimator instead of methods (the paper's
ablation tables: ``conf/experiment/ablation_*.yaml``). Seeds and thetas equal to the main run's
reuse its cached results. Each benchmark run also
writes its own ``benchmark.json``/``benchmark.md`` under ``runs/<method>_<variant>/``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from mrg_pipeline.cache import Cache, write_bytes_atomic
from mrg_pipeline.cli import command_line_overrides, resolve_cache_dir
from mrg_pipeline.config import conf_dir
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.registry import load_plugins
from mrg_pipeline.runner import run_pipeline

from .benchmark import BenchmarkScene, benchmark_config, dataset_line, metrics_subgraph, run_benchmark, scene_config
from .figures import comparison_figures

log = logging.getLogger(__name__)

VARIANTS = ("filtered", "alone")
DIRECT_STAGE = "direct_registrations"

DISPLAY = {
    "sequential_ransac": "Sequential RANSAC", "tlinkage": "T-linkage", "ransacov": "RansaCov", "ecc": "ECC",
    "pointclm": "PointCLM", "spectral_compat": "PointCLM w/o embedding (spectral_compat)", "ppf": "PPF (Drost)",
    "consac": "CONSAC",
}


@dataclass
class CompareConfig:
    # Estimator config names (conf/estimator/<name>.yaml), one table row per method and variant.
    methods: List[str] = field(default_factory=lambda: ["sequential_ransac", "tlinkage", "ransacov", "ecc",
                                                        "pointclm", "ppf"])
    # filtered: estimator + filter_optimize (the pipeline); alone: the estimator's own output.
    variants: List[str] = field(default_factory=lambda: ["filtered", "alone"])
    # Extra estimator fields per method, e.g. {ecc: {min_degree: 10}}.
    overrides: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    # Extra estimator fields for the alone variant only: scored on its own output, a method needs
    # its own outlier rejection to be strict (with the filter, recall matters and the filter rejects).
    alone_overrides: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    # Pipeline nodes replaced for every method (Table 8: {correspondences: <MRG matching node>}).
    nodes: Dict[str, Any] = field(default_factory=dict)
    # Ablation rows instead of methods: label -> {method: <estimator config>, estimator: {field: value},
    # filter: {field: value}, nodes: {node: {field: value}}} (the paper's Tables 3-7, 9: one
    # estimator, settings varied per row; `nodes` merges into other nodes of the row's pipeline,
    # e.g. the train_mrg node that trains the row's network, or replaces one when it names
    # another stage: {mrg_weights: {stage: mrg_weights}} runs a row on the shipped checkpoint).
    # Non-empty: one row per label, `methods` ignored.
    rows: Dict[str, Any] = field(default_factory=dict)
    # Rows listed as not implemented (method -> reason); never scored.
    not_implemented: Dict[str, str] = field(default_factory=dict)
    # A note per method shown in the table.
    notes: Dict[str, str] = field(default_factory=dict)
    # Fig. 12: MR mean/std over `trials` seeds (estimator.seed = 0..trials-1) on the first trial_scenes.
    trials: int = 3
    trial_scenes: int = 3
    trial_variant: str = "filtered"
    # Table 10: MR/MP/MF against filter.theta on the first theta_scenes (filtered variant only).
    thetas: List[float] = field(default_factory=lambda: [0.6, 0.7, 0.8, 0.9])
    theta_scenes: int = 3
    plots: bool = True


def compare_config(value: Any) -> CompareConfig:
    """Validate the ``compare:`` section; a wrong key or type fails here with its name."""
    base = OmegaConf.structured(CompareConfig)
    try:
        merged = OmegaConf.merge(base, value if isinstance(value, DictConfig) else OmegaConf.create(value or {}))
        config = OmegaConf.to_object(merged)
    except OmegaConfBaseException as error:
        known = ", ".join(f.name for f in dataclasses.fields(CompareConfig))
        raise ValueError(f"compare: bad config: {str(error).splitlines()[0]} (its fields: {known})") from error
    unknown = [v for v in config.variants if v not in VARIANTS]
    if unknown or not config.variants:
        raise ValueError(f"compare.variants must be a non-empty subset of {list(VARIANTS)}, got {config.variants}")
    if config.trial_variant not in VARIANTS:
        raise ValueError(f"compare.trial_variant must be one of {list(VARIANTS)}, got {config.trial_variant}")
    if not config.methods and not config.rows:
        raise ValueError("compare.methods is empty; name estimator configs, e.g. [sequential_ransac, ecc]")
    for name, row in config.rows.items():
        unknown = sorted(set(row or {}) - {"method", "estimator", "filter", "nodes"})
        if not isinstance(row, dict) or not row.get("method") or unknown:
            raise ValueError(f"compare.rows.{name} must be {{method: <estimator config>, estimator: {{...}}, "
                             f"filter: {{...}}, nodes: {{...}}}}" + (f"; unknown keys {unknown}" if unknown else ""))
    if config.trials < 0 or config.trial_scenes < 0 or config.theta_scenes < 0:
        raise ValueError("compare.trials, trial_scenes and theta_scenes must be >= 0")
    return config


# --- configs ----------------------------------------------------------------------------------

def estimator_node(method: str, overrides: dict | None = None) -> dict:
    """The ``estimator`` node of ``conf/estimator/<method>.yaml`` (its defaults list dropped) plus overrides."""
    path = conf_dir() / "estimator" / f"{method}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise ValueError(f"compare: no estimator config '{method}' ({path}); known: {known}")
    node = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    node.pop("defaults", None)
    # merged, so {inputs: {weights: ...}} adds a port and keeps the file's other inputs
    merged = OmegaConf.merge(OmegaConf.create(node), OmegaConf.create(copy.deepcopy(overrides or {})))
    return OmegaConf.to_container(merged, resolve=False)


def direct_node(filter_node: dict) -> dict:
    """A ``direct_registrations`` node wired like the pipeline's filter (hypotheses, coarse model and scene)."""
    inputs = filter_node.get("inputs") or {}
    return {"stage": DIRECT_STAGE, "inputs": {
        "hypotheses": inputs.get("hypotheses", "estimator.hypotheses"),
        "model": inputs.get("model", "preprocess.model_coarse"),
        "scene": inputs.get("scene", "preprocess.scene_coarse"),
    }}


def method_config(cfg: DictConfig, compare: CompareConfig, method: str, variant: str, seed: int | None = None,
                  theta: float | None = None, max_scenes: int | None = None) -> DictConfig:
    """The benchmark config of one row: same upstream nodes, this estimator, this variant's filter."""
    plain = OmegaConf.to_container(cfg, resolve=False)
    plain.pop("compare", None)
    for name, node in compare.nodes.items():
        plain[name] = copy.deepcopy(node)
    overrides = dict(compare.overrides.get(method, {}))
    if variant == "alone":
        overrides.update(compare.alone_overrides.get(method, {}))
    if seed is not None:
        overrides["seed"] = seed
    row = compare.rows.get(method)
    if row is not None:
        overrides = {**dict(row.get("estimator") or {}), **{k: v for k, v in overrides.items() if k == "seed"}}
        plain["estimator"] = estimator_node(row["method"], overrides)
        plain["filter"] = {**plain.get("filter", {}), **dict(row.get("filter") or {})}
        for name, node in dict(row.get("nodes") or {}).items():
            base = plain.get(name) or {}
            if "stage" in node and node["stage"] != base.get("stage"):
                base = {}  # another stage's node: the row's replaces it (the base's fields are not its)
            merged = OmegaConf.merge(OmegaConf.create(base), OmegaConf.create(node))
            plain[name] = OmegaConf.to_container(merged, resolve=False)
    else:
        plain["estimator"] = estimator_node(method, overrides)
    if variant == "alone":
        plain["filter"] = direct_node(plain.get("filter") or {})
        # the estimator alone: no filter, so no fits it rejected for articulate to refit
        for node in plain.values():
            if isinstance(node, dict) and isinstance(node.get("inputs"), dict) \
                    and str(node["inputs"].get("candidates", "")).startswith("filter."):
                node["inputs"].pop("candidates")
    elif theta is not None:
        plain["filter"]["theta"] = float(theta)
    if max_scenes is not None:
        plain["benchmark"]["max_scenes"] = int(max_scenes)
    return OmegaConf.create(plain)


# --- running ----------------------------------------------------------------------------------

def _stage_seconds(cfg: DictConfig, document: dict, nodes: tuple[str, ...]) -> dict[str, float | None]:
    """Mean compute seconds per scene of ``nodes`` (from the cache entries' records), None if unknown."""
    bench = benchmark_config(cfg.get("benchmark"))
    cache = Cache(resolve_cache_dir(cfg.cache.dir), enabled=cfg.cache.enabled, refresh=False)
    if not cfg.cache.enabled:
        return {name: None for name in nodes}
    totals: dict[str, list[float]] = {name: [] for name in nodes}
    fields_of = _scene_fields(document)
    for scene in document["scenes"]:
        if scene.get("status") != "ok":
            continue
        entry = BenchmarkScene(scene["scene_id"], scene["tier"], fields_of(scene))
        entries, _ = metrics_subgraph(scene_config(cfg, bench.input_node, entry))
        pipeline = build_pipeline(entries)
        wanted = [n for n in nodes if n in pipeline.nodes]
        result = run_pipeline(pipeline, cache, requested=wanted, progress=False)
        for name in wanted:
            seconds = result.records[name].compute_seconds
            if seconds is not None:
                totals[name].append(seconds)
    return {name: (float(np.mean(v)) if v else None) for name, v in totals.items()}


def _scene_fields(document: dict):
    dataset = document["dataset"]
    if dataset["source"] == "synthetic":
        from plugins.dataset.synthetic.format import scene_path

        root = Path(dataset["root"])
        return lambda s: {"root": str(root), "split": document["split"], "scene_id": s["scene_id"],
                          "scene_file": str(scene_path(root, document["split"], s["scene_id"]))}
    raise ValueError("compare: per-stage seconds are only read back for synthetic splits")


def _run(cfg: DictConfig, directory: Path) -> dict:
    return run_benchmark(cfg, directory)


def _row(document: dict, method: str, variant: str, stage_seconds: dict) -> dict:
    overall = document["overall"]
    return {
        "method": method, "variant": variant, "n_scenes": overall.get("n_scenes"),
        "MR": overall.get("MR_o2o"), "MP": overall.get("MP_o2o"), "MF": overall.get("MF_o2o"),
        "MR_pointclm": overall.get("MR_pointclm"), "MP_pointclm": overall.get("MP_pointclm"),
        "MF_pointclm": overall.get("MF_pointclm"), "MF_strict": overall.get("MF_o2o_strict"),
        "n_gt": overall.get("n_gt"), "n_pred": overall.get("n_pred"),
        "MR_proposed": overall.get("recall_proposed_0"),
        "mean_re_deg": overall.get("mean_re_deg"), "mean_te_m": overall.get("mean_te_m"),
        "seconds_per_scene": overall.get("seconds_per_scene"),
        "estimator_seconds": stage_seconds.get("estimator"), "filter_seconds": stage_seconds.get("filter"),
        "tiers": {tier: {"MR": row.get("MR_o2o"), "MP": row.get("MP_o2o"), "MF": row.get("MF_o2o")}
                  for tier, row in document["tiers"].items()},
    }


def by_instances(document: dict) -> dict[int, dict]:
    """Per number of instances: scenes, MR/MP (means of per-scene o2o recall/precision), MF from them."""
    groups: dict[int, list[dict]] = {}
    for scene in document["scenes"]:
        if scene.get("n_instances") is None or scene.get("recall_o2o") is None:
            continue
        groups.setdefault(int(scene["n_instances"]), []).append(scene)
    out = {}
    for count in sorted(groups):
        recall = float(np.mean([s["recall_o2o"] for s in groups[count]]))
        precision = float(np.mean([s["precision_o2o"] for s in groups[count]]))
        f1 = 2 * recall * precision / (recall + precision) if recall + precision > 0 else 0.0
        out[count] = {"n_scenes": len(groups[count]), "MR": recall, "MP": precision, "MF": f1}
    return out


# --- reports ----------------------------------------------------------------------------------

def _pct(value: Any) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{100 * value:.2f}"


def _sec(value: Any) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.2f}"


def method_seconds(row: dict) -> float | None:
    """The method's own seconds per scene: the estimator, plus filter_optimize in the filtered variant."""
    parts = [row.get("estimator_seconds")] + ([row.get("filter_seconds")] if row["variant"] == "filtered" else [])
    return None if any(p is None for p in parts) else float(sum(parts))


def label(method: str, variant: str | None = None) -> str:
    name = DISPLAY.get(method, method)
    if variant == "filtered":
        return f"{name} + filter_optimize"
    return name


def markdown_tables(rows: list[dict], compare: CompareConfig, theta_rows: list[dict], trial_rows: list[dict]) -> str:
    lines = []
    for variant in compare.variants:
        title = ("estimator + filter_optimize (our pipeline)" if variant == "filtered"
                 else "estimator alone (its own output, as the paper evaluates baselines)")
        lines += [f"### {title}", "",
                  "| Method | MR(%) | MP(%) | MF(%) | Time(s) | pipeline s | note |", "|---|---|---|---|---|---|---|"]
        for row in rows:
            if row["variant"] != variant:
                continue
            note = compare.notes.get(row["method"], "")
            lines.append(f"| {label(row['method'], variant)} | {_pct(row['MR'])} | {_pct(row['MP'])} | "
                         f"{_pct(row['MF'])} | {_sec(method_seconds(row))} | {_sec(row['seconds_per_scene'])} "
                         f"| {note} |")
        for method, reason in compare.not_implemented.items():
            lines.append(f"| {label(method)} | not implemented | | | | | {reason} |")
        lines.append("")
    lines += ["### Details (PointCLM counting, strict MF, per-tier MF o2o, proposed: robots with an estimator "
              "hypothesis within the paper's thresholds before the filter, errors)", "",
              "| Method | variant | MR pclm | MP pclm | MF pclm | MF strict | " + " | ".join(
                  f"MF {t}" for t in (rows[0]["tiers"] if rows else {})) + " | GT | pred | proposed | RE deg | TE cm |",
              "|---|---|---|---|---|---|" + "---|" * len(rows[0]["tiers"] if rows else {}) + "---|---|---|---|---|"]
    for row in rows:
        tiers = " | ".join(_pct(t["MF"]) for t in row["tiers"].values())
        te = row["mean_te_m"]
        lines.append(f"| {label(row['method'])} | {row['variant']} | {_pct(row['MR_pointclm'])} | "
                     f"{_pct(row['MP_pointclm'])} | {_pct(row['MF_pointclm'])} | {_pct(row['MF_strict'])} | {tiers} | "
                     f"{int(row['n_gt'] or 0)} | {int(row['n_pred'] or 0)} | {_pct(row.get('MR_proposed'))} | "
                     f"{_sec(row['mean_re_deg'])} | "
                     f"{'-' if te is None else f'{100 * te:.2f}'} |")
    if trial_rows:
        lines += ["", f"### MR over {compare.trials} seeds ({compare.trial_variant}, first {compare.trial_scenes} "
                  "scenes; paper Fig. 12)", "", "| Method | MR mean(%) | MR std(%) | MRs |", "|---|---|---|---|"]
        for row in trial_rows:
            lines.append(f"| {label(row['method'])} | {_pct(row['mean'])} | {_pct(row['std'])} | "
                         + ", ".join(_pct(v) for v in row["values"]) + " |")
    if theta_rows:
        lines += ["", f"### MR/MP/MF against theta (filtered, first {compare.theta_scenes} scenes; paper Table 10)", "",
                  "| Method | theta | MR(%) | MP(%) | MF(%) | Time(s) |", "|---|---|---|---|---|---|"]
        for row in theta_rows:
            lines.append(f"| {label(row['method'])} | {row['theta']:.2f} | {_pct(row['MR'])} | {_pct(row['MP'])} | "
                         f"{_pct(row['MF'])} | {_sec(row['seconds_per_scene'])} |")
    return "\n".join(lines) + "\n"


def _strict(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# --- entry point ------------------------------------------------------------------------------

def run_comparison(cfg: DictConfig, output_dir: str | Path) -> dict:
    """Benchmark every method of ``cfg.compare`` on the same split and correspondences; write the tables and plots.

    cfg: the composed config (pipeline nodes, ``cache``, ``benchmark`` and ``compare``).
    Returns the compare.json document (``rows``, ``by_instances``, ``trials``, ``theta``).
    """
    load_plugins()
    started = time.perf_counter()
    compare = compare_config(cfg.get("compare"))
    output_dir = Path(output_dir)
    runs_dir = output_dir / "runs"
    rows, documents, curves = [], {}, {}
    methods = list(compare.rows) or list(compare.methods)
    for method in methods:
        for variant in compare.variants:
            run_cfg = method_config(cfg, compare, method, variant)
            log.info("compare: %s (%s)", method, variant)
            document = _run(run_cfg, runs_dir / f"{method}_{variant}")
            documents[(method, variant)] = document
            seconds = _stage_seconds(run_cfg, document, ("estimator", "filter"))
            rows.append(_row(document, method, variant, seconds))
            curves[(method, variant)] = by_instances(document)

    trial_rows = []
    if compare.trials > 0 and compare.trial_scenes > 0:
        for method in methods:
            values = []
            for seed in range(compare.trials):
                run_cfg = method_config(cfg, compare, method, compare.trial_variant, seed=seed,
                                        max_scenes=compare.trial_scenes)
                document = _run(run_cfg, runs_dir / f"trials/{method}_seed{seed}")
                values.append(document["overall"].get("MR_o2o"))
            finite = [v for v in values if v is not None]
            trial_rows.append({"method": method, "values": values,
                               "mean": float(np.mean(finite)) if finite else None,
                               "std": float(np.std(finite)) if finite else None})

    theta_rows = []
    if compare.thetas and compare.theta_scenes > 0 and "filtered" in compare.variants:
        for method in methods:
            for theta in compare.thetas:
                run_cfg = method_config(cfg, compare, method, "filtered", theta=theta, max_scenes=compare.theta_scenes)
                document = _run(run_cfg, runs_dir / f"theta/{method}_theta{theta:.2f}")
                overall = document["overall"]
                theta_rows.append({"method": method, "theta": float(theta), "MR": overall.get("MR_o2o"),
                                   "MP": overall.get("MP_o2o"), "MF": overall.get("MF_o2o"),
                                   "seconds_per_scene": overall.get("seconds_per_scene")})

    first = next(iter(documents.values()))
    dataset = first["dataset"]
    n_scenes = int(first["overall"].get("n_scenes") or 0)
    tables = markdown_tables(rows, compare, theta_rows, trial_rows)
    plots = comparison_figures(output_dir, rows, curves, trial_rows, theta_rows, compare, label) if compare.plots else []
    command = "python -m mrg_pipeline " + " ".join(command_line_overrides())
    document = _strict({
        "dataset": {k: dataset.get(k) for k in ("source", "root", "key", "split")},
        "n_scenes": n_scenes, "command": command.strip(), "compare": dataclasses.asdict(compare), "rows": rows,
        "by_instances": {f"{m}/{v}": c for (m, v), c in curves.items()},
        "trials": trial_rows, "theta": theta_rows, "plots": plots,
        "total_seconds": time.perf_counter() - started,
    })
    output_dir.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(output_dir / "compare.json", json.dumps(document, indent=1, allow_nan=False).encode())
    markdown = (f"# Method comparison: {dataset['source']} {first['split']} split, {n_scenes} scene(s)\n\n"
                f"`{command.strip()}`\n\n{dataset_line(dataset, cfg.cache.dir)}\n\n"
                "Every row consumes the same putative correspondences (the cached output of the `correspondences` "
                "node), except PPF, which votes on the clouds. MR/MP/MF: one-to-one counting at RE <= 15 deg, "
                "TE <= 0.2 m (unless overridden), in %. Time: the method's seconds per scene (the estimator stage, plus "
                "filter_optimize in the filtered rows); pipeline s: every stage, preprocessing and matching included "
                "(compute time recorded in the cache entries).\n\n" + tables
                + ("\nplots: " + ", ".join(plots) + "\n" if plots else ""))
    write_bytes_atomic(output_dir / "compare.md", markdown.encode())
    print(f"compare: {len(rows)} rows on {n_scenes} scene(s) in {document['total_seconds']:.0f} s")
    print(tables)
    print(f"outputs in {output_dir}")
    return document


def run_compare_cli(cfg: DictConfig, output_dir: str | Path) -> float:
    """What ``python -m mrg_pipeline`` returns for a config with a ``compare:`` section: the best MF."""
    values = [r["MF"] for r in run_comparison(cfg, output_dir)["rows"] if r.get("MF") is not None]
    return float(max(values)) if values else 0.0


def main() -> None:
    """``python -m plugins.benchmark.compare +experiment=compare_methods ...``: the comparison without the CLI hook."""
    from mrg_pipeline.cli import hydra_app

    hydra_app(run_compare_cli, "comparison")()


if __name__ == "__main__":
    main()
