"""Each stage's cost as the scan grows and as the cell grows (on demand: ``--benchmarks``).

Three separate axes, every other one held fixed, each workload a whole pipeline run from files
(the contract command's path, cache off so every stage computes):

- points: the 4-UR10 demo cell's scan subsampled to 50 000 ... 400 000 points;
- robots: demo cells of 1, 2, 4 and 8 UR10s, each scan subsampled to 200 000 points;
- hypotheses: the 4-UR10 cell at 200 000 points with the estimator keeping 32 ... 256 hypotheses.

Each stage's CPU seconds (process time, threads included: the machine is shared, and CPU time is
what a stage costs whatever else runs) and wall seconds go to pytest-benchmark's extra_info and,
one JSON line per workload, to ``$MRG_SCALING_OUT`` (default ``runs/benchmarks/scaling.jsonl``);
``scripts/plot_scaling.py`` draws them (docs/img/scaling.png). Run alone:
``pytest tests/benchmarks/test_bench_scaling.py --benchmarks -s``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from mrg_pipeline import runner
from mrg_pipeline.cli import execute

from .test_bench_pipeline import demo_config

POINTS = (50_000, 100_000, 200_000, 400_000)
ROBOTS = (1, 2, 4, 8)
HYPOTHESES = (32, 64, 128, 256)
FIXED_POINTS = 200_000


def _out_path() -> Path:
    return Path(os.environ.get("MRG_SCALING_OUT", "runs/benchmarks/scaling.jsonl"))


def _write_ply(path: Path, points: np.ndarray) -> None:
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    path.write_bytes(header + np.ascontiguousarray(points, np.float32).tobytes())


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    """(root, cell(robots) -> (scan points (N, 3) float32, model STL path)): demo cells, each built
    once, when a workload first needs it (``-k points`` builds only the 4-robot cell)."""
    import trimesh

    from plugins.synth.demo import DemoConfig, make_demo_scene

    root = tmp_path_factory.mktemp("scaling")
    made: dict[int, tuple[np.ndarray, Path]] = {}

    def cell(robots: int) -> tuple[np.ndarray, Path]:
        if robots not in made:
            demo = make_demo_scene(DemoConfig(n_instances=robots))
            model = root / "ur10.stl"
            if not model.exists():
                trimesh.Trimesh(demo.model_vertices, demo.model_faces).export(model)
            made[robots] = (demo.scene_points.astype(np.float32), model)
        return made[robots]

    return root, cell


def _subsample(points: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    if count >= len(points):
        return points
    return points[np.sort(np.random.default_rng(seed).choice(len(points), count, replace=False))]


_MEASURED: dict[tuple, dict] = {}  # the workload shared by all three axes runs once


def _run(benchmark, monkeypatch, tmp_path, root, points, model, axis, value, *overrides, workload=()):
    if workload in _MEASURED:
        line = {**_MEASURED[workload], "axis": axis, "value": value}
        benchmark.extra_info.update(line)
        benchmark.pedantic(lambda: None, rounds=1, iterations=1)
        with _out_path().open("a") as stream:
            stream.write(json.dumps(line) + "\n")
        return
    scene = root / f"scan_{axis}_{value}.ply"
    _write_ply(scene, points)
    config = demo_config(tmp_path / "cache", "cache.enabled=false", f"input.scene={scene}", f"input.model={model}",
                         *overrides)
    cpu: dict[str, float] = {}
    call = runner._call

    def timed(node, inputs):
        started = time.process_time()
        try:
            return call(node, inputs)
        finally:
            cpu[node.name] = time.process_time() - started

    monkeypatch.setattr(runner, "_call", timed)
    result = benchmark.pedantic(lambda: execute(config, tmp_path / "run"), rounds=1, iterations=1)
    line = {"axis": axis, "value": value, "points": len(points),
            "instances": len(json.loads((tmp_path / "run" / "instances.json").read_text())["instances"]),
            "cpu_seconds": {name: round(seconds, 3) for name, seconds in cpu.items()},
            "wall_seconds": {name: round(r.seconds, 3) for name, r in result.records.items()},
            "total_wall_seconds": round(result.total_seconds, 3)}
    benchmark.extra_info.update(line)
    _MEASURED[workload] = line
    out = _out_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("a") as stream:
        stream.write(json.dumps(line) + "\n")
    print("SCALING", json.dumps(line))
    assert set(cpu) >= {"preprocess", "estimator", "filter"}


@pytest.mark.parametrize("count", POINTS)
def test_points(benchmark, monkeypatch, tmp_path, cells, count):
    root, cell = cells
    points, model = cell(4)
    _run(benchmark, monkeypatch, tmp_path, root, _subsample(points, count), model, "points", count,
         workload=(4, count, 256))


@pytest.mark.parametrize("robots", ROBOTS)
def test_robots(benchmark, monkeypatch, tmp_path, cells, robots):
    root, cell = cells
    points, model = cell(robots)
    _run(benchmark, monkeypatch, tmp_path, root, _subsample(points, FIXED_POINTS), model, "robots", robots,
         workload=(robots, FIXED_POINTS, 256))


@pytest.mark.parametrize("hypotheses", HYPOTHESES)
def test_hypotheses(benchmark, monkeypatch, tmp_path, cells, hypotheses):
    root, cell = cells
    points, model = cell(4)
    _run(benchmark, monkeypatch, tmp_path, root, _subsample(points, FIXED_POINTS), model, "hypotheses",
         hypotheses, f"estimator.num_hypotheses={hypotheses}", workload=(4, FIXED_POINTS, hypotheses))
