"""Two toy stages for the tests that interrupt or kill a run while a stage runs (test_faults,
test_reliability): ``<prefix>make`` draws a cloud of ``count`` points, ``<prefix>slow`` writes
``marker`` (so the test knows it started), sleeps ``pause`` seconds and doubles the cloud.

The tests run them in a child process, whose script puts this folder on ``sys.path`` and calls
:func:`register`."""

from __future__ import annotations

import time
from dataclasses import dataclass, make_dataclass
from pathlib import Path

import numpy as np

from mrg_pipeline.artefacts import PointCloud
from mrg_pipeline.registry import Registry, non_key, stage


@dataclass
class SlowConfig:
    pause: float = non_key(0.0)
    marker: str = non_key("")


def register(registry: Registry | None = None, prefix: str = "", count: int = 1000) -> None:
    """Register ``<prefix>make`` (``count`` points by default) and ``<prefix>slow`` in ``registry``
    (None: the engine's)."""
    make_config = make_dataclass("MakeConfig", [("count", int, count)])

    @stage(f"{prefix}make", version="1", inputs={}, outputs={"cloud": PointCloud}, config=make_config,
           registry=registry)
    def make(config):
        return {"cloud": PointCloud(np.random.default_rng(0).normal(size=(config.count, 3)))}

    @stage(f"{prefix}slow", version="1", inputs={"cloud": PointCloud}, outputs={"cloud": PointCloud},
           config=SlowConfig, registry=registry)
    def slow(config, cloud):
        if config.marker:
            Path(config.marker).write_text("started")
        time.sleep(config.pause)
        return {"cloud": PointCloud(cloud.points * 2.0)}
