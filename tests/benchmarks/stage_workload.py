"""The fixed workloads of test_bench_stages.py, and a worker that times preprocess and articulate on them.

preprocess: the default demo cell's raw scan and robot mesh (plugins/synth/demo.py, seed 0: four
UR10s, about 1 M points). articulate: SCANS synthetic scans of one UR10 each at its own
configuration around home (tests/plugins/articulate/scans.py), the registration 3 cm / 2° off,
the UR10's kinematics read by the timed checkout itself (its scans.py's ur10_model).

Run as a script (``python tests/benchmarks/stage_workload.py WORKLOAD.npz`` with the checkout to
time first on PYTHONPATH), it runs each stage once as a warm-up, then times one call of
preprocess and one articulate call per scan (CPU and wall seconds) in this
fresh process and prints one JSON line, with a checksum of the outputs so old and new can be
checked to agree. Only the artefacts' and the stages' public signatures are used, so an older
checkout runs it too.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

SCANS = 6


def save_workload(path: Path) -> None:
    """The demo cell's scan and mesh, and SCANS articulate scans, as one .npz."""
    from plugins.synth.demo import DemoConfig, make_demo_scene

    from tests.plugins.articulate.scans import scan_robot, ur10_model

    cell = make_demo_scene(DemoConfig())
    arrays = dict(scene_points=cell.scene_points, model_vertices=cell.model_vertices, model_faces=cell.model_faces)
    model = ur10_model()
    for k in range(SCANS):
        scan = scan_robot(model, np.random.default_rng(k))
        arrays[f"scan{k}_points"], arrays[f"scan{k}_normals"], arrays[f"scan{k}_prior"] = \
            scan.points, scan.normals, scan.prior
    np.savez(path, **arrays)


def run_preprocess(data):
    from mrg_pipeline.artefacts import PointCloud, TriangleMesh
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess

    return preprocess(PreprocessConfig(), scene=PointCloud(data["scene_points"]),
                      model=TriangleMesh(data["model_vertices"], data["model_faces"]))


def run_articulate(data, model, k: int):
    from mrg_pipeline.artefacts import PointCloud, Registrations
    from plugins.articulate.articulate import ArticulateConfig, articulate

    registrations = Registrations(data[f"scan{k}_prior"][None], [1.0], [1.0], [0.0], [1])
    cloud = PointCloud(data[f"scan{k}_points"], normals=data[f"scan{k}_normals"])
    return articulate(ArticulateConfig(), registrations, model, [cloud])


def main(workload: str) -> None:
    from tests.plugins.articulate.scans import ur10_model

    data = dict(np.load(workload))
    model = ur10_model()
    run_preprocess(data), run_articulate(data, model, 0)  # warm-up: imports, first allocations
    measures, checksum = {}, 0.0
    wall, cpu = time.perf_counter(), time.process_time()
    clouds = run_preprocess(data)
    measures["preprocess_cpu"] = round(time.process_time() - cpu, 3)
    measures["preprocess_wall"] = round(time.perf_counter() - wall, 3)
    checksum += sum(float(np.abs(cloud.points).sum() + np.abs(cloud.normals).sum()) for cloud in clouds.values())
    cpu_total = wall_total = 0.0
    for k in range(SCANS):
        wall, cpu = time.perf_counter(), time.process_time()
        out = run_articulate(data, model, k)
        cpu_total += time.process_time() - cpu
        wall_total += time.perf_counter() - wall
        checksum += float(np.abs(out["registrations"].transforms).sum() + np.abs(out["articulations"].joints).sum())
    measures["articulate_cpu_per_instance"] = round(cpu_total / SCANS, 3)
    measures["articulate_wall_per_instance"] = round(wall_total / SCANS, 3)
    measures["checksum"] = round(checksum, 6)
    print(json.dumps(measures))


if __name__ == "__main__":
    main(sys.argv[1])
