"""The benchmark end to end: a 2-scene synthetic split through the learning-free pipeline."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import open_dict

from plugins.benchmark.benchmark import (
    benchmark_config, markdown_table, run_benchmark, run_benchmark_cli, scan2cad_scenes, scan2cad_tier, summarise,
)
from mrg_pipeline.config import conf_dir, register_schemas
from mrg_pipeline.dag import PipelineError
from mrg_pipeline.runner import StageError
from plugins.dataset.synthetic.generate import tiny_dataset_config

pytestmark = pytest.mark.slow

# Two coarse scenes (tiers easy and medium); 0.5 deg so that the pipeline has something to find.
TINY = dataclasses.asdict(tiny_dataset_config(n_scenes=2))
TINY["scanner"]["angular_step_deg"] = 0.5


def _compose(cache_dir, overrides=(), dataset=TINY):
    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=benchmark", f"cache.dir={cache_dir}", "progress=false",
                                           *overrides])
    with open_dict(cfg):
        cfg.benchmark.dataset = dataset
    return cfg


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench")
    document = run_benchmark(_compose(root / "cache"), root / "run")
    return root, document


def test_per_tier_and_overall_metrics(warm):
    root, document = warm
    assert list(document["tiers"]) == ["easy", "medium"]
    assert len(document["scenes"]) == 2 and document["dataset"]["source"] == "synthetic"
    for row in [*document["tiers"].values(), document["overall"]]:
        for mode in ("o2o", "pointclm", "o2o_strict", "pointclm_strict"):
            for metric in ("MR", "MP", "MF"):
                assert 0.0 <= row[f"{metric}_{mode}"] <= 1.0
        assert row["seconds_per_scene"] > 0
    overall = document["overall"]
    assert overall["n_scenes"] == 2 and overall["n_gt"] == 3  # 1 + 2 instances
    mean_recall = np.mean([s["recall_o2o"] for s in document["scenes"]])
    assert math.isclose(overall["MR_o2o"], mean_recall)
    on_disk = json.loads((root / "run" / "benchmark.json").read_text())
    assert on_disk["overall"] == document["overall"]
    table = (root / "run" / "benchmark.md").read_text()
    assert "| easy | 1 |" in table and "| all | 2 | 3 |" in table
    # recall by visibility: every instance in one surface-share bucket and one visible-points bucket
    assert "% visible" in table and "points |" in table
    assert sum(overall[f"n_gt_visible_{i}"] for i in range(5)) == 3
    assert sum(overall[f"n_gt_visible_points_{i}"] for i in range(4)) == 3
    # what the estimator proposed before the filter, over the same instances
    assert overall["n_gt_proposed_0"] == 3 and 0.0 <= overall["recall_proposed_0"] <= 1.0
    assert "| proposed |" in table


def test_second_run_is_cached_and_keeps_the_method_time(warm, tmp_path):
    root, first = warm
    shutil.copytree(root / "cache", tmp_path / "cache")
    again = run_benchmark(_compose(tmp_path / "cache"), tmp_path / "run")
    assert all(s["stages_ran"] == 0 for s in again["scenes"])
    assert again["overall"]["MF_o2o"] == first["overall"]["MF_o2o"]
    assert again["overall"]["seconds_per_scene"] == pytest.approx(first["overall"]["seconds_per_scene"])
    assert again["dataset"]["root"].startswith(str(tmp_path))


def test_cli_entry_returns_the_overall_f_score(warm, tmp_path):
    root, first = warm
    shutil.copytree(root / "cache", tmp_path / "cache")
    assert run_benchmark_cli(_compose(tmp_path / "cache"), tmp_path / "run") == first["overall"]["MF_o2o"]


def test_theta_sweep_reruns_only_filter_and_evaluate(warm, tmp_path):
    root, _ = warm
    shutil.copytree(root / "cache", tmp_path / "cache")
    cfg = _compose(tmp_path / "cache", ["filter.theta=0.7"])
    from plugins.benchmark.benchmark import metrics_subgraph

    # every node but the sources (input, kinematics, both networks' mrg_weights: not read when
    # what reads them is cached), filter, articulate and evaluate
    upstream = len(metrics_subgraph(cfg)[0]) - 7
    swept = run_benchmark(cfg, tmp_path / "run")
    assert all(s["stages_ran"] == 3 and s["stages_cached"] == upstream for s in swept["scenes"])


def test_failed_scenes_count_as_no_predictions(warm, tmp_path):
    root, _ = warm
    shutil.copytree(root / "cache", tmp_path / "cache")
    with pytest.raises(StageError, match="voxel_size"):
        run_benchmark(_compose(tmp_path / "cache", ["preprocess.voxel_size=-1"]), tmp_path / "run")
    document = run_benchmark(_compose(tmp_path / "cache", ["preprocess.voxel_size=-1",
                                                           "benchmark.continue_on_error=true"]), tmp_path / "run")
    assert document["failed_scenes"] == ["test_00000", "test_00001"]
    assert document["overall"]["MR_o2o"] == 0.0 and document["overall"]["n_pred"] == 0
    assert "failed" in (tmp_path / "run" / "benchmark.md").read_text()


def test_wrong_input_node_and_bad_section_are_reported(tmp_path):
    with pytest.raises(PipelineError, match="input=dataset_scene"):
        run_benchmark(_compose(tmp_path / "cache", ["input=default"]), tmp_path / "run")
    with pytest.raises(ValueError, match="max_scene"):
        benchmark_config({"max_scene": 3})


def test_scan2cad_split_is_listed_with_tiers_by_count(tmp_path):
    for index, count in ((0, 2), (1, 3), (2, 6)):
        np.savez(tmp_path / f"data{index:05d}.npz", scan=np.zeros((4, 3)), shape=np.zeros((4, 3)),
                 trans=np.tile(np.eye(4), (count, 1, 1)))
    bench = benchmark_config({"split": "test", "scan2cad": {"root": str(tmp_path), "train_size": 1,
                                                            "val_size": 1, "test_size": 1}})
    scenes, info = scan2cad_scenes(bench)
    assert [(s.scene_id, s.tier) for s in scenes] == [("data00002", "5+ instances")]
    assert scenes[0].fields["pair_index"] == 2 and info["source"] == "scan2cad"
    assert scan2cad_tier(3) == "3 instances"


def test_table_renders_undefined_means_as_dashes():
    from mrg_pipeline.artefacts import Metrics

    empty = summarise([{"metrics": Metrics({}, np.zeros(0), np.zeros(0), np.zeros(0, np.int64)),
                        "seconds": None, "status": "ok"}])
    table = markdown_table({"all": empty})
    assert table.splitlines()[-1].startswith("| all | 0 | 0 | 0 | - |")


def test_metrics_subgraph_follows_fan_in_ports(tmp_path):
    from plugins.benchmark.benchmark import metrics_subgraph

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=[benchmark,learning_free]", f"cache.dir={tmp_path}"])
    entries, targets = metrics_subgraph(cfg)
    assert targets == ["evaluate"]
    assert {"estimator", "estimator_ppf", "estimator_sac", "filter", "correspondences"} <= set(entries)
    assert "export" not in entries


def test_visible_points_counts_occupied_centimetre_voxels_per_instance():
    from plugins.benchmark.benchmark import visible_points

    dense = np.zeros((50, 3)) + [0.0051, 0.0051, 0.0051]          # 50 points in one 1 cm voxel
    spread = np.column_stack([np.arange(7) * 0.01 + 0.005, np.zeros(7) + 0.005, np.zeros(7) + 0.005])
    points = np.vstack([dense, spread, [[9.0, 9.0, 9.0]]])
    labels = np.r_[np.zeros(50), np.ones(7), -1].astype(np.int32)
    np.testing.assert_array_equal(visible_points(points, labels, 3), [1, 7, 0])


def test_visibility_table_rows_and_empty_buckets():
    from plugins.benchmark.benchmark import visibility_table

    row = {**{f"n_gt_visible_{i}": float(i == 2) * 4 for i in range(5)},
           **{f"recall_visible_{i}": (0.75 if i == 2 else float("nan")) for i in range(5)}}
    table = visibility_table({"all": row})
    assert table.splitlines()[0].startswith("| tier | <5 % visible | 5-15 % visible | 15-30 % visible")
    assert table.splitlines()[-1] == "| all | - | - | 75.0 (4) | - | - |"
    assert visibility_table({"all": {"MF_o2o": 1.0}}) == ""


def test_split_is_the_planned_scenes_when_the_root_holds_more(tmp_path):
    """A root filled by a larger n_scenes (scenes are functions of their index) serves a smaller
    n_scenes: the benchmark lists the scenes that n_scenes plans, not every scene in the root."""
    from plugins.benchmark.benchmark import synthetic_scenes

    larger = benchmark_config({"split": "test", "dataset": dataclasses.asdict(tiny_dataset_config(n_scenes=3))})
    smaller = benchmark_config({"split": "test", "dataset": dataclasses.asdict(tiny_dataset_config(n_scenes=2))})
    scenes, info = synthetic_scenes(larger, tmp_path, progress=False)
    assert [s.scene_id for s in scenes] == ["test_00000", "test_00001", "test_00002"]
    fewer, other = synthetic_scenes(smaller, tmp_path, progress=False)
    assert other["root"] == info["root"]
    assert [s.scene_id for s in fewer] == ["test_00000", "test_00001"]
