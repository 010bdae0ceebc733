"""Scale: the pipeline end to end on 1 M, 3 M and 10 M point scans (on demand, --benchmarks).

The dense scans are the demo cell's scan densified with jittered copies (2 mm), written to a
PLY file and run through the contract command in a subprocess, so time and peak memory (max RSS
of the child) are those a user sees. Run it alone: ``pytest tests/benchmarks/test_bench_scale.py
--benchmarks -s``; figures go to docs/BENCHMARKS.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

SIZES = (1_000_000, 3_000_000, 10_000_000)


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    import trimesh

    from plugins.synth.demo import DemoConfig, make_demo_scene

    root = tmp_path_factory.mktemp("scale")
    cell = make_demo_scene(DemoConfig())
    trimesh.Trimesh(cell.model_vertices, cell.model_faces).export(root / "ur10.stl")
    return root, cell.scene_points.astype(np.float32)


def _write_ply(path, points):
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    with open(path, "wb") as stream:
        stream.write(header)
        stream.write(np.ascontiguousarray(points, np.float32).tobytes())


def _densify(points, count, seed=0):
    rng = np.random.default_rng(seed)
    index = rng.integers(0, len(points), count)
    return points[index] + rng.normal(0, 0.002, (count, 3)).astype(np.float32)


@pytest.mark.parametrize("count", SIZES)
def test_scale(demo_files, tmp_path, count, record_property):
    root, points = demo_files
    scene = tmp_path / f"scan_{count}.ply"
    _write_ply(scene, _densify(points, count))
    out = tmp_path / "run"
    # The child reports its own peak RSS on exit, so each size is measured on its own.
    launcher = ("import resource, runpy, sys\n"
                "sys.argv = ['mrg_pipeline'] + sys.argv[1:]\n"
                "try:\n    runpy.run_module('mrg_pipeline', run_name='__main__')\n"
                "finally:\n    print('PEAK_KIB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    started = time.perf_counter()
    completed = subprocess.run(
        [sys.executable, "-c", launcher, f"input.scene={scene}", f"input.model={root / 'ur10.stl'}",
         f"hydra.run.dir={out}", f"cache.dir={tmp_path / 'cache'}", "progress=false"],
        capture_output=True, text=True)
    seconds = time.perf_counter() - started
    assert completed.returncode == 0, completed.stderr[-2000:]
    peak_gib = int(completed.stdout.split("PEAK_KIB")[-1].split()[0]) / 2**20
    assert peak_gib < 8.0
    stages = {s["name"]: s["seconds"] for s in json.loads((out / "manifest.json").read_text())["stages"]}
    found = len(json.loads((out / "instances.json").read_text())["instances"])
    line = {"points": count, "seconds": round(seconds, 1), "peak_rss_gib": round(peak_gib, 2),
            "instances": found, "stages": {k: round(v, 1) for k, v in stages.items()}}
    print("SCALE", json.dumps(line))
    record_property("scale", line)
