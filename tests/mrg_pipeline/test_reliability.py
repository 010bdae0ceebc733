"""Reliability of the CLI and engine (issue 17): Ctrl-C, unusable output dirs, non-ASCII overrides,
reruns into a used output dir, file modes under the umask, the benchmark's failure path."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

import mrg_pipeline.cli as cli
from mrg_pipeline.artefacts import FileBundle, GroundTruth, Metrics, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.cache import Cache, write_bytes_atomic
from mrg_pipeline.codecs import read_artefacts
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.registry import REGISTRY, Registry, load_plugins, stage
from mrg_pipeline.runner import run_pipeline

REPO = Path(__file__).resolve().parents[2]
INTERRUPTED = "finished stages are cached, rerun to resume"


def _env(**extra) -> dict:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "HYDRA_FULL_ERROR": "0", "PYTHONIOENCODING": "utf-8", **extra}


def _cli(args, cwd, timeout=120, **env):
    return subprocess.run([sys.executable, "-m", "mrg_pipeline", *args], cwd=cwd, env=_env(**env),
                          capture_output=True, text=True, timeout=timeout, encoding="utf-8")


# --- item 3: Ctrl-C ------------------------------------------------------------------------------

# The real CLI entry point over a two-node toy pipeline (its config in a private conf dir), so
# that SIGINT arrives while a stage runs, as a user's Ctrl-C does.
SLOW_CLI = textwrap.dedent('''
    import sys
    sys.path.insert(0, {here!r})
    from slow_stages import register

    register(prefix="reliability_")
    # Only the stages above: importing every plugin (torch, open3d) would take most of the test's time.
    import mrg_pipeline.registry
    mrg_pipeline.registry._LOADED = True
    from mrg_pipeline.cli import main
    main()
''').format(here=str(Path(__file__).resolve().parent))


def _slow_cli(tmp_path: Path, pause: float, marker: Path | None = None, args=()) -> subprocess.Popen:
    conf = tmp_path / "conf"
    conf.mkdir(exist_ok=True)
    (conf / "config.yaml").write_text(textwrap.dedent(f'''
        make: {{stage: reliability_make}}
        slow: {{stage: reliability_slow, inputs: {{cloud: make.cloud}}, pause: {pause}, marker: "{marker or ''}"}}
        cache: {{dir: {tmp_path / 'cache'}, enabled: true, refresh: false}}
        progress: false
        input: {{scene: none}}
    '''))
    script = tmp_path / "slow_cli.py"
    script.write_text(SLOW_CLI)
    # SIGINT at its default in the child, as in a user's terminal: a test run started in the background
    # of a non-interactive shell has it ignored, and the child would inherit that.
    return subprocess.Popen([sys.executable, str(script), f"hydra.run.dir={tmp_path / 'out'}", *args], cwd=tmp_path,
                            env=_env(MRG_PIPELINE_CONF=str(conf)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, encoding="utf-8",
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def test_ctrl_c_is_one_line_exit_130_and_the_cache_resumes(tmp_path):
    marker = tmp_path / "started"
    process = _slow_cli(tmp_path, pause=60.0, marker=marker)
    deadline = time.time() + 60
    while not marker.exists() and time.time() < deadline and process.poll() is None:
        time.sleep(0.05)
    assert marker.exists(), process.communicate()[1][-3000:]
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr[-3000:]
    assert stderr.strip().splitlines() == [f"interrupted during slow; {INTERRUPTED}"]
    # The stage that finished is cached and readable; the interrupted one left nothing behind.
    make_entries = list((tmp_path / "cache" / "reliability_make").glob("*.mcap"))
    assert len(make_entries) == 1 and len(read_artefacts(make_entries[0])["cloud"]) == 1000
    assert not list((tmp_path / "cache" / "reliability_slow").glob("*.mcap"))
    assert not list((tmp_path / "cache").rglob("*.tmp"))
    rerun = _slow_cli(tmp_path, pause=0.0)
    _, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, stderr[-3000:]
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert {s["name"]: s["status"] for s in manifest["stages"]} == {"make": "cached", "slow": "ran"}


def test_interrupt_names_the_node_that_was_running(toy, tmp_path):
    registry = Registry()
    for name in ("toy_make", "toy_shift"):
        registry.add(toy.registry.get(name))

    @dataclass
    class StopConfig:
        pass

    @stage("reliability_stop", version="1", inputs={"cloud": PointCloud}, outputs={"cloud": PointCloud},
           config=StopConfig, registry=registry)
    def stop(config, cloud):
        raise KeyboardInterrupt

    config = {"make": {"stage": "toy_make"}, "shift": {"stage": "toy_shift", "inputs": {"cloud": "make.cloud"}},
              "stop": {"stage": "reliability_stop", "inputs": {"cloud": "shift.cloud"}}}
    with pytest.raises(KeyboardInterrupt) as caught:
        run_pipeline(build_pipeline(config, registry), Cache(tmp_path / "cache"), progress=False)
    assert getattr(caught.value, "node", None) == "stop"
    assert len(list((tmp_path / "cache" / "toy_shift").glob("*.mcap"))) == 1


def test_interrupt_message_says_what_was_kept():
    from mrg_pipeline.runner import Interrupted

    assert cli.interrupted_message(Interrupted("filter"), True) == f"interrupted during filter; {INTERRUPTED}"
    assert cli.interrupted_message(KeyboardInterrupt(), True) == f"interrupted; {INTERRUPTED}"
    assert cli.interrupted_message(Interrupted("filter"), False) == (
        "interrupted during filter; nothing was stored (cache.enabled=false)")


# --- item 4: an output dir that cannot be written ------------------------------------------------

def test_uncreatable_output_dir_is_one_line_exit_2(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "out"
    completed = _cli([f"hydra.run.dir={out}", f"cache.dir={tmp_path / 'cache'}"], cwd=tmp_path)
    assert completed.returncode == 2, completed.stderr[-3000:]
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and "hydra.run.dir" in lines[0], lines


def test_read_only_output_dir_is_reported(tmp_path, monkeypatch):
    # As root every folder is writable, so the permission check itself is what is exercised here.
    out = tmp_path / "read_only"
    out.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: False if Path(path) == out else real_access(path, mode))
    with pytest.raises(cli.UserError, match=rf"{out}.*not writable.*hydra.run.dir"):
        cli.check_output_dir([f"hydra.run.dir={out}"])
    with pytest.raises(cli.UserError, match=rf"{out / 'job'}.*{out} is not writable"):
        cli.check_output_dir([f"hydra.run.dir={out / 'job'}"])
    with pytest.raises(cli.UserError, match=r"hydra.sweep.dir"):
        cli.check_output_dir(["-m", f"hydra.sweep.dir={out}", "filter.theta=0.6,0.7"])
    cli.check_output_dir([f"hydra.run.dir={tmp_path / 'new' / 'dir'}"])  # creatable: no error
    cli.check_output_dir(["hydra.run.dir=runs/${now:%H-%M-%S}"])


# --- item 5: non-ASCII paths in overrides --------------------------------------------------------

def test_non_ascii_values_are_quoted_for_hydra():
    assert cli.quote_overrides(["input.scene=in/ünï/scène.ply", "filter.theta=0.7", "-m"]) == [
        "input.scene='in/ünï/scène.ply'", "filter.theta=0.7", "-m"]
    assert cli.quote_overrides(["input.model=[ür.stl,b.stl]"]) == ["input.model=['ür.stl',b.stl]"]
    assert cli.quote_overrides(["input.scene=a/ü.ply,b/é.ply"]) == ["input.scene='a/ü.ply','b/é.ply'"]
    assert cli.quote_overrides(["input.scene=it's/ü.ply"]) == ['input.scene="it\'s/ü.ply"']
    assert cli.quote_overrides(["input.scene='in/ü.ply'"]) == ["input.scene='in/ü.ply'"]  # already quoted
    with pytest.raises(cli.UserError, match=r"input.scene.*quote"):
        cli.quote_overrides(["input.scene=a'b\"ü{.ply"])
    # ASCII names with characters Hydra reserves are quoted whole; list, sweep and call syntax is not.
    assert cli.quote_overrides(["input.scene=scan(1).ply", "input.model=a&b.stl"]) == [
        "input.scene='scan(1).ply'", "input.model='a&b.stl'"]
    assert cli.quote_overrides(["filter.theta=choice(0.6,0.7", "input.scene=cell scan.ply"]) == [
        "filter.theta=choice(0.6,0.7", "input.scene=cell scan.ply"]


def test_non_ascii_path_reaches_the_config(tmp_path):
    process = _slow_cli(tmp_path, pause=0.0, args=["input.scene=in/ünï/scène.ply", "--cfg", "job"])
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr[-3000:]
    assert OmegaConf.create(stdout).input.scene == "in/ünï/scène.ply"


# --- item 6: a rerun into a used output dir ------------------------------------------------------

EXPORTS = Registry()


@dataclass
class ExportConfig:
    with_metrics: bool = False


@stage("reliability_export", version="1", inputs={}, outputs={"files": FileBundle}, config=ExportConfig,
       registry=EXPORTS)
def _export(config):
    return {"files": FileBundle({"instances.json": b'{"instances": []}', "model_ur10.stl": b"solid"})}


@stage("reliability_metrics", version="1", inputs={}, outputs={"metrics": Metrics}, config=ExportConfig,
       registry=EXPORTS)
def _metrics(config):
    nan = float("nan")
    return {"metrics": Metrics({"recall_o2o": nan, "precision_o2o": 1.0, "n_gt": 0}, [], [], np.zeros(0, np.int64))}


def _execute(tmp_path, out, with_metrics, monkeypatch):
    monkeypatch.setattr(cli, "build_pipeline", lambda cfg: build_pipeline(cfg, EXPORTS))
    nodes = {"export": {"stage": "reliability_export"}}
    if with_metrics:
        nodes["evaluate"] = {"stage": "reliability_metrics"}
    cfg = OmegaConf.create({**nodes, "cache": {"dir": str(tmp_path / "cache"), "enabled": True, "refresh": False},
                            "progress": False})
    return cli.execute(cfg, out)


def test_rerun_leaves_only_its_own_outputs(tmp_path, monkeypatch):
    out = tmp_path / "out"
    _execute(tmp_path, out, True, monkeypatch)
    assert json.loads((out / "metrics.json").read_text())["recall_o2o"] is None  # undefined: null
    for stale in ("top.png", "model_ur5.stl", "scene.mcap", ".instances.json.x1y2.tmp"):
        (out / stale).write_bytes(b"old")
    (out / "notes.txt").write_text("the user's own file")
    (out / ".hydra").mkdir()
    (out / ".hydra" / "config.yaml").write_text("{}")
    _execute(tmp_path, out, False, monkeypatch)
    assert sorted(p.name for p in out.iterdir()) == [
        ".hydra", "instances.json", "manifest.json", "model_ur10.stl", "notes.txt"]
    assert (out / "notes.txt").read_text() == "the user's own file"


# --- item 7: modes honour the umask --------------------------------------------------------------

@pytest.fixture
def umask():
    previous = os.umask(0o022)
    yield lambda value: os.umask(value)
    os.umask(previous)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_atomic_writes_honour_the_umask(umask, tmp_path, toy, monkeypatch):
    write_bytes_atomic(tmp_path / "a.json", b"{}")
    assert _mode(tmp_path / "a.json") == 0o644
    result = run_pipeline(build_pipeline(toy.chain(), toy.registry), Cache(tmp_path / "cache"), progress=False)
    entries = list((tmp_path / "cache").rglob("*.mcap"))
    assert len(entries) == 3 and {_mode(p) for p in entries} == {0o644}
    assert result.records["pose"].status == "ran"
    _execute(tmp_path, tmp_path / "out", True, monkeypatch)
    assert {_mode(p) for p in (tmp_path / "out").iterdir()} == {0o644}
    umask(0o077)
    write_bytes_atomic(tmp_path / "b.json", b"{}")
    assert _mode(tmp_path / "b.json") == 0o600


# --- item 9: the benchmark's failure path --------------------------------------------------------

def _truth_registry() -> Registry:
    load_plugins()
    registry = Registry()
    registry.add(REGISTRY.get("evaluate"))

    @dataclass
    class SceneConfig:
        pass

    @stage("reliability_scene", version="1", inputs={},
           outputs={"ground_truth": GroundTruth, "ur10": TriangleMesh, "ur5": TriangleMesh},
           config=SceneConfig, registry=registry)
    def scene(config):
        transforms = np.repeat(np.eye(4)[None], 3, axis=0)
        transforms[:, 0, 3] = [0.0, 2.0, 4.0]
        mesh = np.eye(3, dtype=np.float32)
        return {"ground_truth": GroundTruth(transforms, np.ones(3), model_names=["ur10", "ur5", "ur10"]),
                "ur10": TriangleMesh(mesh, name="ur10"), "ur5": TriangleMesh(mesh, name="ur5")}

    @stage("reliability_fail", version="1", inputs={"model": TriangleMesh}, outputs={"registrations": Registrations},
           config=SceneConfig, registry=registry)
    def fail(config, model):
        raise ValueError("this scene cannot be registered")

    return registry


@pytest.mark.parametrize("models", [["ur10"], ["ur10", "ur5"]])
def test_failed_scene_with_named_ground_truth_scores_as_no_predictions(tmp_path, models):
    from plugins.benchmark.benchmark import _score_as_empty

    config = {"input": {"stage": "reliability_scene"}}
    for name in models:
        config[f"find_{name}"] = {"stage": "reliability_fail", "inputs": {"model": f"input.{name}"}}
    config["evaluate"] = {"stage": "evaluate", "inputs": {
        "registrations": [f"find_{name}.registrations" for name in models], "ground_truth": "input.ground_truth",
        "model": [f"input.{name}" for name in models]}}
    pipeline = build_pipeline(config, _truth_registry())
    metrics = _score_as_empty(pipeline, Cache(tmp_path / "cache"), "input", "evaluate")
    assert metrics.scalars["n_pred"] == 0 and metrics.scalars["n_gt"] == (2 if models == ["ur10"] else 3)
    assert metrics.scalars["recall_o2o"] == 0.0 and metrics.scalars["precision_o2o"] == 0.0
