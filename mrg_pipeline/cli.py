"""``python -m mrg_pipeline``: compose the Hydra config, run the DAG, write the run directory.

The run directory (Hydra's ``hydra.run.dir``, default under ``runs/``) receives
every file a stage exports (``instances.json``, ``scene.glb``, ...), plus
``manifest.json`` (per stage: key, ran/cached, seconds) and ``metrics.json``
when the scene's ground truth is known.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from .artefacts import FileBundle, Metrics, Registrations
from .benchmark import run_benchmark_cli
from .cache import Cache, write_bytes_atomic
from .config import conf_dir, register_schemas
from .dag import Pipeline, PipelineError, build_pipeline
from .models import expand_models
from .registry import RUN_FILE_FINALISERS, RegistryError
from .runner import RunResult, StageError, run_pipeline

log = logging.getLogger("mrg_pipeline")


class UserError(Exception):
    """An error the user can fix; printed as one line, exit status 2."""


def resolve_cache_dir(directory: str) -> Path:
    path = Path(directory).expanduser()
    if path.is_absolute():
        return path
    try:
        return Path(get_original_cwd()) / path
    except ValueError:  # not inside a Hydra app (tests compose configs directly)
        return Path.cwd() / path


def requested_nodes(pipeline: Pipeline) -> list[str]:
    """The leaves, plus every node producing registrations (the summary table needs them)."""
    wanted = pipeline.leaves()
    for name, node in pipeline.nodes.items():
        if Registrations in node.spec.outputs.values() and name not in wanted:
            wanted.append(name)
    return wanted


def execute(cfg: DictConfig, output_dir: Path) -> RunResult:
    """Build, run and write one pipeline run into ``output_dir``; shared by the CLI and the tests."""
    pipeline = build_pipeline(cfg)
    cache = Cache(resolve_cache_dir(cfg.cache.dir), enabled=cfg.cache.enabled, refresh=cfg.cache.refresh)
    result = run_pipeline(pipeline, cache, requested=requested_nodes(pipeline), progress=cfg.progress)
    output_dir.mkdir(parents=True, exist_ok=True)
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, FileBundle):
                for name, data in value.files.items():
                    write_bytes_atomic(output_dir / name, data)
    metrics = _last_of(result, Metrics)
    if metrics is not None and metrics.scalars:
        # Strict JSON for downstream tools: an undefined mean (no hits) is null, not NaN.
        scalars = {k: (v if np.isfinite(v) else None) for k, v in metrics.scalars.items()}
        write_bytes_atomic(output_dir / "metrics.json", json.dumps(scalars, indent=2, allow_nan=False).encode())
    write_bytes_atomic(output_dir / "manifest.json", json.dumps(result.manifest(), indent=2).encode())
    exported = {name for o in result.outputs.values() for v in o.values() if isinstance(v, FileBundle) for name in v.files}
    for name in sorted(exported & set(RUN_FILE_FINALISERS)):
        # Timings and cache hits exist only once the run is over; the plugin that wrote the file adds them.
        path = output_dir / name
        text = RUN_FILE_FINALISERS[name](path.read_text(), result.manifest(),
                                         expand_models(OmegaConf.to_container(cfg, resolve=True)))
        write_bytes_atomic(path, text.encode())
    return result


def _last_of(result: RunResult, kind: type):
    found = None
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, kind):
                found = value
    return found


def _exported_instances(result: RunResult) -> tuple[Registrations, list[str]] | None:
    """Every model's instances as the export wrote them (instances.json), in its order and names."""
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, FileBundle) and "instances.json" in value.files:
                instances = json.loads(value.files["instances.json"])["instances"]
                nan = float("nan")
                registrations = Registrations(
                    np.array([i["T"] for i in instances], np.float64).reshape(-1, 4, 4),
                    [nan if i["score"] is None else i["score"] for i in instances],
                    [nan if i.get("overlap") is None else i["overlap"] for i in instances],
                    [nan if i.get("rmse") is None else i["rmse"] for i in instances],
                    [i.get("inlier_count", 0) for i in instances])
                return registrations, [i["name"] for i in instances]
    return None


def summary(result: RunResult, model_name: str = "instance") -> str:
    exported = _exported_instances(result)
    if exported is not None:
        registrations, names = exported
    else:
        registrations = _last_of(result, Registrations)
        names = [f"{model_name}_{index + 1:02d}" for index in range(len(registrations or []))]
    metrics = _last_of(result, Metrics)
    lines = []
    if registrations is not None:
        lines.append(f"{len(registrations)} instance(s) found")
        header = f"{'name':<12}{'x':>9}{'y':>9}{'z':>9}{'yaw deg':>9}{'score':>7}{'rmse mm':>9}"
        has_errors = metrics is not None and len(metrics.rotation_error_deg) == len(registrations)
        if has_errors:
            header += f"{'RE deg':>8}{'TE cm':>8}{'gt':>4}"
        lines.append(header)
        for index in range(len(registrations)):
            transform = registrations.transforms[index]
            yaw = np.degrees(np.arctan2(transform[1, 0], transform[0, 0]))
            row = (f"{names[index]:<12}{transform[0, 3]:9.3f}{transform[1, 3]:9.3f}"
                   f"{transform[2, 3]:9.3f}{yaw:9.1f}{registrations.scores[index]:7.2f}"
                   f"{registrations.rmse[index] * 1000:9.1f}")
            if has_errors:
                matched = int(metrics.matched_ground_truth[index])
                row += (f"{metrics.rotation_error_deg[index]:8.2f}{metrics.translation_error_m[index] * 100:8.2f}"
                        f"{matched + 1 if matched >= 0 else '-':>4}")
            lines.append(row)
    if metrics is not None and metrics.scalars:
        s = metrics.scalars
        lines.append(
            f"ground truth: {int(s.get('n_gt', 0))} instance(s); one-to-one at RE<=15 deg, TE<=0.2 m: "
            f"recall {s.get('recall_o2o', float('nan')):.3f}, precision {s.get('precision_o2o', float('nan')):.3f}; "
            f"at RE<=2 deg, TE<=2 cm: recall {s.get('recall_o2o_strict', float('nan')):.3f}, "
            f"precision {s.get('precision_o2o_strict', float('nan')):.3f}")
    cached = sum(r.status == "cached" for r in result.records.values())
    lines.append(f"{len(result.records)} stages ({cached} from cache) in {result.total_seconds:.1f} s")
    return "\n".join(lines)


def hydra_app(run, what: str):
    """A Hydra app over ``conf/`` that returns ``run(cfg, output_dir)``: the entry points of the CLI,
    the benchmark and the comparison. Errors a user can act on end in one line on stderr and exit
    status 2; the traceback goes to the job log for developers."""

    @hydra.main(config_path=str(conf_dir()), config_name="config", version_base="1.3")
    def _app(cfg: DictConfig) -> float:
        try:
            return run(cfg, Path(HydraConfig.get().runtime.output_dir))
        except (PipelineError, RegistryError, StageError, UserError, OSError, ValueError) as error:
            log.debug("%s failed", what, exc_info=True)
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)

    return _app


def run_cli(cfg: DictConfig, output_dir: Path) -> float:
    """The main job: one pipeline run (or, with ``compare`` / ``benchmark`` in the config, those)."""
    if cfg.get("compare") is not None:  # +experiment=compare_methods: every estimator (mrg_pipeline/compare.py)
        from .compare import run_compare_cli

        return run_compare_cli(cfg, output_dir)
    if cfg.get("benchmark") is not None:  # +experiment=benchmark: a whole split (mrg_pipeline/benchmark.py)
        return run_benchmark_cli(cfg, output_dir)
    result = execute(cfg, output_dir)
    configured = cfg.get("input", {}).get("model_name")
    model_name = str(configured if isinstance(configured, str) else _model_name(result))
    print(summary(result, model_name))
    print(f"outputs in {output_dir}")
    metrics = _last_of(result, Metrics)
    return float(metrics.scalars.get("f1_o2o", 0.0)) if metrics is not None and metrics.scalars else 0.0


def _model_name(result: RunResult) -> str:
    from .artefacts import TriangleMesh

    mesh = _last_of(result, TriangleMesh)
    return mesh.name if mesh is not None else "instance"


def main() -> None:
    register_schemas()
    hydra_app(run_cli, "run")()
