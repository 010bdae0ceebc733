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
from pathlib import Path

import pytest

from ..plugins.filter.test_pose_bias import tls_cell  # noqa: F401  (the fixture)
from .filter_workload import COUNTS, load_workload, run_filter, save_workload
from .old_new import alternate_old_new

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


@pytest.mark.skipif(not os.environ.get("MRG_BENCH_BASELINE"), reason="set MRG_BENCH_BASELINE to an older checkout")
def test_old_against_new(benchmark, workload):
    summary = alternate_old_new(benchmark, "filter_workload.py", [str(workload)], ROUNDS)
    benchmark.extra_info.update(summary)
    print("FILTER", json.dumps(summary))
    for count in COUNTS:
        assert summary[f"found_{count}"]["new"] == summary[f"found_{count}"]["old"]
