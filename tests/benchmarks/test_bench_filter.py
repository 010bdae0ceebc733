"""filter_optimize's cost against the number of hypotheses (on demand: ``--benchmarks``).

One fixed workload, the ray-cast six-robot cell of tests/plugins/filter/test_pose_bias.py (two
stations, 1 cm voxel export), with the six true hypotheses plus weak ones: placements of the model
on random floor spots, as an estimator's low-score hypotheses are. A filter whose cost is bounded by
its output grows little from 8 to 256 hypotheses. Figures go to docs/BENCHMARKS.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import InstanceHypotheses
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize

from ..plugins.filter.test_pose_bias import tls_cell  # noqa: F401  (the fixture)


def _hypotheses(starts: np.ndarray, count: int) -> InstanceHypotheses:
    rng = np.random.default_rng(11)
    weak = [make_transform(yaw_rotation(rng.uniform(-np.pi, np.pi)), (rng.uniform(-1.0, 5.0), rng.uniform(-1.5, 4.0), 0.0))
            for _ in range(max(count - len(starts), 0))]
    transforms = np.concatenate([starts, np.array(weak).reshape(-1, 4, 4)])[:count]
    scores = np.r_[np.ones(len(starts)), np.full(len(transforms) - len(starts), 0.1)][: len(transforms)]
    return InstanceHypotheses(transforms, scores, np.full(len(transforms), 50))


@pytest.mark.parametrize("count", [8, 64, 256])
def test_filter_optimize(benchmark, tls_cell, count):  # noqa: F811
    clouds, poses, starts = tls_cell
    hypotheses = _hypotheses(starts, count)

    def run():
        return filter_optimize(FilterOptimizeConfig(), hypotheses=hypotheses, model=clouds["model_coarse"],
                               scene=clouds["scene_coarse"], model_fine=clouds["model_fine"],
                               scene_fine=clouds["scene_fine"])["registrations"]

    found = benchmark.pedantic(run, rounds=3, iterations=1)
    benchmark.extra_info["found"] = len(found)
    assert len(found) == len(poses)
