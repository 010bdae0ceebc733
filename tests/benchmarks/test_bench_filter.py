"""filter_optimize's cost against the number of hypotheses (on demand: ``--benchmarks``).

The workloads (``filter_workload.py``): the ray-cast six-robot cell of
tests/plugins/filter/test_pose_bias.py with 32, 64, 128 and 256 hypotheses, the six robots'
own and, beyond them, second fits of those robots and floor placements. Each count in this
process (pytest-benchmark), and, with ``MRG_BENCH_BASELINE=<an older checkout>``, old against
new: each round a fresh process per checkout, the two alternating (which goes first alternates
too), timing one call per count after a warm-up; the medians and their ratio go to extra_info
and stdout. Run: ``pytest tests/benchmarks/test_bench_filter.py --benchmarks -s``. Figures go to
docs/BENCHMARKS.md.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ..plugins.filter.test_pose_bias import tls_cell  # noqa: F401  (the fixture)
from .filter_workload import COUNTS, load_workload, run_filter, save_workload
from .old_new import old_new_summary

ROOT = Path(__file__).resolve().parents[2]
ROUNDS = 5


@pytest.fixture(scope="module")
def workload(tls_cell, tmp_path_factory) -> Path:  # noqa: F811
    clouds, _, starts = tls_cell
    path = tmp_path_factory.mktemp("filter") / "workload.npz"
    save_workload(path, clouds, starts)
    return path


@pytest.mark.parametrize("count", COUNTS)
def test_filter_optimize(benchmark, workload, tls_cell, count):  # noqa: F811
    clouds, hypotheses = load_workload(workload)
    found = benchmark.pedantic(lambda: run_filter(clouds, hypotheses[count]), rounds=3, iterations=1)
    benchmark.extra_info["found"] = len(found)
    assert len(found) == len(tls_cell[1])


def _worker(tree: Path, workload: Path) -> dict:
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, str(ROOT / "tests" / "benchmarks" / "filter_workload.py"), str(workload)],
                          cwd=tree, env=environment, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not os.environ.get("MRG_BENCH_BASELINE"), reason="set MRG_BENCH_BASELINE to an older checkout")
def test_old_against_new(benchmark, workload):
    trees = {"old": Path(os.environ["MRG_BENCH_BASELINE"]).resolve(), "new": ROOT}
    runs = {name: [] for name in trees}
    turn = [0]

    def alternate():
        names = list(trees) if turn[0] % 2 == 0 else list(trees)[::-1]
        turn[0] += 1
        for name in names:
            runs[name].append(_worker(trees[name], workload))

    benchmark.pedantic(alternate, rounds=ROUNDS, iterations=1)
    summary = old_new_summary(runs)
    benchmark.extra_info.update(summary)
    print("FILTER", json.dumps(summary))
    for count in COUNTS:
        assert summary[f"found_{count}"]["new"] == summary[f"found_{count}"]["old"]
