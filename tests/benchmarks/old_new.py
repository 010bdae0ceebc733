"""What the old-against-new benchmarks share: a worker script run in a fresh process per checkout,
the checkouts alternating round by round, and the per-measure medians of their rounds."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def old_new_summary(runs: dict[str, list[dict[str, float]]]) -> dict[str, dict]:
    """runs: {"old": [round measures], "new": [...]} -> {measure: {"old", "new" medians, "ratio" new / old}}."""
    summary = {}
    for key in runs["new"][0]:
        old, new = (statistics.median(r[key] for r in runs[name]) for name in ("old", "new"))
        summary[key] = {"old": old, "new": new, "ratio": round(new / old, 3) if old else None}
    return summary


def run_worker(script: str, tree: Path, *arguments: str, environment: dict | None = None) -> dict:
    """The last stdout line (JSON) of ``tests/benchmarks/<script>`` (this checkout's copy) run with
    ``tree``'s code on PYTHONPATH and ``tree`` as the working directory."""
    env = {**os.environ, **(environment or {}), "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, str(ROOT / "tests" / "benchmarks" / script), *arguments],
                          cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def alternate_old_new(benchmark, script: str, arguments: list[str], rounds: int,
                      environment: dict | None = None) -> dict[str, dict]:
    """Time ``script`` in the checkout named by MRG_BENCH_BASELINE ("old") and this one ("new"),
    a fresh process each, ``rounds`` rounds with the order alternating (pytest-benchmark times
    the rounds); returns :func:`old_new_summary` of the workers' measures."""
    trees = {"old": Path(os.environ["MRG_BENCH_BASELINE"]).resolve(), "new": ROOT}
    runs = {name: [] for name in trees}
    turn = [0]

    def alternate():
        names = list(trees) if turn[0] % 2 == 0 else list(trees)[::-1]
        turn[0] += 1
        for name in names:
            runs[name].append(run_worker(script, trees[name], *arguments, environment=environment))

    benchmark.pedantic(alternate, rounds=rounds, iterations=1)
    return old_new_summary(runs)
