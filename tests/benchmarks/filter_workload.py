"""The fixed workloads of test_bench_filter.py, and a worker that times filter_optimize on them.

The cell: the ray-cast six-robot cell of tests/plugins/filter/test_pose_bias.py (two stations,
1 cm voxel export). A workload of H hypotheses: the six robots 3 cm / 2 degrees off, then, in
turn, a second fit of one of them (turned 75-180 degrees about its base and shifted up to 3 cm:
too far for the first suppression, on that robot's base and column, as an estimator's weaker
hypotheses of one robot are) and a placement on a random floor spot. A filter whose cost follows
its output grows little with H.

Run as a script (``python tests/benchmarks/filter_workload.py WORKLOAD.npz`` with the checkout
to time first on PYTHONPATH), it times filter_optimize at the defaults on every workload of the
file (one warm-up call, then CPU and wall seconds of one call each) in a fresh process and prints
one JSON line. Only the artefacts' and the stage's public signatures are used, so an older
checkout runs it too.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

COUNTS = (32, 64, 128, 256)
CLOUDS = ("model_coarse", "scene_coarse", "model_fine", "scene_fine")


def workload_hypotheses(starts: np.ndarray, count: int, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """(count, 4, 4) transforms and (count,) scores: ``starts`` (J, 4, 4) first (score 1), then
    second fits of them and floor placements alternating (scores falling from 0.5)."""
    from mrg_pipeline.geometry import make_transform, yaw_rotation

    rng = np.random.default_rng(seed)
    weak = []
    for k in range(max(count - len(starts), 0)):
        if k % 2 == 0:
            turn = np.radians(rng.uniform(75.0, 180.0)) * rng.choice([-1.0, 1.0])
            weak.append(starts[(k // 2) % len(starts)] @ make_transform(yaw_rotation(turn),
                                                                         np.r_[rng.uniform(-0.03, 0.03, 2), 0.0]))
        else:
            weak.append(make_transform(yaw_rotation(rng.uniform(-np.pi, np.pi)),
                                       (rng.uniform(-1.0, 5.0), rng.uniform(-1.5, 4.0), 0.0)))
    transforms = np.concatenate([starts, np.array(weak).reshape(-1, 4, 4)])[:count]
    scores = np.r_[np.ones(len(starts)), np.linspace(0.5, 0.1, max(len(transforms) - len(starts), 0))][:len(transforms)]
    return transforms, scores


def save_workload(path: Path, clouds: dict, starts: np.ndarray, counts=COUNTS) -> None:
    """The preprocessed cell's clouds and one hypothesis set per count, as .npz."""
    arrays = {}
    for name in CLOUDS:
        cloud = clouds[name]
        arrays[f"{name}_points"], arrays[f"{name}_origin"] = cloud.points, cloud.origin
        if cloud.normals is not None:
            arrays[f"{name}_normals"] = cloud.normals
    for count in counts:
        arrays[f"transforms_{count}"], arrays[f"scores_{count}"] = workload_hypotheses(starts, count)
    np.savez(path, counts=np.asarray(counts), **arrays)


def load_workload(path: Path) -> tuple[dict, dict]:
    """(the four clouds as PointCloud, {count: InstanceHypotheses})."""
    from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud

    data = np.load(path)
    clouds = {name: PointCloud(data[f"{name}_points"], data[f"{name}_normals"] if f"{name}_normals" in data else None,
                               origin=data[f"{name}_origin"]) for name in CLOUDS}
    hypotheses = {int(count): InstanceHypotheses(data[f"transforms_{count}"], data[f"scores_{count}"],
                                                 np.full(len(data[f"scores_{count}"]), 50))
                  for count in data["counts"]}
    return clouds, hypotheses


def run_filter(clouds: dict, hypotheses):
    from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize

    return filter_optimize(FilterOptimizeConfig(), hypotheses=hypotheses, model=clouds["model_coarse"],
                           scene=clouds["scene_coarse"], model_fine=clouds["model_fine"],
                           scene_fine=clouds["scene_fine"])["registrations"]


def main(workload: str) -> None:
    clouds, hypotheses = load_workload(Path(workload))
    run_filter(clouds, hypotheses[min(hypotheses)])  # warm-up: imports, first allocations
    seconds = {}
    for count, one in hypotheses.items():
        wall, cpu = time.perf_counter(), time.process_time()
        found = run_filter(clouds, one)
        seconds[f"cpu_{count}"] = round(time.process_time() - cpu, 3)
        seconds[f"wall_{count}"] = round(time.perf_counter() - wall, 3)
        seconds[f"found_{count}"] = len(found)
    print(json.dumps(seconds))


if __name__ == "__main__":
    main(sys.argv[1])
