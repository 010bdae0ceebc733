"""preprocess and articulate on fixed workloads, and old against new (on demand: ``--benchmarks``).

The workloads (``stage_workload.py``): the default demo cell's raw scan for preprocess, six
synthetic UR10 scans for articulate. Each stage in this process (pytest-benchmark), and, with
``MRG_BENCH_BASELINE=<an older checkout>``, old against new: each round a fresh process per
checkout, the two alternating (which goes first alternates too); the medians and their ratio go
to extra_info and stdout, and the two checkouts' outputs must agree (checksum). Run:
``MRG_BENCH_BASELINE=../old pytest tests/benchmarks/test_bench_stages.py --benchmarks -s``.
Figures go to docs/BENCHMARKS.md.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from .old_new import alternate_old_new
from .stage_workload import SCANS, run_articulate, run_preprocess, save_workload

ROUNDS = 5


@pytest.fixture(scope="module")
def workload(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("stages") / "workload.npz"
    save_workload(path)
    return path


def test_preprocess_demo_cell(benchmark, workload):
    data = dict(np.load(workload))
    clouds = benchmark.pedantic(lambda: run_preprocess(data), rounds=3, iterations=1)
    assert len(clouds["scene_fine"]) > len(clouds["scene_coarse"]) > 0


def test_articulate_ur10_scans(benchmark, workload):
    from tests.plugins.articulate.scans import ur10_model

    data, model = dict(np.load(workload)), ur10_model()
    out = benchmark.pedantic(lambda: [run_articulate(data, model, k) for k in range(SCANS)], rounds=2, iterations=1)
    assert all(one["articulations"].fitted[0] for one in out)


@pytest.mark.skipif(not os.environ.get("MRG_BENCH_BASELINE"), reason="set MRG_BENCH_BASELINE to an older checkout")
def test_old_against_new(benchmark, workload):
    summary = alternate_old_new(benchmark, "stage_workload.py", [str(workload)], ROUNDS,
                                environment={"OMP_NUM_THREADS": "1"})
    benchmark.extra_info.update(summary)
    print("STAGES", json.dumps(summary))
    assert summary["checksum"]["new"] == pytest.approx(summary["checksum"]["old"], rel=1e-9)
