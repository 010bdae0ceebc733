"""pytest-benchmark workloads (on demand: ``pytest tests/benchmarks --benchmarks``).

The demo end to end with the cache off (every stage computed), and a run that is a
cache hit for every stage (the engine's overhead: keys, file hashes, reading the
leaves' entries, writing the run dir). Figures go into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import itertools

import pytest
from hydra import compose, initialize_config_dir

from mrg_pipeline.cli import execute
from mrg_pipeline.config import conf_dir, register_schemas


def demo_config(cache_dir, *overrides):
    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("config", overrides=[f"cache.dir={cache_dir}", "progress=false", *overrides])


def test_demo_end_to_end_cold(benchmark, tmp_path):
    """The default demo, every stage computed (cache off), demo cell generation included."""
    config = demo_config(tmp_path / "cache", "cache.enabled=false")
    runs = itertools.count()
    result = benchmark.pedantic(lambda: execute(config, tmp_path / f"run{next(runs)}"), rounds=2, iterations=1)
    benchmark.extra_info["stage_seconds"] = {r.name: round(r.seconds, 3) for r in result.records.values()}


def test_demo_all_cached(benchmark, tmp_path):
    """Overhead of a run in which every stage is a cache hit."""
    config = demo_config(tmp_path / "cache")
    execute(config, tmp_path / "warmup")
    runs = itertools.count()
    result = benchmark.pedantic(lambda: execute(config, tmp_path / f"run{next(runs)}"), rounds=5, iterations=1)
    assert all(r.status == "cached" for r in result.records.values())


@pytest.mark.parametrize("theta", [0.7])
def test_demo_theta_change(benchmark, tmp_path, theta):
    """A sweep step: only filter/optimize and what follows it recompute."""
    execute(demo_config(tmp_path / "cache"), tmp_path / "warmup")
    runs = itertools.count()

    def step():
        # A fresh θ each round so filter/optimize really runs every time.
        return execute(demo_config(tmp_path / "cache", f"filter.theta={theta + 0.01 * next(runs)}"),
                       tmp_path / f"run{next(runs)}")

    result = benchmark.pedantic(step, rounds=3, iterations=1)
    assert result.records["filter"].status == "ran"
