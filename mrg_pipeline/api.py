"""Read a finished run's artefacts from the cache, typed, without running anything.

    from mrg_pipeline.api import Run, Sweep
    run = Run("runs/2026-12-13/15-00-00")
    kinematics = run.load("kinematics")           # the node's only output, or
    scene = run.load("preprocess", "scene_coarse")  # one port of a node

    sweep = Sweep("runs/multirun/2026-12-13/15-00-00")
    sweep.table()                                  # one row per job: overrides, metrics, timings
    sweep.runs()                                   # the finished jobs, as Run

    python -m mrg_pipeline.api sweep runs/multirun/2026-12-13/15-00-00 [--csv [PATH]] [--columns 'f1_*,...']
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from .artefacts import Artefact
from .codecs import read_artefacts

if TYPE_CHECKING:
    import pandas as pd


class Run:
    def __init__(self, run_dir: str | Path, cache_dir: str | Path | None = None) -> None:
        self.run_dir = Path(run_dir)
        manifest_path = self.run_dir / "manifest.json"
        if not manifest_path.is_file():
            raise FileNotFoundError(f"{manifest_path} not found: is '{run_dir}' a finished mrg_pipeline run dir?")
        self.manifest = json.loads(manifest_path.read_text())
        recorded = self.manifest.get("cache_dir")
        if cache_dir is None and recorded is None:
            raise ValueError(f"run '{run_dir}' ran with the cache off; pass cache_dir= to look elsewhere")
        self.cache_dir = Path(cache_dir or recorded)
        self.stages = {entry["name"]: entry for entry in self.manifest["stages"]}

    def entry(self, node: str) -> Path:
        if node not in self.stages:
            raise KeyError(f"run has no node '{node}'; nodes: {', '.join(self.stages)}")
        stage = self.stages[node]["stage"].partition("@")[0]
        return self.cache_dir / stage / f"{self.stages[node]['key']}.mcap"

    def load_all(self, node: str) -> dict[str, Artefact]:
        path = self.entry(node)
        if not path.is_file():
            raise FileNotFoundError(f"cache entry {path} of node '{node}' is gone (cache cleared?); re-run to rebuild it")
        return read_artefacts(path)

    def load(self, node: str, port: str | None = None) -> Artefact:
        outputs = self.load_all(node)
        if port is None:
            if len(outputs) != 1:
                raise KeyError(f"node '{node}' has ports {', '.join(outputs)}; name one")
            return next(iter(outputs.values()))
        if port not in outputs:
            raise KeyError(f"node '{node}' has no port '{port}'; ports: {', '.join(outputs)}")
        return outputs[port]


class Sweep:
    """A Hydra multirun directory: one subdirectory per job (``0/``, ``1/``, ... by default), each a
    run dir with ``.hydra/overrides.yaml`` and, once the job finished, ``manifest.json`` (and
    ``metrics.json`` when the scene's ground truth is known)."""

    def __init__(self, sweep_dir: str | Path, cache_dir: str | Path | None = None) -> None:
        self.sweep_dir = Path(sweep_dir)
        self.cache_dir = cache_dir
        if not self.sweep_dir.is_dir():
            raise FileNotFoundError(f"sweep dir '{sweep_dir}' not found")
        # .hydra/overrides.yaml is written when a job starts, so it also finds the jobs that failed.
        self.job_dirs: list[Path] = sorted(
            (p for p in self.sweep_dir.iterdir()
             if p.is_dir() and ((p / ".hydra" / "overrides.yaml").is_file() or (p / "manifest.json").is_file())),
            key=_natural_key)
        if not self.job_dirs:
            hint = (" (it is a single run dir: use Run)" if (self.sweep_dir / "manifest.json").is_file()
                    else " (pass the <date>/<time> dir of the multirun)")
            raise FileNotFoundError(f"'{sweep_dir}' holds no Hydra job dirs{hint}")

    def runs(self) -> list[Run]:
        """The finished jobs (those with a manifest.json), in job order; failed jobs are left out."""
        return [Run(d, self.cache_dir) for d in self.job_dirs if (d / "manifest.json").is_file()]

    def table(self) -> pd.DataFrame:
        """One row per job dir, in job order. Columns, left to right:

        - ``subdir`` (str): the job's directory name (``"0"``, ``"1"``, ...);
        - ``status`` (str): ``"ok"``; ``"no metrics"`` (finished, but no ground truth, so no
          metrics.json); ``"failed"`` (no manifest.json: the job failed or is still running);
        - one column per override in ``.hydra/overrides.yaml``, named by its key as typed
          (``filter.theta``; a ``+``/``++`` prefix dropped, ``group@package`` kept), holding the
          parsed value (float 0.7, bool, str, ...);
        - the scalars of ``metrics.json`` (``recall_o2o``, ``precision_o2o``, ``f1_o2o``,
          ``n_gt``, ``n_pred``, ...), float, NaN where undefined (null) or absent;
        - from manifest.json: ``seconds`` (this job's wall time, cache reads included),
          ``compute_seconds`` (the stages' own compute times summed, cached ones included: what
          the configuration costs from scratch), ``stages_ran`` and ``cache_hits`` (stage counts);
          NaN for a failed job.

        A metric whose name clashes with an override's column is prefixed ``metrics.``.
        ``table.attrs["overrides"]`` lists the override columns.
        """
        import pandas as pd  # here, not at the top: Run's users and the pipeline skip pandas' import

        rows = [_job_row(d) for d in self.job_dirs]
        override_columns = _ordered_union(r["overrides"] for r in rows)
        metric_columns = _ordered_union(r["metrics"] for r in rows)
        fixed = {"subdir", "status", *_MANIFEST_COLUMNS}
        taken = fixed | set(override_columns)
        renamed = {m: (f"metrics.{m}" if m in taken else m) for m in metric_columns}
        records = []
        for row in rows:
            record: dict[str, Any] = {"subdir": row["subdir"], "status": row["status"]}
            record.update({c: row["overrides"].get(c) for c in override_columns})
            record.update({renamed[m]: _float(row["metrics"].get(m)) for m in metric_columns})
            record.update({c: row["manifest"].get(c, math.nan) for c in _MANIFEST_COLUMNS})
            records.append(record)
        columns = ["subdir", "status", *override_columns, *renamed.values(), *_MANIFEST_COLUMNS]
        table = pd.DataFrame.from_records(records, columns=columns)
        table.attrs["overrides"] = override_columns
        return table


_MANIFEST_COLUMNS = ("seconds", "compute_seconds", "stages_ran", "cache_hits")


def _natural_key(path: Path) -> tuple:
    # Job 10 after job 9, not after job 1.
    return (0, int(path.name), "") if path.name.isdigit() else (1, 0, path.name)


def _ordered_union(dicts) -> list[str]:
    seen: dict[str, None] = {}
    for d in dicts:
        seen.update(dict.fromkeys(d))
    return list(seen)


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


def _job_row(job_dir: Path) -> dict:
    overrides_path = job_dir / ".hydra" / "overrides.yaml"
    overrides = parse_overrides(yaml.safe_load(overrides_path.read_text()) or []) if overrides_path.is_file() else {}
    manifest_path, metrics_path = job_dir / "manifest.json", job_dir / "metrics.json"
    manifest: dict[str, float] = {}
    if manifest_path.is_file():
        document = json.loads(manifest_path.read_text())
        stages = document.get("stages", [])
        manifest = {
            "seconds": document.get("total_seconds", math.nan),
            "compute_seconds": round(sum(s.get("compute_seconds") or 0.0 for s in stages), 4),
            "stages_ran": sum(s.get("status") == "ran" for s in stages),
            "cache_hits": sum(s.get("status") == "cached" for s in stages),
        }
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    status = "failed" if not manifest else ("ok" if metrics_path.is_file() else "no metrics")
    return {"subdir": job_dir.name, "status": status, "overrides": overrides, "metrics": metrics,
            "manifest": manifest}


def parse_overrides(lines: list[str]) -> dict[str, Any]:
    """Hydra override strings (``["filter.theta=0.7", "+experiment=x"]``) → ``{column: value}``,
    values typed by Hydra's own grammar (``0.7`` float, ``'0.7'`` str, ``null`` None); a list or
    dict value is kept as its override text, so that a column stays one scalar per cell."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = {}
    for override in OverridesParser.create().parse_overrides([str(line) for line in lines]):
        key = override.key_or_group + (f"@{override.package}" if override.package else "")
        value = override.value()
        parsed[key] = override.get_value_element_as_str() if isinstance(value, (list, dict)) else value
    return parsed


def format_table(table: pd.DataFrame, columns: list[str] | None = None) -> str:
    """The table as plain text, with the overrides every job shares pulled out into one line above it.
    ``columns``: fnmatch patterns (``["filter.*", "f1_*"]``) of the columns to show besides
    ``subdir`` and ``status``; None shows them all."""
    lines = [f"{len(table)} job(s), {int((table['status'] == 'failed').sum())} failed"]
    constant = [c for c in table.attrs.get("overrides", []) if len(table) > 1 and table[c].map(repr).nunique() == 1]
    if constant:
        lines.append("in every job: " + ", ".join(f"{c}={table[c].iloc[0]}" for c in constant))
    shown = table.drop(columns=constant)
    if columns is not None:
        shown = shown[[c for c in shown.columns
                       if c in ("subdir", "status") or any(fnmatch.fnmatchcase(c, p) for p in columns)]]
    lines.append(shown.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="-"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mrg_pipeline.api", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    sweep_parser = commands.add_parser("sweep", help="tabulate a Hydra multirun dir: overrides, metrics, timings")
    sweep_parser.add_argument("dir", type=Path, help="the multirun dir, e.g. runs/multirun/<date>/<time>")
    sweep_parser.add_argument("--csv", nargs="?", const="", default=None, metavar="PATH",
                              help="also write the table as CSV (default PATH: DIR/sweep.csv)")
    sweep_parser.add_argument("--columns", metavar="PATTERNS",
                              help="comma-separated fnmatch patterns of the columns to print, e.g. 'filter.*,f1_*' "
                                   "(the CSV keeps them all)")
    args = parser.parse_args(argv)
    try:
        table = Sweep(args.dir).table()
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(table, args.columns.split(",") if args.columns else None))
    if args.csv is not None:
        path = Path(args.csv) if args.csv else args.dir / "sweep.csv"
        table.to_csv(path, index=False)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
