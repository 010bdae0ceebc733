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

from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.runner import run_pipeline
from plugins.benchmark.benchmark import metrics_subgraph, scene_config
from plugins.benchmark.split import open_split


def main(overrides: list[str]) -> None:
    split = open_split(overrides)
    cache, scenes = split.cache, split.scenes
    seconds: dict[str, list[float]] = collections.defaultdict(list)
    totals = []
    for scene in scenes:
        entries, _ = metrics_subgraph(scene_config(split.cfg, split.bench.input_node, scene))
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
