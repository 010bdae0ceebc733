"""Articulate: joint angle errors and seconds per instance on synthetic UR10 scans (on demand, --benchmarks).

Each scan is one UR10 (example-robot-data) at a random configuration around its home pose
(+-0.35 rad per joint, wrists +-0.7), scanned from two stations with 2 mm range noise on a floor,
its registration 3 cm / 2 deg off (tests/plugins/articulate/scans.py). The joints scored are
those whose link holds >= 200 scan points (the issue's rule). Run it alone, one thread:
``OMP_NUM_THREADS=1 pytest tests/benchmarks/test_bench_articulate.py --benchmarks -s``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud, Registrations
from plugins.articulate.articulate import ArticulateConfig, articulate
from plugins.io.urdf import read_urdf_kinematics
from plugins.synth.robots import BUILTIN_ROBOTS, resolve_urdf

from ..plugins.articulate.scans import UR10_HOME, model_cloud, scan_robot

SCANS = 20


@pytest.fixture(scope="module")
def ur10():
    return read_urdf_kinematics(str(resolve_urdf(BUILTIN_ROBOTS["ur10"])), joints=UR10_HOME, name="ur10")


# the default, and the fit from the rigid registration alone (no levelled start, no second search
# of a joint left at its range's edge): what those two cost and give
CONFIGS = {"default": ArticulateConfig(), "one start": ArticulateConfig(level_start_deg=0.0, search_range_max=0.0)}


def _one(model, seed, config):
    scan = scan_robot(model, np.random.default_rng(seed))
    registrations = Registrations(scan.prior[None], [1.0], [1.0], [0.0], [1])
    started = time.process_time()
    out = articulate(config, registrations, model, [PointCloud(scan.points, normals=scan.normals)])
    seconds = time.process_time() - started
    found = out["articulations"]
    points = np.bincount(scan.labels[scan.labels >= 0], minlength=len(model.link_names))
    observed = points[model.joint_child[model.actuated]] >= 200
    error = np.rad2deg(np.abs(found.joints[0] - scan.q))
    translation = (np.linalg.norm(scan.prior[:3, 3] - scan.pose[:3, 3]),
                   np.linalg.norm(out["registrations"].transforms[0][:3, 3] - scan.pose[:3, 3]))
    return error, observed, seconds, translation, bool(found.fitted[0])


@pytest.mark.parametrize("name", list(CONFIGS))
def test_joint_errors_and_seconds_per_instance(ur10, benchmark, name):
    config = CONFIGS[name]
    rows = [_one(ur10, seed, config) for seed in range(SCANS)]
    errors = np.concatenate([e[o] for e, o, *_ in rows])
    seconds = np.array([r[2] for r in rows])
    names = [ur10.joint_names[j] for j in ur10.actuated]
    per_joint = {n: np.round(np.median([e[k] for e, o, *_ in rows if o[k]]), 2) if any(o[k] for _, o, *_ in rows)
                 else None for k, n in enumerate(names)}
    print(f"\n{name}: {SCANS} scans, {len(errors)} joints with >= 200 points: median {np.median(errors):.2f} deg, "
          f"p90 {np.percentile(errors, 90):.2f} deg, max {errors.max():.2f} deg; fitted {sum(r[4] for r in rows)}/"
          f"{SCANS}; CPU s per instance mean {seconds.mean():.2f}, max {seconds.max():.2f}; base translation "
          f"error median {np.median([r[3][0] for r in rows]) * 100:.1f} -> "
          f"{np.median([r[3][1] for r in rows]) * 100:.2f} cm")
    print("median error per joint (deg):", per_joint)
    # the benchmark's own timing: the stage on one scan, the scan made beforehand
    scan = scan_robot(ur10, np.random.default_rng(0))
    registrations = Registrations(scan.prior[None], [1.0], [1.0], [0.0], [1])
    cloud = PointCloud(scan.points, normals=scan.normals)
    benchmark.pedantic(articulate, args=(config, registrations, ur10, [cloud]), rounds=3, iterations=1)
    assert np.median(errors) <= 2.0 and np.percentile(errors, 90) <= 5.0


def test_seconds_of_a_candidate_refit(ur10, benchmark):
    """The cost a filter candidate adds: one posed UR10 given only as a candidate (no instance), the
    model cloud at 1 cm, against the stage with the candidate switched off (interleaved rounds)."""
    model = model_cloud(ur10)
    scan = scan_robot(ur10, np.random.default_rng(1))
    cloud = PointCloud(scan.points, normals=scan.normals)
    candidates = Registrations(scan.prior[None], [0.3], [0.3], [0.01], [500])
    on, off = ArticulateConfig(), ArticulateConfig(rescue_candidates=False)
    timings = {"refit": [], "off": []}
    for _ in range(3):
        for name, config in (("refit", on), ("off", off)):
            started = time.process_time()
            out = articulate(config, Registrations.empty(), ur10, [cloud], [candidates], [model])
            timings[name].append(time.process_time() - started)
    print(f"\ncandidate refit: CPU s {np.median(timings['refit']):.2f} with, {np.median(timings['off']):.2f} "
          f"without; instances {len(out['registrations'])} (off)")
    benchmark.pedantic(articulate, args=(on, Registrations.empty(), ur10, [cloud], [candidates], [model]),
                       rounds=3, iterations=1)
