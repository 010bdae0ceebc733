"""export_sim and report alone on a fixed workload (on demand: ``--benchmarks``).

The workload (``export_workload.py``): the 4-UR10 demo cell subsampled to 100 000 points, its
ground-truth poses as the registrations, 5 000 correspondence lines. Each stage in this process
(pytest-benchmark, CPU time in extra_info), and, with ``MRG_BENCH_BASELINE=<an older checkout>``,
old against new: each round a fresh process per checkout, the two alternating, timing both
stages' first call (what one run pays) and a second one; the medians and their ratio go to
extra_info and stdout. Run: ``pytest tests/benchmarks/test_bench_export.py --benchmarks -s``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from mrg_pipeline.cache import Cache, active_cache

from .export_workload import build_workload, stage_inputs
from .old_new import old_new_summary, run_worker

ROOT = Path(__file__).resolve().parents[2]
ROUNDS = 5


@pytest.fixture(scope="module")
def workload(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("export") / "workload.npz"
    build_workload(path)
    return path


def _timed(benchmark, call, rounds=3):
    cpu = []

    def once():
        started = time.process_time()
        call()
        cpu.append(time.process_time() - started)

    once()  # imports and the memo's first entry: the same for every round after it
    benchmark.pedantic(once, rounds=rounds, iterations=1)
    benchmark.extra_info["cpu_seconds"] = [round(s, 3) for s in cpu[1:]]


def test_export_sim(benchmark, workload, tmp_path):
    from plugins.export.sim import ExportSimConfig, export_sim

    sim_inputs, _ = stage_inputs(workload)
    with active_cache(Cache(tmp_path / "cache")):
        _timed(benchmark, lambda: export_sim(ExportSimConfig(), **sim_inputs))


def test_report(benchmark, workload):
    from plugins.export.report import ReportConfig, report

    _, report_inputs = stage_inputs(workload)
    _timed(benchmark, lambda: report(ReportConfig(), **report_inputs))


def _worker(tree: Path, workload: Path, cache_dir: Path) -> dict:
    return run_worker("export_workload.py", tree, str(workload), str(cache_dir))


@pytest.mark.skipif(not os.environ.get("MRG_BENCH_BASELINE"), reason="set MRG_BENCH_BASELINE to an older checkout")
def test_old_against_new(benchmark, workload, tmp_path):
    trees = {"old": Path(os.environ["MRG_BENCH_BASELINE"]).resolve(), "new": ROOT}
    for name, tree in trees.items():  # warm-up: the file cache, and a memo entry where the code keeps one
        _worker(tree, workload, tmp_path / name)
    runs = {name: [] for name in trees}

    def alternate():
        for name, tree in trees.items():
            runs[name].append(_worker(tree, workload, tmp_path / name))

    benchmark.pedantic(alternate, rounds=ROUNDS, iterations=1)
    summary = old_new_summary(runs)
    benchmark.extra_info.update(summary)
    print("EXPORT", json.dumps(summary))
