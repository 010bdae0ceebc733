"""The fixed workload of test_bench_export.py, and a worker that times export_sim and report on it.

Run as a script (``python tests/benchmarks/export_workload.py WORKLOAD.npz CACHE_DIR`` with the
checkout to time first on PYTHONPATH), it times both stages in a fresh process and prints one JSON
line of CPU seconds: the first call (what one run of the contract command pays: mujoco, the
Foxglove SDK and matplotlib imported then, the cache's memo entries of an earlier scan reused
where the code has them) and a second call (warm). open3d, scipy and trimesh are imported before
the clock starts: in a run, the earlier stages have loaded them. Only the engine's and the export
plugin's public signatures are used, so an older checkout runs it too.
"""

from __future__ import annotations

import inspect
import json
import sys
import time
from pathlib import Path

import numpy as np

SCAN_POINTS = 100_000  # the scans: 60-140 k points
LINES = 5_000  # the correspondence view's default cap


def build_workload(path: Path) -> None:
    """The 4-UR10 demo cell subsampled to SCAN_POINTS, its ground-truth poses as the registrations,
    and a correspondence set of LINES matches (half of them agreeing with an instance), as .npz.
    The model has one vertex per face corner, as a model read from an STL file (the contract
    command's input) has."""
    from plugins.synth.demo import DemoConfig, make_demo_scene

    demo = make_demo_scene(DemoConfig())
    rng = np.random.default_rng(0)
    keep = np.sort(rng.choice(len(demo.scene_points), SCAN_POINTS, replace=False))
    scene = demo.scene_points[keep].astype(np.float32)
    poses = demo.gt_poses[: int(np.sum(np.asarray(demo.gt_model_names) == demo.robot_name))]
    model_cloud = demo.model_vertices[rng.choice(len(demo.model_vertices), 2000, replace=False)]
    model_rows = rng.integers(0, len(model_cloud), LINES)
    placed = model_cloud[model_rows[: LINES // 2]] @ poses[0][:3, :3].T + poses[0][:3, 3]
    scene_cloud = np.concatenate([placed, scene[rng.integers(0, len(scene), LINES - LINES // 2)]]).astype(np.float32)
    corners = demo.model_vertices[demo.model_faces].reshape(-1, 3).astype(np.float32)
    np.savez(path, scene=scene, vertices=corners, faces=np.arange(len(corners)).reshape(-1, 3),
             poses=poses, visible=demo.visible_fraction[: len(poses)], model_cloud=model_cloud.astype(np.float32),
             scene_cloud=scene_cloud, model_rows=model_rows, scene_rows=np.arange(LINES))


def stage_inputs(path: Path) -> tuple[dict, dict]:
    """(export_sim keyword arguments, report keyword arguments) of the workload at ``path``."""
    from mrg_pipeline.artefacts import Correspondences, GroundTruth, Metrics, PointCloud, Registrations, TriangleMesh

    data = np.load(path)
    poses = data["poses"]
    count = len(poses)
    registrations = Registrations(poses, np.linspace(0.9, 0.8, count), np.linspace(0.7, 0.6, count),
                                  np.full(count, 0.004), np.arange(1000, 1000 + count))
    scene = PointCloud(data["scene"])
    model = TriangleMesh(data["vertices"], data["faces"], name="ur10")
    matches = Correspondences(data["model_rows"], data["scene_rows"], np.ones(len(data["scene_rows"])))
    truth = GroundTruth(poses, data["visible"])
    metrics = Metrics({"recall_o2o": 1.0, "precision_o2o": 1.0, "f1_o2o": 1.0}, np.zeros(count), np.zeros(count),
                      np.arange(count))
    sim = {"registrations": [registrations], "scene": scene, "model": [model], "correspondences": [matches],
           "correspondence_model": [PointCloud(data["model_cloud"])],
           "correspondence_scene": [PointCloud(data["scene_cloud"])]}
    report = {"registrations": [registrations], "scene": scene, "model": [model], "ground_truth": truth,
              "metrics": metrics}
    return sim, report


def _active_cache(directory: str):
    """The engine's memo context for ``directory``, or a no-op on a checkout without one."""
    import contextlib

    try:
        from mrg_pipeline.cache import Cache, active_cache
    except ImportError:
        return contextlib.nullcontext()
    return active_cache(Cache(directory))


def main(workload: str, cache_dir: str) -> None:
    import open3d  # noqa: F401  (loaded by preprocess in a run)
    import scipy.spatial  # noqa: F401
    import trimesh  # noqa: F401

    from plugins.export.report import ReportConfig, report
    from plugins.export.sim import ExportSimConfig, export_sim

    sim_inputs, report_inputs = stage_inputs(Path(workload))
    if "correspondence_source" in inspect.signature(export_sim).parameters:  # a checkout before the model/scene ports
        sim_inputs["correspondence_source"] = sim_inputs.pop("correspondence_model")
        sim_inputs["correspondence_target"] = sim_inputs.pop("correspondence_scene")
    seconds = {}
    with _active_cache(cache_dir):
        for name, call in (("sim", lambda: export_sim(ExportSimConfig(), **sim_inputs)),
                           ("report", lambda: report(ReportConfig(), **report_inputs))):
            for attempt in ("first", "again"):
                started = time.process_time()
                call()
                seconds[f"{name}_{attempt}"] = round(time.process_time() - started, 3)
    print(json.dumps(seconds))


if __name__ == "__main__":
    main(*sys.argv[1:3])
