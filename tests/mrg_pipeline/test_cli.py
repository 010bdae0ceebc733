"""End to end through Hydra: the demo cell, the cache across runs, sweeps, and the file contract."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from mrg_pipeline.cli import execute
from mrg_pipeline.config import conf_dir, register_schemas

REPO = Path(__file__).resolve().parents[2]
SMALL_DEMO = ["input.demo.n_instances=3", "input.demo.seed=7"]
pytestmark = pytest.mark.slow


def _compose(cache_dir, overrides=()):
    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("config", overrides=[f"cache.dir={cache_dir}", "progress=false", *SMALL_DEMO, *overrides])


def _statuses(run_dir: Path) -> dict[str, str]:
    manifest = json.loads((run_dir / "manifest.json").read_text())
    return {stage["name"]: stage["status"] for stage in manifest["stages"]}


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """One demo run: its cache, its run dir and its result."""
    root = tmp_path_factory.mktemp("demo")
    result = execute(_compose(root / "cache"), root / "run")
    return root, result


def test_demo_finds_every_robot(warm):
    root, result = warm
    run = root / "run"
    assert set(_statuses(run).values()) == {"ran"}
    document = json.loads((run / "instances.json").read_text())
    assert document["units"] == "m" and len(document["instances"]) == 3
    for instance in document["instances"]:
        assert list(instance)[:2] == ["T", "score"]
        transform = np.array(instance["T"])
        assert transform.shape == (4, 4) and np.allclose(transform[3], [0, 0, 0, 1])
        np.testing.assert_allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3), atol=1e-9)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["recall_o2o"] == 1.0 and metrics["precision_o2o"] == 1.0
    for name in ("scene.glb", "residual.ply", "manifest.json"):
        assert (run / name).stat().st_size > 0


def test_second_identical_run_is_all_cached(warm, tmp_path):
    root, first = warm
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    execute(_compose(cache), tmp_path / "run")
    assert set(_statuses(tmp_path / "run").values()) == {"cached"}
    assert (tmp_path / "run" / "instances.json").read_bytes() == (root / "run" / "instances.json").read_bytes()


def test_changing_theta_reruns_only_filter_and_downstream(warm, tmp_path):
    root, _ = warm
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    execute(_compose(cache, ["filter.theta=0.7"]), tmp_path / "run")
    statuses = _statuses(tmp_path / "run")
    assert {name for name, status in statuses.items() if status == "ran"} == {
        "filter", "articulate", "export", "evaluate", "sim", "report"}
    # everything upstream of the filter (the default estimator's helper nodes included) is reused
    assert {name for name, status in statuses.items() if status == "cached"} == set(statuses) - {
        "filter", "articulate", "export", "evaluate", "sim", "report"}
    assert {"input", "preprocess", "estimator"} <= set(statuses)


def test_truncated_entry_is_recovered_with_the_same_result(warm, tmp_path):
    root, first = warm
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    for entry in (cache / "filter_optimize").glob("*.mcap"):
        entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 3])
    for entry in (cache / "export_scene").glob("*.mcap"):
        entry.unlink()
    execute(_compose(cache), tmp_path / "run")
    statuses = _statuses(tmp_path / "run")
    assert statuses["filter"] == "ran" and statuses["estimator"] == "cached"
    assert (tmp_path / "run" / "instances.json").read_bytes() == (root / "run" / "instances.json").read_bytes()


def _cli(args, cwd, timeout=600):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0"}
    return subprocess.run([sys.executable, "-m", "mrg_pipeline", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_multirun_over_theta_reuses_cached_stages(warm, tmp_path):
    root, _ = warm
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    sweep = tmp_path / "sweep"
    completed = _cli(["-m", "filter.theta=0.6,0.7,0.9", f"cache.dir={cache}", f"hydra.sweep.dir={sweep}",
                      "progress=false", *SMALL_DEMO], cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if (p / "manifest.json").exists())
    assert len(runs) == 3
    for run in runs:
        statuses = _statuses(run)
        assert statuses["estimator"] == "cached" and statuses["preprocess"] == "cached"
        assert statuses["filter"] == "ran"
        assert (run / "instances.json").exists()
    # Downstream tooling: the sweep as one table, one row per job, its override a typed column.
    from mrg_pipeline.api import Sweep

    table = Sweep(sweep).table()
    assert list(table["filter.theta"]) == [0.6, 0.7, 0.9] and set(table["status"]) == {"ok"}
    assert (table["cache_hits"] >= 2).all() and table["recall_o2o"].notna().all()


def test_a_run_without_simulator_world_and_pictures_writes_the_instances(warm, tmp_path):
    """'~sim' '~report' (a sweep that needs instances and metrics only): those nodes are gone, so
    neither scene.xml nor the pictures are written, and the rest comes from the cache as before."""
    root, _ = warm
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    run = tmp_path / "run"
    execute(_compose(cache, ["~sim", "~report", "filter.theta=0.7"]), run)
    statuses = _statuses(run)
    assert "sim" not in statuses and "report" not in statuses
    assert statuses["estimator"] == "cached" and statuses["filter"] == "ran"
    assert (run / "instances.json").exists() and (run / "metrics.json").exists()
    assert not (run / "scene.xml").exists() and not (run / "top.png").exists()


def test_file_contract_and_unreadable_file(warm, tmp_path):
    """input.scene=... input.model=... hydra.run.dir=OUT writes OUT/instances.json; a bad file is one line."""
    import open3d as o3d
    import trimesh

    from mrg_pipeline.codecs import read_artefacts

    root, _ = warm
    entry = next((root / "cache" / "load_inputs").glob("*.mcap"))
    loaded = read_artefacts(entry)
    scene_path, model_path = tmp_path / "cell scan.ply", tmp_path / "robot.stl"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(loaded["scene"].world_points()))
    o3d.io.write_point_cloud(str(scene_path), cloud)
    trimesh.Trimesh(loaded["model"].vertices, loaded["model"].faces).export(model_path)
    out = tmp_path / "out"
    completed = _cli([f"input.scene={scene_path}", f"input.model={model_path}", f"hydra.run.dir={out}",
                      f"cache.dir={tmp_path / 'cache'}", "progress=false"], cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr[-3000:]
    document = json.loads((out / "instances.json").read_text())
    assert document["model"] == str(model_path) and len(document["instances"]) == 3
    manifest = json.loads((out / "manifest.json").read_text())
    assert {"stages", "total_seconds"} <= set(manifest)

    broken = tmp_path / "broken.ply"
    broken.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n")
    failed = _cli([f"input.scene={broken}", f"input.model={model_path}", f"hydra.run.dir={tmp_path / 'bad'}",
                   f"cache.dir={tmp_path / 'cache'}", "progress=false"], cwd=tmp_path)
    assert failed.returncode != 0
    error_lines = [line for line in failed.stderr.splitlines() if line.startswith("error:")]
    assert len(error_lines) == 1 and str(broken) in error_lines[0]


def test_bad_override_is_hydras_error(tmp_path):
    completed = _cli(["filter.theta=high", f"cache.dir={tmp_path}"], cwd=tmp_path)
    assert completed.returncode != 0
    assert "theta" in completed.stderr and "Traceback" not in completed.stderr
    completed = _cli(["filter.thetaa=0.5", f"cache.dir={tmp_path}"], cwd=tmp_path)
    assert completed.returncode != 0 and "thetaa" in completed.stderr


def test_run_api_loads_cached_artefacts_by_node(warm):
    from mrg_pipeline.api import Run
    from mrg_pipeline.artefacts import KinematicModel, PointCloud, Registrations

    root, result = warm
    run = Run(root / "run")
    registrations = run.load("filter", "registrations")
    assert isinstance(registrations, Registrations)
    np.testing.assert_array_equal(registrations.transforms, result.outputs["filter"]["registrations"].transforms)
    assert isinstance(run.load("preprocess", "scene_coarse"), PointCloud)
    assert isinstance(run.load("kinematics"), KinematicModel)  # a node's only output needs no port
    with pytest.raises(KeyError, match="ports"):
        run.load("preprocess")


def _scene_from_warm(warm, tmp_path, keep, name):
    import open3d as o3d
    import trimesh

    from mrg_pipeline.codecs import read_artefacts

    root, _ = warm
    loaded = read_artefacts(next((root / "cache" / "load_inputs").glob("*.mcap")))
    scene = loaded["scene"]
    points = scene.world_points()[keep(scene)]
    scene_path, model_path = tmp_path / f"{name}.ply", tmp_path / "ur10.stl"
    o3d.io.write_point_cloud(str(scene_path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    trimesh.Trimesh(loaded["model"].vertices, loaded["model"].faces).export(model_path)
    return scene_path, model_path


def test_scene_without_the_model_gives_no_instances(warm, tmp_path):
    """The model is not in the scene (clutter and distractor robots remain): no instances, no
    false positives, a normal run."""
    scene_path, model_path = _scene_from_warm(warm, tmp_path, lambda scene: scene.labels < 0, "no_robots")
    cfg = _compose(tmp_path / "cache", [f"input.scene={scene_path}", f"input.model={model_path}"])
    execute(cfg, tmp_path / "run")
    assert json.loads((tmp_path / "run" / "instances.json").read_text())["instances"] == []


def test_bare_floor_scan_is_one_clear_error(warm, tmp_path):
    from mrg_pipeline.runner import StageError

    keep = lambda scene: np.abs(scene.points[:, 2]) < 0.01  # noqa: E731
    scene_path, model_path = _scene_from_warm(warm, tmp_path, keep, "floor")
    cfg = _compose(tmp_path / "cache", [f"input.scene={scene_path}", f"input.model={model_path}"])
    with pytest.raises(StageError, match="bare floor.*preprocess.remove_floor=false"):
        execute(cfg, tmp_path / "run")
