"""report: top.png / perspective.png / report.md, and append_manifest_section for the CLI."""

from __future__ import annotations

import io
from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
import pytest

from mrg_pipeline.artefacts import FileBundle, GroundTruth, Metrics, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.cache import Cache
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.registry import REGISTRY, Registry, stage
from mrg_pipeline.runner import run_pipeline
from plugins.evaluate.metrics import EvaluateConfig, evaluate
from plugins.export.common import ERROR_COLOR, instance_colors
from plugins.export.report import STAGES_HEADING, ReportConfig, append_manifest_section, report

FILES = {"top.png", "perspective.png", "report.md"}
FAST = {"max_scan_points": 4000, "model_points": 1500, "dpi": 50}  # small pictures: the test suite stays fast


def run(registrations, scene, model, ground_truth=None, metrics=None, **config) -> dict[str, bytes]:
    result = report(ReportConfig(**{**FAST, **config}), registrations=registrations, scene=scene, model=model,
                    ground_truth=ground_truth, metrics=metrics)
    assert set(result) == {"files"} and isinstance(result["files"], FileBundle)
    return result["files"].files


def pixels(png: bytes) -> np.ndarray:
    image = plt.imread(io.BytesIO(png), format="png")
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    return image[..., :3]


def has_color(image: np.ndarray, rgb, tolerance: float = 0.04, minimum: int = 20) -> bool:
    """At least ``minimum`` pixels within ``tolerance`` (per channel) of ``rgb``."""
    return int(np.all(np.abs(image - np.asarray(rgb)) < tolerance, axis=2).sum()) >= minimum


def with_miss_and_false_positive(scenes):
    """Ground truth: both boxes plus a third at (2.5, 3); predictions: box 1 and a false positive
    at (3, 0.5); so box 2 and box 3 are missed."""
    third = scenes.POSES[0].copy()
    third[:3, 3] = [2.5, 3.0, 0.0]
    ground_truth = scenes.make_ground_truth(np.stack([*scenes.POSES, third]))
    false_positive = scenes.POSES[0].copy()
    false_positive[:3, 3] = [3.0, 0.5, 0.0]
    registrations = scenes.make_registrations(np.stack([scenes.POSES[0], false_positive]))
    metrics = evaluate(EvaluateConfig(), registrations, ground_truth)["metrics"]
    assert metrics.matched_ground_truth.tolist() == [0, -1]
    return registrations, ground_truth, metrics


def test_stage_is_registered_with_its_ports():
    spec = REGISTRY.get("report")
    assert spec.func is report
    assert spec.inputs == {"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
                           "ground_truth": GroundTruth, "metrics": Metrics}
    assert set(spec.optional_inputs) == {"ground_truth", "metrics"}
    assert spec.outputs == {"files": FileBundle}


def test_pictures_show_each_instance_in_its_colour_and_nothing_red_without_ground_truth(scenes):
    files = run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model(), GroundTruth.unknown(),
                evaluate(EvaluateConfig(), scenes.make_registrations(), GroundTruth.unknown())["metrics"])
    assert set(files) == FILES
    for name in ("top.png", "perspective.png"):
        image = pixels(files[name])
        for color in instance_colors(2):
            assert has_color(image, color), (name, color)
        assert not has_color(image, ERROR_COLOR, minimum=1), name
        assert has_color(image, (0.72, 0.72, 0.72), tolerance=0.1, minimum=500), name  # the grey scan
    text = files["report.md"].decode()
    assert "| ground truth | unknown" in text and "## Metrics" not in text and "**false positive**" not in text


def test_misses_and_false_positives_are_marked(scenes):
    registrations, ground_truth, metrics = with_miss_and_false_positive(scenes)
    files = run(registrations, scenes.make_scene(), scenes.box_model(), ground_truth, metrics)
    for name in ("top.png", "perspective.png"):
        assert has_color(pixels(files[name]), ERROR_COLOR, minimum=50), name
    text = files["report.md"].decode()
    assert "2 instances of ur10: 2 missed, 1 false positive." in text
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines() if line.startswith("| ur10_")}
    assert rows["ur10_01"].endswith("| 1 | hit |") and rows["ur10_02"].endswith("| – | **false positive** |")
    missed = text.split("## Missed ground truth")[1].split("##")[0]
    assert "| 2 | 4.000 | 2.500 | 0.050 |" in missed and "| 3 | 2.500 | 3.000 | 0.000 |" in missed
    assert "| `recall_o2o` | 0.3333 |" in text and "| `n_gt` | 3 |" in text


def test_report_lists_inputs_instances_and_pictures(scenes):
    registrations, scene = scenes.make_registrations(), scenes.make_scene(colors=True)
    text = run(registrations, scene, scenes.box_model())["report.md"].decode()
    assert text.startswith("# Registration report: ur10\n")
    assert "![Top view](top.png)" in text and "![Perspective view](perspective.png)" in text
    assert f"| scan | {len(scene):,} points" in text and "with colours" in text
    assert "| model | ur10: 8 vertices, 12 faces, extent 0.40 × 0.30 × 0.60 m |" in text
    assert "| ur10_01 | ur10 | 1.000 | 1.000 | 0.000 | 0.0 | 0.0 | 22.9 | 0.900 | 0.700 | 4.0 | 100 |" in text
    assert "RE °" not in text  # no ground truth: no error columns


def test_metrics_of_other_registrations_mark_nothing(scenes):
    registrations, ground_truth, metrics = with_miss_and_false_positive(scenes)
    files = run(scenes.make_registrations(scenes.POSES[:1]), scenes.make_scene(), scenes.box_model(),
                ground_truth, metrics)
    assert not has_color(pixels(files["top.png"]), ERROR_COLOR, minimum=1)
    assert "no metrics for these registrations, so nothing is marked" in files["report.md"].decode()


def test_empty_registrations_and_empty_scan_still_give_pictures(scenes):
    files = run(Registrations.empty(), PointCloud(np.zeros((0, 3))), scenes.box_model())
    for name in ("top.png", "perspective.png"):
        pixels(files[name])
    assert "No instance was registered." in files["report.md"].decode()


def test_georeferenced_scan_is_framed(scenes):
    origin = np.array([500_000.0, 5_400_000.0, 300.0])
    files = run(scenes.make_registrations(origin=origin), scenes.make_scene(origin=origin), scenes.box_model())
    for name in ("top.png", "perspective.png"):
        image = pixels(files[name])
        assert all(has_color(image, color) for color in instance_colors(2)), name


def test_stray_far_points_do_not_shrink_the_picture(scenes):
    # Two stray points 500 m away: the framing ignores them, so the instances stay large.
    extra = np.array([[500.0, 500.0, 0.0], [-500.0, 300.0, 50.0]])
    near = pixels(run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model())["top.png"])
    far = pixels(run(scenes.make_registrations(), scenes.make_scene(extra=extra), scenes.box_model())["top.png"])
    color = instance_colors(1)[0]
    count = lambda image: int(np.all(np.abs(image - color) < 0.04, axis=2).sum())  # noqa: E731
    assert count(far) > 0.5 * count(near)


def test_inputs_are_not_modified_and_output_is_deterministic(scenes):
    registrations, ground_truth, metrics = with_miss_and_false_positive(scenes)
    scene, model = scenes.make_scene(colors=True), scenes.box_model()
    arrays = lambda: (registrations.transforms, ground_truth.transforms, metrics.matched_ground_truth,  # noqa: E731
                      scene.points, scene.colors, model.vertices)
    before = [a.copy() for a in arrays()]
    first = run(registrations, scene, model, ground_truth, metrics)
    for old, new in zip(before, arrays()):
        np.testing.assert_array_equal(old, new)
    assert run(registrations, scene, model, ground_truth, metrics) == first


def test_invalid_config_is_reported(scenes):
    with pytest.raises(ValueError, match="model_points"):
        run(scenes.make_registrations(), scenes.make_scene(), scenes.box_model(), model_points=0)


# --- append_manifest_section ------------------------------------------------------------------

MANIFEST = {
    "cache_dir": "/tmp/cache",
    "stages": [
        {"name": "input", "stage": "load_inputs@1", "key": "a" * 64, "status": "cached", "seconds": 0.01},
        {"name": "filter", "stage": "filter_optimize@1", "key": "b" * 64, "status": "ran", "seconds": 12.3456},
        {"name": "report", "stage": "report@1", "key": "c" * 64, "status": "ran", "seconds": 2.5},
    ],
    "total_seconds": 15.0,
}


def test_manifest_section_lists_every_stage_with_timing_and_cache_status():
    original = "# Registration report: ur10\n\nbody\n"
    text = append_manifest_section(original, MANIFEST)
    assert text.startswith(original.rstrip("\n")) and text.endswith("\n")
    section = text.split(STAGES_HEADING)[1]
    assert "| `filter` | `filter_optimize@1` | ran | 12.35 | `bbbbbbbbbbbb` |" in section
    assert "| `input` | `load_inputs@1` | cached | 0.01 | `aaaaaaaaaaaa` |" in section
    assert "3 stage(s): 2 ran, 1 from the cache, 15.00 s in all; cache `/tmp/cache`." in section
    assert "## Settings" not in text


def test_manifest_section_is_replaced_not_duplicated():
    once = append_manifest_section("# R\n\nbody\n", MANIFEST)
    again = append_manifest_section(once, {**MANIFEST, "total_seconds": 99.0})
    assert again.count(STAGES_HEADING) == 1 and "99.00 s in all" in again and "15.00 s" not in again
    assert again.startswith("# R\n\nbody\n")


def test_settings_section_from_the_resolved_config():
    config = {
        "filter": {"stage": "filter_optimize", "inputs": {"hypotheses": "estimator.hypotheses"}, "theta": 0.8,
                   "name": "a|b"},
        "input": {"stage": "load_inputs", "inputs": {}, "scene": None, "demo": {"seed": 7, "cell": {"fences": True}}},
        "cache": {"dir": "runs/cache"},  # not a node
    }
    text = append_manifest_section("# R\n", MANIFEST, config)
    settings = text.split("## Settings")[1]
    assert "| `filter` | theta=0.8, name='a\\|b' | hypotheses ← estimator.hypotheses |" in settings
    assert "| `input` | scene=None, demo.seed=7, demo.cell.fences=True | – |" in settings
    assert "cache" not in settings.split("|")[0] and "runs/cache" not in settings
    assert append_manifest_section(text, MANIFEST, config).count("## Settings") == 1


def test_empty_manifest():
    text = append_manifest_section("# R\n", {"stages": []})
    assert "No stage ran." in text and "0 stage(s): 0 ran, 0 from the cache." in text


# --- through the engine: a DAG with evaluate, export_scene, export_sim and report ----------------

@dataclass
class FixedConfig:
    n: int = 2


def test_report_and_exports_run_and_cache_in_a_pipeline(scenes, tmp_path):
    registry = Registry()
    for name in ("evaluate", "export_scene", "export_sim", "report"):
        registry.add(REGISTRY.get(name))

    @stage("toy_cell", version="1", inputs={}, config=FixedConfig, registry=registry,
           outputs={"scene": PointCloud, "model": TriangleMesh, "ground_truth": GroundTruth,
                    "registrations": Registrations})
    def toy_cell(config):
        return {"scene": scenes.make_scene(), "model": scenes.box_model(),
                "ground_truth": scenes.make_ground_truth(), "registrations": scenes.make_registrations(
                    scenes.POSES[:config.n])}

    config = {
        "cell": {"stage": "toy_cell", "n": 1},
        "evaluate": {"stage": "evaluate", "inputs": {"registrations": "cell.registrations",
                                                     "ground_truth": "cell.ground_truth"}},
        "export": {"stage": "export_scene", "inputs": {"registrations": "cell.registrations", "scene": "cell.scene",
                                                       "model": "cell.model"}},
        "sim": {"stage": "export_sim", "inputs": {"registrations": "cell.registrations", "scene": "cell.scene",
                                                  "model": "cell.model"}},
        "report": {"stage": "report", **FAST, "inputs": {
            "registrations": "cell.registrations", "scene": "cell.scene", "model": "cell.model",
            "ground_truth": "cell.ground_truth", "metrics": "evaluate.metrics"}},
    }
    first = run_pipeline(build_pipeline(config, registry), Cache(tmp_path / "cache"), progress=False)
    names = set()
    for outputs in first.outputs.values():
        for value in outputs.values():
            if isinstance(value, FileBundle):
                assert not names & set(value.files)  # the runner writes them all into one directory
                names |= set(value.files)
    assert {"instances.json", "scene.glb", "scene.xml", "model.stl", "scene.mcap", *FILES} <= names
    assert "1 missed, 0 false positives" in first.outputs["report"]["files"].files["report.md"].decode()
    second = run_pipeline(build_pipeline(config, registry), Cache(tmp_path / "cache"), progress=False)
    assert all(record.status == "cached" for record in second.records.values())
    for node in ("sim", "report"):
        assert second.outputs[node]["files"].files == first.outputs[node]["files"].files
