"""Each stage's compute seconds per scene on a benchmark split (median, p90, max), read back from the
cache records of a benchmark run (run the benchmark first, or this computes the stages).

    PYTHONPATH=. .venv/bin/python scripts/stage_seconds.py +dataset@benchmark.dataset=generality_train \
        benchmark.split=val benchmark.dataset.n_scenes=300

Extra arguments are Hydra overrides of ``+experiment=benchmark``. The seconds are those of the run
that filled the cache (its machine and load), not of this one.
"""

from __future__ import annotations

import collections
import sys

import numpy as np
from hydra import compose, initialize_config_dir

from mrg_pipeline.cache import Cache
from mrg_pipeline.cli import resolve_cache_dir
from mrg_pipeline.config import conf_dir, register_schemas
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.runner import run_pipeline
from plugins.benchmark.benchmark import benchmark_config, metrics_subgraph, scene_config, synthetic_scenes


def main(overrides: list[str]) -> None:
    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=benchmark", "progress=false", *overrides])
    bench = benchmark_config(cfg.benchmark)
    cache = Cache(resolve_cache_dir(cfg.cache.dir))
    scenes, _ = synthetic_scenes(bench, cache.directory, progress=False)
    if bench.max_scenes > 0:
        scenes = scenes[: bench.max_scenes]
    seconds: dict[str, list[float]] = collections.defaultdict(list)
    totals = []
    for scene in scenes:
        entries, _ = metrics_subgraph(scene_config(cfg, bench.input_node, scene))
        pipeline = build_pipeline(entries)
        result = run_pipeline(pipeline, cache, requested=list(pipeline.nodes), progress=False)
        total = 0.0
        for name in pipeline.nodes:
            value = result.records[name].compute_seconds
            if value is not None:
                seconds[name].append(value)
                total += value
        totals.append(total)
    print(f"{len(scenes)} scenes; compute seconds per scene (cache records)")
    print("| stage | median | p90 | max |")
    print("|---|---|---|---|")
    for name, values in [*seconds.items(), ("all stages", totals)]:
        v = np.asarray(values)
        print(f"| {name} | {np.median(v):.2f} | {np.percentile(v, 90):.2f} | {v.max():.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
