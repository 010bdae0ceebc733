"""+experiment=adapt: the adapted network's store and lookup (plugins/mrg/weights.py adapted_checkpoint),
the adapt_mrg and store_adapted stages (plugins/adapt), resuming a killed adaptation."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from mrg_pipeline.cache import Cache, file_content_hash
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.runner import compute_keys, run_pipeline
from plugins.adapt import adapt as adapt_module
from plugins.adapt.adapt import AdaptConfig, StoreAdaptedConfig, _better, _mix, adapt, store_adapted
from plugins.dataset.synthetic.generate import tiny_dataset_config
from plugins.mrg.config import config_to_dict
from plugins.mrg.model import MRGNet
from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, weights_from_checkpoint
from plugins.mrg.weights import adapted_checkpoint, adapted_path

from .conftest import tiny_config


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    cfg = tiny_config(norm_statistics="fixed")
    path = tmp_path_factory.mktemp("adapt_weights") / "tiny.pt"
    torch.save({"model": MRGNet(cfg).state_dict(), "config": config_to_dict(cfg), "step": 3}, path)
    return str(path)


@pytest.fixture(scope="module")
def robot_stl(tmp_path_factory):
    """A small arm as a mesh file, as a user exports one (the UR5 at home)."""
    import trimesh

    from plugins.synth.robots import load_robot

    vertices, faces = load_robot("ur5")
    path = tmp_path_factory.mktemp("robot") / "arm.stl"
    trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False).export(path)
    return str(path)


def _store(store: Path, model, checkpoint) -> Path:
    path = adapted_path(model, str(store))
    path.parent.mkdir(parents=True)
    shutil.copyfile(checkpoint, path)
    return path


def test_the_lookup_finds_the_network_stored_for_the_same_model_content(tmp_path, robot_stl, tiny_checkpoint):
    store = str(tmp_path / "store")
    assert adapted_checkpoint(robot_stl, store) == DEFAULT_CHECKPOINT       # no store yet
    stored = _store(tmp_path / "store", robot_stl, tiny_checkpoint)
    assert stored.parent.name == file_content_hash(robot_stl)
    assert adapted_checkpoint(robot_stl, store) == str(stored)
    copy = tmp_path / "elsewhere" / "renamed.stl"                           # same content, other path
    copy.parent.mkdir()
    shutil.copyfile(robot_stl, copy)
    assert adapted_checkpoint(str(copy), store) == str(stored)
    other = tmp_path / "other.stl"                                          # other content
    other.write_bytes(Path(robot_stl).read_bytes() + b"\n")
    assert adapted_checkpoint(str(other), store) == DEFAULT_CHECKPOINT
    for no_single_file in (None, ["a.stl", "b.stl"], str(tmp_path / "missing.stl")):
        assert adapted_checkpoint(no_single_file, store) == DEFAULT_CHECKPOINT


def test_a_contract_run_of_the_model_uses_it_and_its_manifest_names_it(compose_config, tmp_path, monkeypatch,
                                                                     robot_stl, tiny_checkpoint):
    monkeypatch.chdir(tmp_path)                            # the store is runs/adapted of the run's directory
    stored = _store(tmp_path / "runs" / "adapted", robot_stl, tiny_checkpoint)
    scene = tmp_path / "scan.xyz"
    scene.write_text("0 0 0\n1 0 0\n0 1 0\n")
    cfg = compose_config([f"input.scene={scene}", f"input.model={robot_stl}"])
    assert Path(OmegaConf.to_container(cfg, resolve=True)["mrg_weights"]["checkpoint"]).resolve() == stored
    pipeline = build_pipeline(cfg)
    # the adapted network takes the first network's place; the catalogue network stays beside it
    assert pipeline.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights"),
                                                              ("mrg_weights_catalogue", "weights")]
    result = run_pipeline(pipeline, Cache(tmp_path / "cache"), requested=[], progress=False)
    stages = {row["name"]: row for row in result.manifest()["stages"]}
    assert Path(stages["mrg_weights"]["files"]["checkpoint"]).resolve() == stored
    assert Path(stages["input"]["files"]["model"]) == Path(robot_stl)
    key = compute_keys(pipeline)["estimator"]
    # mrg_weights.checkpoint= still overrides; the demo (no model file) gets the shipped network
    given = compose_config([f"input.scene={scene}", f"input.model={robot_stl}",
                            f"mrg_weights.checkpoint={DEFAULT_CHECKPOINT}"])
    assert OmegaConf.to_container(given, resolve=True)["mrg_weights"]["checkpoint"] == DEFAULT_CHECKPOINT
    assert compute_keys(build_pipeline(given))["estimator"] != key
    demo = compose_config([])
    assert OmegaConf.to_container(demo, resolve=True)["mrg_weights"]["checkpoint"] == DEFAULT_CHECKPOINT
    demo_stages = {row["name"]: row for row in
                   run_pipeline(build_pipeline(demo), Cache(tmp_path / "cache"), requested=[],
                                progress=False).manifest()["stages"]}
    assert "files" not in demo_stages["input"]             # the demo reads no file


def test_store_writes_a_checkpoint_the_pipeline_loads_and_rewrites_a_removed_one(tmp_path, robot_stl,
                                                                              tiny_checkpoint):
    weights = weights_from_checkpoint(tiny_checkpoint)
    config = StoreAdaptedConfig(model=robot_stl, store_dir=str(tmp_path / "store"))
    out = store_adapted(config, weights)
    path = adapted_path(robot_stl, str(tmp_path / "store"))
    assert json.loads(out["stored"].files["adapted.json"])["checkpoint"] == str(path)
    assert weights_from_checkpoint(str(path)).digest() == weights.digest()
    # the stage's key follows the stored file: removed, the key changes and the stage runs again
    from plugins.adapt.adapt import _store_state

    present = _store_state(config)
    path.unlink()
    assert _store_state(config) == "missing" != present


def test_mix_spreads_the_replay_samples_and_keeps_every_sample():
    target = [Path(f"t{i}") for i in range(6)]
    replay = [Path(f"r{i}") for i in range(2)]
    mixed = _mix(target, replay)
    assert sorted(map(str, mixed)) == sorted(map(str, target + replay))
    positions = [i for i, p in enumerate(mixed) if str(p).startswith("r")]
    assert positions[0] > 0 and positions[1] - positions[0] >= 3       # not bunched at one end
    assert _mix(target, []) == target


def test_the_best_epoch_wins_and_noise_is_no_gain():
    shipped = {"recall": 0.8, "coarse_inlier_ratio": 0.5}
    assert _better({"recall": 0.9, "coarse_inlier_ratio": 0.1}, shipped)
    assert not _better({"recall": 0.8, "coarse_inlier_ratio": 0.5000001}, shipped)
    assert not _better({"recall": 0.7, "coarse_inlier_ratio": 0.9}, shipped)


def _tiny_adapt(tmp_path, robot_stl, tiny_checkpoint, **overrides) -> AdaptConfig:
    cells = tiny_dataset_config(distractors=[], tier_cycle=["easy"])
    values = dict(model=robot_stl, init_weights=tiny_checkpoint, cells=cells, train_scenes=1, val_scenes=1,
                  augmentations=1, replay_scenes=0, max_epochs=2, work_dir=str(tmp_path / "store"), workers=1,
                  progress=False)
    values.update(overrides)
    return AdaptConfig(**values)


def test_bad_model_fails_early_with_the_field(tmp_path, tiny_checkpoint, robot_stl):
    with pytest.raises(ValueError, match="input.model is not set"):
        adapt(AdaptConfig(model=None, init_weights=tiny_checkpoint))
    with pytest.raises(ValueError, match="is not a file"):
        adapt(AdaptConfig(model=str(tmp_path / "nope.stl"), init_weights=tiny_checkpoint))
    with pytest.raises(ValueError, match="budget_minutes"):
        adapt(AdaptConfig(model=robot_stl, budget_minutes=0, init_weights=tiny_checkpoint))


@pytest.mark.slow
def test_adapt_trains_on_the_mix_validates_chooses_and_resumes_a_killed_run(tmp_path, robot_stl, tiny_checkpoint,
                                                                          monkeypatch):
    config = _tiny_adapt(tmp_path, robot_stl, tiny_checkpoint, replay_scenes=1, replay_augmentations=1,
                         replay_angular_step_deg=1.0, replay_robots=["ur5"])
    real = adapt_module._validate

    def killed_at_epoch_2(weights_file, samples, train_cfg):
        if "epoch_02" in weights_file:
            raise KeyboardInterrupt
        return real(weights_file, samples, train_cfg)

    monkeypatch.setattr(adapt_module, "_validate", killed_at_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        adapt(config)
    work = next((tmp_path / "store" / file_content_hash(robot_stl)).glob("work-*"))
    assert [row["epoch"] for row in json.loads((work / "validation.json").read_text())] == [0, 1]
    spent = json.loads((work / "state.json").read_text())["seconds"]
    assert spent > 0

    monkeypatch.setattr(adapt_module, "_validate", real)
    report = adapt(config)                                                   # the same command again
    assert [row["epoch"] for row in report["validation"]] == [0, 1, 2]
    assert report["chosen_epoch"] in (0, 1, 2) and Path(report["weights"]).is_file()
    assert report["kept_starting_network"] == (report["chosen_epoch"] == 0)
    steps_per_epoch = report["training_samples"] + report["replay_samples"]  # the robot's and the replay's
    assert report["replay_samples"] == 1 and report["training_samples"] == 1
    with (work / "train" / "loss.csv").open() as stream:
        steps = [int(line.split(",")[0]) for line in stream.read().splitlines()[1:]]
    assert steps == list(range(1, 2 * steps_per_epoch + 1))                 # no epoch trained twice
    assert json.loads((work / "state.json").read_text())["seconds"] >= spent  # the budget counts both runs
    assert (work / "epoch_01.pt").is_file() and (work / "epoch_02.pt").is_file()


@pytest.mark.slow
def test_the_experiment_stores_the_network_for_the_model(compose_config, tmp_path, robot_stl, tiny_checkpoint):
    store = tmp_path / "store"
    cells = dataclasses.asdict(tiny_dataset_config(distractors=[], tier_cycle=["easy"]))
    overrides = ["+experiment=adapt", f"input.model={robot_stl}", f"adapt.init_weights={tiny_checkpoint}",
                 f"adapt.work_dir={store}", f"adapt_store.store_dir={store}", "adapt.train_scenes=1",
                 "adapt.val_scenes=1", "adapt.augmentations=1", "adapt.replay_scenes=0", "adapt.max_epochs=1",
                 "adapt.workers=1", "adapt.progress=false", "adapt.cells.tiers.easy.min_stations=2",
                 "adapt.cells.tiers.easy.max_stations=2", "adapt.cells.tier_cycle=[easy]",
                 f"adapt.cells.scanner.angular_step_deg={cells['scanner']['angular_step_deg']}",
                 "adapt.cells.scanner.visibility_samples=3000", "adapt.cells.scanner_variation.angular_step_deg=[]",
                 "adapt.cells.cell.floor_x_m=8.0", "adapt.cells.cell.floor_y_m=6.0", "adapt.cells.distractors=[]"]
    cfg = compose_config(overrides)
    pipeline = build_pipeline(cfg)
    assert set(pipeline.nodes) == {"adapt", "adapt_store"}
    result = run_pipeline(pipeline, Cache(tmp_path / "cache"), progress=False)
    stored = adapted_path(robot_stl, str(store))
    assert stored.is_file()
    report = json.loads(result.outputs["adapt"]["report"].files["adapt.json"])
    assert weights_from_checkpoint(str(stored)).digest() == \
        weights_from_checkpoint(report["weights"]).digest()
    assert adapted_checkpoint(robot_stl, str(store)) == str(stored)


@pytest.mark.slow
def test_a_spent_budget_trains_no_epoch_and_keeps_the_starting_network(tmp_path, robot_stl, tiny_checkpoint):
    report = adapt(_tiny_adapt(tmp_path, robot_stl, tiny_checkpoint, budget_minutes=1e-4, max_epochs=3))
    assert [row["epoch"] for row in report["validation"]] == [0]
    assert report["kept_starting_network"] and report["weights"] == tiny_checkpoint
    spent = json.loads((Path(report["work_dir"]) / "state.json").read_text())["seconds"]
    assert spent >= 60 * 1e-4


def test_the_top_level_progress_switch_reaches_the_adaptation(compose_config, robot_stl):
    quiet = compose_config(["+experiment=adapt", f"input.model={robot_stl}", "progress=false"])
    assert quiet.adapt.progress is False
    assert compose_config(["+experiment=adapt", f"input.model={robot_stl}", "progress=true"]).adapt.progress is True
