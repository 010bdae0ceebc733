"""mrg_pipeline.view: a run's page, read from the run dir and the cache, and served to a real browser.

The run dir is made here, cheaply and for real: the export stages write its files
(instances.json, scene.glb, scene.xml, residual.ply) from a small box scene, and the cache
entries the page reads are written by the engine's own codec under the manifest's keys. One
instance is right, one is a false positive, and one ground-truth instance is missed.

The browser test (marker ``browser``) needs Debian's ``chromium`` and ``chromium-driver``
(``.ci/run`` installs them); it is skipped where they are absent.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from mrg_pipeline.artefacts import (
    Correspondences,
    GroundTruth,
    InstanceHypotheses,
    Metrics,
    PointCloud,
    Registrations,
    TriangleMesh,
)
from mrg_pipeline.codecs import write_artefacts
from mrg_pipeline.geometry import make_transform, yaw_rotation
from mrg_pipeline.view import instance_table, load_run, main, serve, show_sweep

BOX = (0.4, 0.3, 0.6)
ORIGIN = np.array([512_000.0, 5_400_000.0, 100.0])  # georeferenced, like a surveyed cell
TRUTH = np.stack([make_transform(yaw_rotation(0.4), ORIGIN + [1.0, 1.0, 0.0]),
                  make_transform(yaw_rotation(2.0), ORIGIN + [4.0, 2.5, 0.0])])
FALSE_POSITIVE = make_transform(yaw_rotation(1.0), ORIGIN + [2.5, 3.2, 0.0])
HYPOTHESES = 7


def _box() -> trimesh.Trimesh:
    box = trimesh.creation.box(BOX)
    box.apply_translation([0, 0, BOX[2] / 2])
    return box


def _scan(rng) -> PointCloud:
    x, y = np.meshgrid(np.arange(0.0, 6.0, 0.1), np.arange(0.0, 4.0, 0.1))
    floor = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    surfaces = [trimesh.sample.sample_surface(_box(), 1500, seed=index)[0] @ pose[:3, :3].T + pose[:3, 3] - ORIGIN
                for index, pose in enumerate(TRUTH)]
    local = np.concatenate([floor, *surfaces]) + rng.normal(0, 0.002, (len(floor) + 3000, 3))
    return PointCloud(local.astype(np.float32), origin=ORIGIN)


def _entry(cache: Path, node: str, stage: str, artefacts: dict) -> dict:
    key = f"{abs(hash((node, stage))) % 10**12:012d}" + "0" * 52
    (cache / stage).mkdir(parents=True, exist_ok=True)
    with open(cache / stage / f"{key}.mcap", "wb") as stream:
        write_artefacts(stream, artefacts, {"stage": stage, "version": "1", "key": key})
    return {"name": node, "stage": f"{stage}@1", "key": key, "status": "ran", "seconds": 0.1}


def make_run_dir(root: Path) -> Path:
    """A finished run of the box scene (module docstring): its run dir, its cache beside it."""
    from plugins.export.scene import ExportConfig, export_scene
    from plugins.export.sim import ExportSimConfig, export_sim

    rng = np.random.default_rng(0)
    run_dir, cache = root / "run", root / "cache"
    run_dir.mkdir(parents=True)
    scan = _scan(rng)
    box = _box()
    model = TriangleMesh(box.vertices, box.faces, name="ur10")
    found = Registrations(np.stack([TRUTH[0], FALSE_POSITIVE]), [0.9, 0.4], [0.8, 0.3], [0.004, 0.02], [900, 40])
    truth = GroundTruth(TRUTH, [0.9, 0.8])
    metrics = Metrics({"recall_o2o": 0.5, "precision_o2o": 0.5, "f1_o2o": 0.5, "n_gt": 2.0}, [0.1, np.nan],
                      [0.001, np.nan], [0, -1])
    model_coarse = PointCloud(box.vertices.astype(np.float32))
    hypotheses = InstanceHypotheses(np.concatenate([TRUTH, np.repeat(FALSE_POSITIVE[None], HYPOTHESES - 2, 0)]),
                                    np.linspace(1, 0.3, HYPOTHESES), np.arange(HYPOTHESES) + 10)
    matches = Correspondences([0, 1, 2, 3], [5, 6, 7, 8], [0.9, 0.8, 0.5, 0.2])
    stages = [
        _entry(cache, "input", "load_inputs", {"scene": scan, "model": model, "ground_truth": truth}),
        _entry(cache, "preprocess", "preprocess", {"model_coarse": model_coarse, "scene_coarse": scan}),
        _entry(cache, "estimator", "mrg_matching", {"hypotheses": hypotheses, "correspondences": matches}),
        _entry(cache, "filter", "filter_optimize", {"registrations": found}),
        _entry(cache, "evaluate", "evaluate", {"metrics": metrics}),
    ]
    for result in (export_scene(ExportConfig(), found, scan, model),
                   export_sim(ExportSimConfig(), registrations=[found], scene=scan, model=[model])):
        for name, data in result["files"].files.items():
            (run_dir / name).write_bytes(data)
    (run_dir / "metrics.json").write_text(json.dumps(metrics.scalars))
    (run_dir / "manifest.json").write_text(json.dumps({"stages": stages, "cache_dir": str(cache)}))
    (run_dir / ".hydra").mkdir()
    config = {"input": {"stage": "load_inputs", "inputs": {}},
              "preprocess": {"stage": "preprocess", "inputs": {"scene": "input.scene", "model": "input.model"}},
              "estimator": {"stage": "mrg_matching",
                            "inputs": {"model": "preprocess.model_coarse", "scene": "preprocess.scene_coarse"}},
              "filter": {"stage": "filter_optimize", "inputs": {"hypotheses": "estimator.hypotheses",
                                                                "scene": "preprocess.scene_coarse"}},
              "export": {"stage": "export_scene", "inputs": {"registrations": "filter.registrations",
                                                             "scene": "input.scene", "model": "input.model"}},
              "evaluate": {"stage": "evaluate", "inputs": {"registrations": "filter.registrations",
                                                           "ground_truth": "input.ground_truth"}}}
    (run_dir / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    return run_dir


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return make_run_dir(tmp_path_factory.mktemp("view"))


def test_the_page_holds_what_the_run_left_behind(run_dir):
    from plugins.export.common import instance_colors

    view = load_run(run_dir)
    np.testing.assert_array_equal(view.origin, ORIGIN)
    assert [i.name for i in view.instances] == ["ur10_01", "ur10_02"]
    # The colours of every export and picture (scene.xml keeps them to 3 decimals).
    np.testing.assert_allclose([i.color for i in view.instances], np.round(instance_colors(2), 3))
    np.testing.assert_allclose(view.instances[1].transform, FALSE_POSITIVE, atol=1e-12)
    assert [i.false_positive for i in view.instances] == [False, True]
    assert [(model, row) for model, _, row in view.misses] == [("ur10", 1)]
    np.testing.assert_allclose(view.misses[0][1], TRUTH[1])
    vertices, faces = view.meshes["ur10"]
    assert len(faces) == 12 and np.ptp(vertices, axis=0) == pytest.approx(BOX)
    assert view.scan.shape == (2400 + 3000, 3) and abs(view.scan[:, :2].mean(axis=0) - ORIGIN[:2] - [3, 2]).max() < 0.5
    assert view.residual is not None and 0 < len(view.residual) < len(view.scan)
    assert {label: len(poses) for label, poses in view.hypotheses.items()} == {"estimator.hypotheses": HYPOTHESES}
    (lines,) = view.lines
    assert lines.label == "estimator.correspondences" and lines.total == 4
    # Each segment ends at its scan point and starts at its model point, moved beside the scan.
    scan = load_run(run_dir).scan  # the whole scan fits under the cap: same rows as the cache entry
    np.testing.assert_allclose(lines.segments[:, 1], scan[[5, 6, 7, 8]], atol=1e-6)
    shift = lines.segments[:, 0] - _box().vertices[:4]
    np.testing.assert_allclose(shift, np.repeat(shift[:1], 4, axis=0), atol=1e-6)
    assert lines.segments[:, 0, 0].min() > view.scan[:, 0].max()
    assert not view.notes


def test_instance_table_names_every_instance_and_the_errors(run_dir):
    table = instance_table(load_run(run_dir))
    assert "| ur10_01 | ur10 | 0.90 | 4.0 | found |" in table
    assert "| ur10_02 | ur10 | 0.40 | 20.0 | false positive |" in table
    assert "| ground truth 2 | ur10 | - | - | missed |" in table
    assert "recall_o2o 0.500" in table


def test_a_subsampled_scan_keeps_the_cap(run_dir):
    view = load_run(run_dir, max_scan_points=1000, max_lines=2)
    assert len(view.scan) == 1000 and len(view.lines[0].segments) == 2 and view.lines[0].total == 4


def test_bad_run_dirs_are_one_line(tmp_path, capsys):
    assert main([str(tmp_path), "--no-browser"]) == 2
    assert "manifest.json not found" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text(json.dumps({"stages": [], "cache_dir": str(tmp_path)}))
    assert main([str(tmp_path), "--no-browser"]) == 2
    assert "instances.json not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([])  # neither a run dir nor --sweep


def test_a_gone_cache_leaves_the_run_dir_layers(run_dir, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["cache_dir"] = str(tmp_path / "no_cache")
    (copy / "manifest.json").write_text(json.dumps(manifest))
    view = load_run(copy)
    assert view.scan is None and not view.hypotheses and not view.lines
    assert [i.name for i in view.instances] == ["ur10_01", "ur10_02"] and len(view.meshes) == 1
    assert any("scan" in note for note in view.notes)


def test_a_corrupt_entry_is_a_note_not_a_crash(run_dir, tmp_path):
    copy, cache = tmp_path / "run", tmp_path / "cache"
    shutil.copytree(run_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    shutil.copytree(manifest["cache_dir"], cache)
    manifest["cache_dir"] = str(cache)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    (entry,) = (cache / "mrg_matching").glob("*.mcap")
    entry.write_bytes(entry.read_bytes()[:200])  # truncated mid-write
    view = load_run(copy)
    assert not view.hypotheses and not view.lines and len(view.instances) == 2 and view.scan is not None
    assert any(note.startswith("estimator:") for note in view.notes), view.notes


def _sweep_dir(run_dir: Path, root: Path) -> Path:
    """A multirun dir of two finished jobs (the run at two thetas) and one that failed."""
    for job, theta in (("0", 0.6), ("1", 0.9), ("2", 0.7)):
        shutil.copytree(run_dir, root / job)
        (root / job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"filter.theta={theta}"]))
    (root / "2" / "manifest.json").unlink()
    (root / "2" / "metrics.json").unlink()
    return root


def test_a_sweep_shows_its_table_and_switches_jobs(run_dir, tmp_path):
    sweep_dir = _sweep_dir(run_dir, tmp_path / "sweep")
    server = serve(sweep_dir=sweep_dir, port=_free_port())
    try:
        page = show_sweep(server, sweep_dir)
        assert list(page.runs) == ["0", "1"] and page.current == "0"
        assert "| job | status | filter.theta | recall_o2o | precision_o2o | f1_o2o |" in page.table
        assert "| 1 | ok | 0.9 | 0.5 | 0.5 | 0.5 |" in page.table and "| 2 | failed | 0.7 | - | - | - |" in page.table
        page.pick("1")
        assert page.current == "1"
        with pytest.raises(KeyError, match="no finished job '2'"):
            page.pick("2")
    finally:
        server.stop()
    empty = tmp_path / "empty"
    (empty / "0" / ".hydra").mkdir(parents=True)
    (empty / "0" / ".hydra" / "overrides.yaml").write_text("[]")
    assert main(["--sweep", str(empty), "--no-browser"]) == 2


# --- a real browser ------------------------------------------------------------------------

CHROMIUM, CHROMEDRIVER = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver")


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.browser
@pytest.mark.skipif(not (os.path.exists(CHROMIUM) and CHROMEDRIVER), reason="needs chromium and chromium-driver")
def test_headless_chromium_renders_the_page(run_dir, tmp_path):
    from PIL import Image
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    os.environ.setdefault("SE_OFFLINE", "true")  # Selenium Manager must not look for drivers online
    server = serve(run_dir, port=_free_port())
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tempfile.mkdtemp(dir=tmp_path)}", "--window-size=1100,700",
                 # viser draws with WebGL: SwiftShader renders it on the CPU. Without a vsync to
                 # wait for, a screenshot does not queue behind the software-rendered frames.
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu-vsync",
                 "--disable-frame-rate-limit"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        driver.get(f"http://127.0.0.1:{server.get_port()}")
        deadline = time.monotonic() + 60
        while "ur10_02" not in driver.find_element(By.TAG_NAME, "body").text and time.monotonic() < deadline:
            time.sleep(0.5)
        text = driver.find_element(By.TAG_NAME, "body").text
        for expected in ("ur10_01", "ur10_02", "false positive", "missed", "residual scan (by height)",
                         "hypotheses: estimator.hypotheses (7)", "misses / false positives"):
            assert expected in text
        canvas = max(driver.find_elements(By.TAG_NAME, "canvas"), key=lambda c: c.size["width"] * c.size["height"])
        assert canvas.size["width"] > 600 and canvas.size["height"] > 400
        # The scene's first frames: wait until the instance colour shows, or give up.
        blue = np.array([31, 119, 180])  # ur10_01's colour (the palette's first)
        while True:
            image = np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB")).astype(int)
            box = canvas.location, canvas.size
            drawn = image[box[0]["y"]:box[0]["y"] + box[1]["height"], box[0]["x"]:box[0]["x"] + box[1]["width"]]
            background = np.median(drawn.reshape(-1, 3), axis=0)
            changed = np.abs(drawn - background).sum(axis=2) > 60
            bluish = (np.abs(drawn - blue).sum(axis=2) < 90).sum()
            if (changed.mean() > 0.01 and bluish > 50) or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        Image.fromarray(image.astype(np.uint8)).save(tmp_path / "page.png")
        assert changed.mean() > 0.01, f"the canvas is blank ({changed.mean():.4f} drawn); see {tmp_path / 'page.png'}"
        assert bluish > 50, f"ur10_01 is not drawn in its colour; see {tmp_path / 'page.png'}"
    finally:
        driver.quit()
        server.stop()
