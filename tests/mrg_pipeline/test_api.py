"""The sweep API on a fake multirun dir whose files follow what cli.py and Hydra write."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from mrg_pipeline.api import Run, Sweep, main, parse_overrides


def _stages(statuses: dict[str, str]) -> list[dict]:
    # As RunResult.manifest(): compute_seconds is None for a stage neither run nor cached.
    return [{"name": name, "stage": f"{name}_stage@1", "key": f"{name}-key", "status": status,
             "seconds": 0.5, "compute_seconds": None if status == "skipped" else 2.0}
            for name, status in statuses.items()]


def _job(sweep: Path, subdir: str, overrides: list[str], manifest: dict | None = None,
         metrics: dict | None = None) -> Path:
    job = sweep / subdir
    (job / ".hydra").mkdir(parents=True)
    # Hydra writes overrides.yaml as a YAML list of the job's override strings, bools as Python spells them.
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {line}\n" for line in overrides))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=False))
    if manifest is not None:
        (job / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return job


METRICS = {"n_gt": 3, "n_pred": 3, "recall_o2o": 1.0, "precision_o2o": 1.0, "f1_o2o": 1.0, "successes_o2o": 3,
           "mean_re_deg": 0.4, "mean_te_m": None}


@pytest.fixture
def sweep(tmp_path) -> Path:
    """Jobs 0 and 1 finished (1 without ground truth), job 2 failed before writing anything, and a
    job 10 to check the order; Hydra's multirun.yaml sits beside them."""
    root = tmp_path / "multirun" / "2026-12-13" / "15-00-00"
    root.mkdir(parents=True)
    (root / "multirun.yaml").write_text("hydra: {}\n")
    common = ["cache.dir=/tmp/cache", "progress=False"]
    manifest = {"cache_dir": str(tmp_path / "cache"), "total_seconds": 3.25,
                "stages": _stages({"input": "cached", "filter": "ran", "report": "skipped"})}
    _job(root, "0", [*common, "filter.theta=0.6", "+experiment=fast"], manifest, METRICS)
    _job(root, "1", [*common, "filter.theta=0.7", "+experiment=fast"], manifest)
    _job(root, "2", [*common, "filter.theta=0.9", "+experiment=fast"])
    _job(root, "10", [*common, "filter.theta=1", "+experiment=fast"], manifest, {**METRICS, "recall_o2o": 0.5})
    return root


def test_table_has_one_row_per_job_with_overrides_metrics_and_timings(sweep):
    table = Sweep(sweep).table()
    assert list(table["subdir"]) == ["0", "1", "2", "10"]
    assert list(table["status"]) == ["ok", "no metrics", "failed", "ok"]
    assert list(table["filter.theta"]) == [0.6, 0.7, 0.9, 1.0]
    assert list(table["experiment"]) == ["fast"] * 4 and list(table["progress"]) == [False] * 4
    assert table.attrs["overrides"] == ["cache.dir", "progress", "filter.theta", "experiment"]
    first = table.iloc[0]
    assert first["recall_o2o"] == 1.0 and first["n_gt"] == 3 and math.isnan(first["mean_te_m"])
    assert table.iloc[3]["recall_o2o"] == 0.5
    assert table[["recall_o2o", "f1_o2o"]].iloc[1:3].isna().all().all()
    assert first["seconds"] == 3.25 and first["compute_seconds"] == 4.0
    assert first["stages_ran"] == 1 and first["cache_hits"] == 1
    assert table.iloc[2][["seconds", "compute_seconds", "cache_hits"]].isna().all()


def test_runs_are_the_finished_jobs(sweep):
    runs = Sweep(sweep).runs()
    assert [r.run_dir.name for r in runs] == ["0", "1", "10"]
    assert all(isinstance(r, Run) for r in runs)
    assert runs[0].entry("filter").name == "filter-key.mcap"


def test_not_a_sweep_dir_says_what_to_pass(sweep):
    with pytest.raises(FileNotFoundError, match="single run dir: use Run"):
        Sweep(sweep / "0")
    with pytest.raises(FileNotFoundError, match="<date>/<time>"):
        Sweep(sweep.parent)


def test_overrides_are_typed_by_hydras_grammar():
    assert parse_overrides(["a=0.7", "b='0.7'", "c=null", "++d.e=[1, 2]", "estimator@x=ransac", "~f"]) == {
        "a": 0.7, "b": "0.7", "c": None, "d.e": "[1,2]", "estimator@x": "ransac", "f": None}


def test_metric_clashing_with_an_override_is_prefixed(tmp_path):
    _job(tmp_path, "0", ["n_gt=3"], {"cache_dir": None, "total_seconds": 1.0, "stages": []}, {"n_gt": 4})
    table = Sweep(tmp_path).table()
    assert table.iloc[0]["n_gt"] == 3 and table.iloc[0]["metrics.n_gt"] == 4.0


def test_command_prints_the_table_and_writes_csv(sweep, capsys):
    assert main(["sweep", str(sweep), "--csv"]) == 0
    out = capsys.readouterr().out
    assert "4 job(s), 1 failed" in out
    assert "in every job: cache.dir=/tmp/cache, progress=False, experiment=fast" in out
    header = next(line for line in out.splitlines() if "subdir" in line).split()
    assert header[:3] == ["subdir", "status", "filter.theta"] and "cache.dir" not in header
    import pandas as pd

    written = pd.read_csv(sweep / "sweep.csv")
    assert len(written) == 4 and "cache.dir" in written.columns and written["recall_o2o"].iloc[3] == 0.5


def test_command_prints_only_the_columns_asked_for(sweep, capsys):
    assert main(["sweep", str(sweep), "--columns", "filter.*,f1_*"]) == 0
    header = next(line for line in capsys.readouterr().out.splitlines() if "subdir" in line).split()
    assert header == ["subdir", "status", "filter.theta", "f1_o2o"]
    assert not (sweep / "sweep.csv").exists()


def test_command_on_a_missing_dir_is_one_line(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.startswith("error: sweep dir")
