"""The generality protocol: named split presets, held-out families and scanner, posed-arm records."""

import shutil
from dataclasses import replace

import numpy as np
import pytest

from plugins.dataset import splits
from plugins.dataset.loader import SceneDataset
from plugins.dataset.splits import HELD_OUT_FAMILIES, check_protocol, preset, preset_config, preset_names
from plugins.dataset.synthetic.generate import ScannerVariation, generate_dataset, scene_plan, tiny_dataset_config
from plugins.dataset.synthetic.format import read_index
from plugins.synth.catalogue import CATALOGUE

NAMED = {"generality_train", "rigid", "unseen_family", "unseen_scanner", "heavy_occlusion", "posed_small",
         "posed_medium", "posed_large", "large_arms"}


def test_every_named_split_is_a_valid_dataset_config():
    assert NAMED <= set(preset_names())
    for name in preset_names():
        cfg = preset_config(name)
        for robot in [*cfg.robots, *cfg.distractors]:
            assert robot in CATALOGUE, f"{name}: {robot}"
        if name != "generality_train":
            assert cfg.splits == ["test"] and cfg.test_fraction == 1.0
    assert preset_config("posed_medium").joint_spread_rad == pytest.approx(0.35)
    assert preset("large_arms")["tiers"]["hard"]["max_instances"] == 6


def test_protocol_holds_out_two_families_and_a_scanner():
    assert check_protocol() == []
    assert len(HELD_OUT_FAMILIES) >= 2
    train = preset_config("generality_train")
    families = {CATALOGUE[r].family for r in train.robots}
    assert not families & set(HELD_OUT_FAMILIES)
    assert {CATALOGUE[r].family for r in preset_config("unseen_family").robots} <= set(HELD_OUT_FAMILIES)


def test_protocol_check_catches_a_leak(tmp_path, monkeypatch):
    for path in splits.PRESET_DIR.glob("*.yaml"):
        shutil.copy(path, tmp_path / path.name)
    text = (tmp_path / "_generality.yaml").read_text()
    (tmp_path / "_generality.yaml").write_text(text.replace("robots: [ur3,", "robots: [kinova_jaco2, ur3,", 1)
                                                .replace("range_noise_sigma_m: [0.001, 0.005]",
                                                         "range_noise_sigma_m: [0.001, 0.007]", 1))
    monkeypatch.setattr(splits, "PRESET_DIR", tmp_path)
    problems = check_protocol()
    assert any("kinova_jaco2" in p and "kinova" in p for p in problems)
    assert any("range_noise_sigma_m" in p and "overlaps" in p for p in problems)


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="unseen_family"):
        preset_config("no_such_split")


def test_hydra_composes_a_split_into_the_benchmark(compose_config):
    cfg = compose_config(["+experiment=benchmark", "+dataset@benchmark.dataset=unseen_family"])
    assert list(cfg.benchmark.dataset.robots) == list(preset_config("unseen_family").robots)
    assert cfg.benchmark.dataset.n_scenes == 30 and cfg.benchmark.dataset.seed == 202


def test_scene_robot_spread_and_scanner_are_drawn_per_scene():
    cfg = tiny_dataset_config(n_scenes=12, robots=["ur5", "kuka_kr3"], joint_spreads=[0.0, 0.35],
                              scanner_variation=ScannerVariation(angular_step_deg=[0.8, 1.2], export_voxel_m=[0.0, 0.01]))
    from plugins.dataset.synthetic.generate import _demo_config

    demos = [_demo_config(cfg, plan) for plan in scene_plan(cfg)]
    assert {d.robot for d in demos} == {"ur5", "kuka_kr3"}
    assert {d.joint_spread_rad for d in demos} == {0.0, 0.35}
    steps = [d.scanner.angular_step_deg for d in demos]
    assert all(0.8 <= s <= 1.2 for s in steps) and len(set(steps)) == 12
    assert all("xarm7" == d.distractors[0] for d in demos)
    # the default config draws none of it: its scenes stay those of a config without these fields
    plain = [_demo_config(replace(cfg, robots=[], joint_spreads=[], scanner_variation=ScannerVariation()), p)
             for p in scene_plan(cfg)]
    assert {d.robot for d in plain} == {"ur5"} and all(d.scanner.angular_step_deg == 1.0 for d in plain)


def test_posed_dataset_records_ground_truth_joints(tmp_path):
    cfg = tiny_dataset_config(n_scenes=2, robots=["kuka_kr3"], joint_spread_rad=0.35,
                              scanner_variation=ScannerVariation(export_voxel_m=[0.01]))
    root = generate_dataset(cfg, cache_dir=tmp_path)
    index = read_index(root)
    for record in index["scenes"]:
        joints = np.array(record["joints"])
        assert joints.shape == (record["n_instances"], 6) and len(record["joint_names"]) == 6
        assert record["family"] == "kuka_kr" and record["robot"] == "kuka_kr3"
        assert record["scanner"] == {"export_voxel_m": 0.01}
        assert len(record["mounts"]) == record["n_instances"]
        assert 0 < record["point_spacing_m"] < 0.1
    sample = SceneDataset(root, "test", voxel_size=0.05)[1]
    assert sample.joints.shape == (2, 6) and sample.joint_names[0] == "joint_a1" and sample.robot == "kuka_kr3"
    assert np.allclose(sample.joints, index["scenes"][1]["joints"])


def test_bad_robot_names_fail_early():
    with pytest.raises(ValueError, match="no_such_arm"):
        generate_dataset(tiny_dataset_config(robots=["no_such_arm"]), cache_dir="/nonexistent")
    with pytest.raises(ValueError, match="scanner_variation.angular_step_deg"):
        generate_dataset(tiny_dataset_config(scanner_variation=ScannerVariation(angular_step_deg=[0.3, 0.1])),
                         cache_dir="/nonexistent")


def test_cli_generates_a_named_split(tmp_path, capsys):
    from plugins.dataset.__main__ import main

    fast = ["n_scenes=1", "workers=1", "progress=false", "scanner.visibility_samples=1000", "robots=[ur5]",
            "scanner_variation.angular_step_deg=[1.0,1.2]", "tiers.easy.max_instances=1", "cell.floor_robot_area_factor=0"]
    assert main(["--preset", "posed_small", "--cache-dir", str(tmp_path), *fast]) == 0
    root = capsys.readouterr().out.strip().splitlines()[-1]
    record = read_index(root)["scenes"][0]
    assert record["robot"] == "ur5" and record["joint_spread_rad"] == pytest.approx(0.15)
    assert 1.0 <= record["scanner"]["angular_step_deg"] <= 1.2 and len(record["joints"][0]) == 6
    assert main(["--preset", "no_such_split", "--cache-dir", str(tmp_path)]) == 2
