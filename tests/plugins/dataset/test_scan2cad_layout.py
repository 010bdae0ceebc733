"""Synthetic scenes in PointCLM's Scan2CAD layout (make_layout.py), read back by the adapter and run
end to end through ``+experiment=benchmark input=scan2cad_pair``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from plugins.dataset.scan2cad.layout import instance_count, pair_file, read_correspondences, read_pair
from plugins.dataset.scan2cad.make_layout import (
    CORRESPONDENCE_FILE, SHAPE_SAMPLES, first_per_voxel, topk_correspondences, write_layout,
)
from plugins.dataset.scan2cad.load_pair import Scan2CadPairConfig, load_scan2cad_pair


def test_first_point_per_voxel():
    points = np.array([[0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0], [0.011, 0.001, 0.0]])
    assert first_per_voxel(points, 0.025).tolist() == [0, 2]


def test_topk_is_make_correspondences_rule():
    rng = np.random.default_rng(0)
    scan_ft, shape_ft = rng.normal(size=(50, 8)), rng.normal(size=(20, 8))
    table = topk_correspondences(scan_ft, shape_ft, 10, block=7)
    sim = scan_ft @ shape_ft.T
    best = np.argsort(-sim.max(axis=1), kind="stable")[:10]
    assert table.dtype == np.int64 and table.shape == (10, 2)
    assert table[:, 1].tolist() == best.tolist()                  # the scan points of highest best similarity
    assert table[:, 0].tolist() == sim[best].argmax(axis=1).tolist()  # each with its most similar shape point


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    from plugins.dataset.synthetic.format import read_index, scene_path
    from plugins.dataset.synthetic.generate import generate_dataset, tiny_dataset_config

    base = tmp_path_factory.mktemp("s2c")
    config = dataclasses.replace(tiny_dataset_config(n_scenes=2), tier_cycle=["medium", "easy"])
    root = generate_dataset(config, cache_dir=base / "cache")
    files = [scene_path(root, "test", r["scene_id"]) for r in read_index(root)["scenes"]]
    return write_layout(files, base / "scan2cad"), files, base


def test_files_are_laid_out_as_pointclms_scripts_write_them(layout):
    from plugins.dataset.synthetic.format import read_scene_file

    out, files, _ = layout
    table = np.load(out / CORRESPONDENCE_FILE)
    assert table.ndim == 3 and table.shape[0] == len(files) and table.shape[2] == 2 and table.dtype == np.int64
    for index, scene_file in enumerate(files):
        truth = read_scene_file(scene_file, ("ground_truth",))["ground_truth"]
        with np.load(pair_file(out / "raw", index)) as raw:         # make_scan2cad.py's output
            assert sorted(raw.files) == ["scan", "shape", "trans"] and raw["shape"].shape == (SHAPE_SAMPLES, 3)
            assert raw["scan"].dtype == np.float64
        with np.load(pair_file(out, index)) as extracted:          # extract_feature.py's --save_root
            assert sorted(extracted.files) == ["scan", "scan_ft", "shape", "shape_ft", "trans"]
            assert len(extracted["scan_ft"]) == len(extracted["scan"])
            assert len(extracted["shape_ft"]) == len(extracted["shape"])
        pair = read_pair(pair_file(out, index))
        assert np.allclose(pair.trans, truth.transforms) and instance_count(pair_file(out, index)) == len(truth)
        rows = read_correspondences(out / CORRESPONDENCE_FILE, index)
        assert rows[:, 0].max() < len(pair.shape) and rows[:, 1].max() < len(pair.scan)
        # the stage takes the pair with its correspondences (the adapter's index check passes)
        ports = load_scan2cad_pair(Scan2CadPairConfig(pair_file=str(pair_file(out, index)),
                                                      correspondences_file=str(out / CORRESPONDENCE_FILE)))
        assert len(ports["correspondences"]) == table.shape[1] and len(ports["ground_truth"]) == len(truth)


@pytest.mark.slow
def test_benchmark_runs_end_to_end_on_the_layout(layout):
    from hydra import compose, initialize_config_dir

    from plugins.benchmark.benchmark import run_benchmark
    from mrg_pipeline.config import conf_dir, register_schemas

    out, files, base = layout
    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=[
            "+experiment=benchmark", "input=scan2cad_pair", f"benchmark.scan2cad.root={out}",
            "+benchmark.scan2cad.train_size=0", "+benchmark.scan2cad.val_size=0",
            f"+benchmark.scan2cad.test_size={len(files)}", "evaluate.translation_threshold_m=0.1", "filter.theta=0.7",
            f"cache.dir={base / 'cache'}", "progress=false"])
    document = run_benchmark(cfg, base / "run")
    assert document["dataset"]["source"] == "scan2cad"
    assert [s["scene_id"] for s in document["scenes"]] == ["data00000", "data00001"]
    assert document["overall"]["n_gt"] == 3          # a 2-robot and a 1-robot scene
    assert document["overall"]["MR_o2o"] > 0           # the pipeline finds robots in the pair files
    assert (base / "run" / "benchmark.md").is_file()
