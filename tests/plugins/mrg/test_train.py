"""Training loop: determinism, resumption after a kill, logs, config errors."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from plugins.mrg.train import TrainConfig, epoch_order, main, train

from .conftest import tiny_config


def _config(out_dir, **overrides) -> TrainConfig:
    values = dict(model=tiny_config(), out_dir=str(out_dir), epochs=2, checkpoint_every=2, progress=False, lr=1e-3,
                  seed=5)
    values.update(overrides)
    return TrainConfig(**values)


def _totals(result):
    return [row["total"] for row in result["losses"]]


def test_same_seed_same_losses_other_seed_other_losses(toy_sample_files, tmp_path):
    a = train(_config(tmp_path / "a", max_steps=3), toy_sample_files)
    b = train(_config(tmp_path / "b", max_steps=3), toy_sample_files)
    c = train(_config(tmp_path / "c", max_steps=3, seed=6), toy_sample_files)
    assert _totals(a) == _totals(b)
    assert _totals(a) != _totals(c)
    assert a["step"] == 3


def test_resume_after_a_kill_continues_exactly(toy_sample_files, tmp_path):
    # Uninterrupted: 5 steps (epochs of 3 samples: crosses an epoch boundary and an lr decay).
    full = train(_config(tmp_path / "full", max_steps=5), toy_sample_files)
    # Killed during step 5: steps 1-4 ran, the last checkpoint is the end of epoch 0 (step 3), so
    # step 4 is lost and must be replayed identically (model, optimiser, scheduler, RNG restored).
    killed_dir = tmp_path / "killed"
    first = train(_config(killed_dir, max_steps=5, checkpoint_every=10), toy_sample_files, stop_after=4)
    assert first["step"] == 4
    assert torch.load(killed_dir / "checkpoint.pt", weights_only=False)["step"] == 3
    resumed = train(_config(killed_dir, max_steps=5, checkpoint_every=10), toy_sample_files)
    assert _totals(first) == _totals(full)[:4]
    assert _totals(resumed) == _totals(full)[3:]
    with (killed_dir / "loss.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5]
    assert float(rows[3]["lr"]) == pytest.approx(1e-3 * 0.95)  # decayed after epoch 0
    assert (killed_dir / "loss.png").stat().st_size > 0
    state = torch.load(killed_dir / "model.pt", weights_only=False)
    assert set(state) == {"model", "config", "step"} and state["step"] == 5


def test_epoch_weights_are_kept_when_asked_and_equal_that_epochs_weights(toy_sample_files, tmp_path):
    # Epochs of 3 samples: 7 steps end epochs 1 and 2 and stop inside epoch 3.
    kept = train(_config(tmp_path / "kept", max_steps=7, epochs=3, keep_epoch_weights=True), toy_sample_files)
    assert sorted(p.name for p in (tmp_path / "kept").glob("model_epoch_*.pt")) == ["model_epoch_1.pt",
                                                                                   "model_epoch_2.pt"]
    at_six = train(_config(tmp_path / "six", max_steps=6), toy_sample_files)
    snapshot = torch.load(tmp_path / "kept" / "model_epoch_2.pt", weights_only=False)
    final = torch.load(tmp_path / "six" / "model.pt", weights_only=False)
    assert snapshot["step"] == 6 and kept["step"] == 7 and at_six["step"] == 6
    assert all(torch.equal(snapshot["model"][name], final["model"][name]) for name in final["model"])
    train(_config(tmp_path / "plain", max_steps=3), toy_sample_files)
    assert not list((tmp_path / "plain").glob("model_epoch_*.pt"))


def test_resume_discards_log_rows_after_the_checkpoint(toy_sample_files, tmp_path):
    out = tmp_path / "run"
    train(_config(out, max_steps=2), toy_sample_files)             # checkpoint at step 2
    with (out / "loss.csv").open("a") as stream:                    # a row from after the checkpoint
        stream.write("3,1,0.001,9,9,9,9,0.1\n")
    resumed = train(_config(out, max_steps=4), toy_sample_files)
    with (out / "loss.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert float(rows[2]["total"]) == pytest.approx(resumed["losses"][0]["total"])


def test_epoch_order_is_a_pure_permutation():
    assert sorted(epoch_order(0, 3, 10).tolist()) == list(range(10))
    assert epoch_order(0, 3, 10).tolist() == epoch_order(0, 3, 10).tolist()
    assert epoch_order(0, 3, 10).tolist() != epoch_order(0, 4, 10).tolist()


def test_config_errors_name_the_field(tmp_path, capsys):
    with pytest.raises(ValueError, match="train.epochs"):
        train(_config(tmp_path, epochs=0), [])
    with pytest.raises(ValueError, match="train.model.tau"):
        train(_config(tmp_path, model=tiny_config(tau=1.5)), [])
    with pytest.raises(ValueError, match="train.robots: 'ur11' is neither a builtin robot"):
        train(_config(tmp_path, source="demo", robots=["ur10", "ur11"]), [])
    assert main(["--help"]) == 0
    assert "checkpoint_every" in capsys.readouterr().out


def test_several_robots_take_turns_over_the_scenes_and_name_their_own_samples(tmp_path, monkeypatch):
    """robots=[a, b]: scene i of a split is a cell around robots[i % 2], and the sample folder
    differs from the single-robot one."""
    from types import SimpleNamespace

    from plugins.mrg import train as train_module
    from plugins.synth import demo

    made = []

    def fake_demo(config):
        made.append(config.robot)
        return SimpleNamespace(scene_points=np.zeros((3, 3)), scene_labels=np.zeros(3, np.int64),
                               model_vertices=np.zeros((3, 3)), model_faces=np.zeros((1, 3), np.int64),
                               gt_poses=np.eye(4)[None])

    monkeypatch.setattr(demo, "make_demo_scene", fake_demo)
    cfg = _config(tmp_path, source="demo", scenes=3, val_scenes=2, robots=["ur10", "panda"])
    for split, count in (("train", 3), ("val", 2)):
        assert train_module._available_scenes(cfg, split) == count
        for index in range(count):
            train_module._raw_scene(cfg, split, index)
    assert made == ["ur10", "panda", "ur10", "ur10", "panda"]
    assert train_module._data_key(cfg, "train") != train_module._data_key(dataclasses.replace(cfg, robots=[]), "train")


def test_surface_fraction_samples_that_share_of_scenes_from_the_meshes(tmp_path, monkeypatch):
    """surface_fraction: scenes drawn per seed are sampled all around (scanner.mode "surface") at a
    density inside surface_density_per_m2; the others are scanned as before, and the sample folder
    has its own name."""
    from types import SimpleNamespace

    from plugins.mrg import train as train_module
    from plugins.synth import demo

    made = []

    def fake_demo(config):
        made.append((config.scanner.mode, config.scanner.surface_density_per_m2))
        return SimpleNamespace(scene_points=np.zeros((3, 3)), scene_labels=np.zeros(3, np.int64),
                               model_vertices=np.zeros((3, 3)), model_faces=np.zeros((1, 3), np.int64),
                               gt_poses=np.eye(4)[None])

    monkeypatch.setattr(demo, "make_demo_scene", fake_demo)
    cfg = _config(tmp_path, source="demo", scenes=40, surface_fraction=0.3, surface_density_per_m2=[4000.0, 5000.0])
    for index in range(cfg.scenes):
        train_module._raw_scene(cfg, "train", index)
    surface = [density for mode, density in made if mode == "surface"]
    assert 4 <= len(surface) <= 20 and all(4000.0 <= density <= 5000.0 for density in surface)
    assert {mode for mode, _ in made} == {"surface", "tls"}
    made.clear()
    for index in range(cfg.scenes):
        train_module._raw_scene(dataclasses.replace(cfg, surface_fraction=0.0), "train", index)
    assert {mode for mode, _ in made} == {"tls"}
    plain = dataclasses.replace(cfg, surface_fraction=0.0)
    assert train_module._data_key(cfg, "train") != train_module._data_key(plain, "train")
    assert train_module._data_key(plain, "train") == train_module._data_key(
        dataclasses.replace(plain, surface_density_per_m2=[1.0, 2.0]), "train")   # unused: the old name
    with pytest.raises(ValueError, match="train.surface_fraction"):
        train(dataclasses.replace(cfg, surface_fraction=1.5), [])
    with pytest.raises(ValueError, match="train.surface_density_per_m2"):
        train(dataclasses.replace(cfg, surface_density_per_m2=[5.0, 1.0]), [])


def test_warm_start_takes_the_weights_not_the_optimiser(toy_sample_files, tmp_path):
    trained = train(_config(tmp_path / "a", max_steps=2), toy_sample_files)
    source = tmp_path / "a" / "model.pt"
    warm = train(_config(tmp_path / "b", max_steps=2, init_weights=str(source)), toy_sample_files)
    again = train(_config(tmp_path / "c", max_steps=2, init_weights=str(source)), toy_sample_files)
    cold = train(_config(tmp_path / "d", max_steps=2), toy_sample_files)
    assert _totals(warm) == _totals(again) and _totals(warm) != _totals(cold)
    assert _totals(cold) == _totals(trained)
    assert warm["step"] == 2  # steps count from 0: the optimiser and schedule start afresh
    with pytest.raises(ValueError, match="train.init_weights .* is not a file"):
        train(_config(tmp_path / "e", init_weights=str(tmp_path / "missing.pt")), toy_sample_files)
    from plugins.mrg.model import CheckpointError

    with pytest.raises(CheckpointError, match=r"train.init_weights .*init_dim"):
        train(_config(tmp_path / "f", model=tiny_config(init_dim=16), init_weights=str(source)), toy_sample_files)


def test_partial_warm_start_loads_the_tensors_that_fit_another_architecture(toy_sample_files, tmp_path):
    import json

    from plugins.mrg.model import CheckpointError, MRGNet

    train(_config(tmp_path / "a", model=tiny_config(embedding_nmm="age"), max_steps=1), toy_sample_files)
    source = tmp_path / "a" / "model.pt"
    other = tiny_config(voxel_size=0.07, embedding_nmm="geo")
    with pytest.raises(CheckpointError, match=r"embedding_nmm.*init_partial=true"):
        train(_config(tmp_path / "b", model=other, max_steps=1, init_weights=str(source)), toy_sample_files)
    cfg = _config(tmp_path / "c", model=other, max_steps=1, init_weights=str(source), init_partial=True)
    from plugins.mrg import train as train_module

    net = MRGNet(other)
    state = torch.load(source, weights_only=False)
    report = train_module.load_fitting_weights(net, state)
    own = net.state_dict()
    # the age embedding's layers have no counterpart in a geo embedding: they stay random, the rest is loaded
    assert report["initialised"] and all(name.startswith("transformer.embed_nmm.") for name in report["initialised"])
    assert all(name.startswith("transformer.embed_nmm.") for name in report["unused"])
    assert all(torch.equal(own[name], state["model"][name]) for name in report["loaded"])
    assert len(report["loaded"]) > 0.9 * len(own)
    result = train(cfg, toy_sample_files)
    assert result["step"] == 1
    assert json.loads((tmp_path / "c" / "warm_start.json").read_text())["initialised"] == report["initialised"]


def test_fixed_norm_statistics_are_calibrated_from_a_batch_network_and_resume_exactly(toy_sample_files, tmp_path):
    """norm_statistics=fixed, warm-started from a batch-statistics network: the norms are measured
    before the first step and at every epoch start; a killed run resumes to the same losses."""
    from plugins.mrg.model import MRGNet

    train(_config(tmp_path / "batch", max_steps=1), toy_sample_files)
    fixed = tiny_config(norm_statistics="fixed")
    settings = dict(model=fixed, max_steps=5, init_weights=str(tmp_path / "batch" / "model.pt"), init_partial=True,
                    calibration_samples=2)
    full = train(_config(tmp_path / "full", **settings), toy_sample_files)
    net = MRGNet(fixed)
    net.load_state_dict(torch.load(tmp_path / "full" / "model.pt", weights_only=False)["model"])
    norms = [m for name, m in net.backbone.named_modules() if hasattr(m, "fixed_mean")]
    assert norms and all(bool(m.calibrated) for m in norms)
    assert all(float(m.fixed_var.min()) > 0 for m in norms) and any(float(m.fixed_mean.abs().max()) > 0 for m in norms)
    report = json.loads((tmp_path / "full" / "warm_start.json").read_text())
    assert all(name.endswith(("fixed_mean", "fixed_var", "calibrated")) for name in report["initialised"])
    first = train(_config(tmp_path / "killed", checkpoint_every=10, **settings), toy_sample_files, stop_after=4)
    resumed = train(_config(tmp_path / "killed", checkpoint_every=10, **settings), toy_sample_files)
    assert _totals(first) == _totals(full)[:4] and _totals(resumed) == _totals(full)[3:]


def test_evaluation_counts_recalled_instances(toy_sample_files):
    from plugins.mrg.model import MRGNet
    from plugins.mrg.train import evaluate_samples

    class Oracle(MRGNet):
        """Returns the GT poses (one slightly off in rotation) as its hypotheses."""

        def forward(self, batch, cfg=None):
            truth = batch["gt"]["transforms"].clone()
            tilt = torch.tensor([[1.0, 0, 0], [0, 0.9, -0.4359], [0, 0.4359, 0.9]])  # ~25.8 deg about x
            truth[0, :3, :3] = truth[0, :3, :3] @ tilt
            n_q, n_p = batch["gt"]["overlap"].shape
            return {"transforms": truth, "coarse": {"model": torch.zeros(4, dtype=torch.long),
                                                    "scene": torch.zeros(4, dtype=torch.long), "grown": True}}

    metrics = evaluate_samples(Oracle(tiny_config()), toy_sample_files[:1], _config("unused"), "cpu")
    present = torch.unique(torch.load(toy_sample_files[0], weights_only=False)["scene"]["fine_labels"])
    present = present[present >= 0]
    expected = (len(present) - int(0 in present.tolist())) / len(present)   # instance 0 is 25 deg off
    assert metrics["recall"] == pytest.approx(expected)
    assert metrics["grown"] == 1.0 and metrics["hypotheses"] == 3
    # the oracle predicts no mask: its precision and recall are undefined, not 0 or 1
    assert np.isnan(metrics["mask_precision"]) and np.isnan(metrics["mask_recall"])


def test_two_ranks_train_with_ddp_and_rank_0_writes(toy_sample_files, tmp_path):
    """torchrun's contract (RANK, WORLD_SIZE, MASTER_ADDR/PORT per process), on CPU with gloo."""
    import json
    import os
    import socket
    import subprocess
    import sys

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    out = tmp_path / "ddp"
    script = (
        "import json, sys, torch\n"
        "torch.set_num_threads(1)\n"
        "from plugins.mrg.train import TrainConfig, train\n"
        "from tests.plugins.mrg.conftest import tiny_config\n"
        "args = json.loads(sys.argv[1])\n"
        "cfg = TrainConfig(model=tiny_config(), out_dir=args['out'], epochs=2, checkpoint_every=100, progress=False,\n"
        "                  lr=1e-3, seed=5)\n"
        "result = train(cfg, [__import__('pathlib').Path(p) for p in args['samples']])\n"
        "print('RESULT', json.dumps({'step': result['step'], 'totals': [r['total'] for r in result['losses']]}))\n")
    argument = json.dumps({"out": str(out), "samples": [str(p) for p in toy_sample_files]})
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    processes = [subprocess.Popen(
        [sys.executable, "-c", script, argument], cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1",
             "MASTER_PORT": str(port), "PYTHONPATH": repo, "OMP_NUM_THREADS": "1"}) for rank in (0, 1)]
    results = []
    for process in processes:
        stdout, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, stderr[-3000:]
        results.append(json.loads(stdout.split("RESULT", 1)[1]))
    # 3 samples over 2 ranks: 2 steps per epoch, 2 epochs
    assert [r["step"] for r in results] == [4, 4]
    assert results[0]["totals"] != results[1]["totals"]  # each rank saw its own samples
    assert all(torch.isfinite(torch.tensor(r["totals"])).all() for r in results)
    written = read_rows(out / "loss.csv")
    assert [int(row["step"]) for row in written] == [1, 2, 3, 4]
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    assert state["step"] == 4 and not any(key.startswith("module.") for key in state["model"])
    assert (out / "model.pt").is_file()


def read_rows(path):
    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def test_crop_grows_with_a_large_model_and_names_its_own_samples(tmp_path):
    """crop_model_factor: a model wider than crop_radius / factor gets a crop of factor times its
    horizontal radius (a 3 m arm stays whole); smaller models and factor 0 keep crop_radius."""
    from plugins.mrg import train as train_module

    cfg = _config(tmp_path, crop_radius=3.0, crop_model_factor=2.5)
    cobot = np.array([[0.6, 0.0, 1.0], [0.0, -0.4, 0.2]])
    large = np.array([[0.0, 2.4, 1.0], [1.6, 1.2, 2.9], [0.0, 0.0, 0.0]])   # 2.0 m and 2.4 m from the axis
    assert train_module.sample_crop_radius(cfg, cobot) == 3.0
    assert train_module.sample_crop_radius(cfg, large) == pytest.approx(6.0)
    off = dataclasses.replace(cfg, crop_model_factor=0.0)
    assert train_module.sample_crop_radius(off, large) == 3.0
    assert train_module.sample_crop_radius(dataclasses.replace(cfg, crop_radius=0.0), large) == 0.0  # whole scans
    assert train_module._data_key(cfg, "train") != train_module._data_key(off, "train")
    with pytest.raises(ValueError, match="train.crop_model_factor"):
        train(dataclasses.replace(cfg, crop_model_factor=-1.0), [])


def test_samples_built_in_several_processes_equal_those_built_in_one(tmp_path):
    """sample_processes=2 builds the scenes of a dataset in two processes; every sample file holds
    the same tensors as the one-process build, and a rerun reuses them."""
    from plugins.dataset.synthetic.generate import generate_dataset, tiny_dataset_config
    from plugins.mrg import train as train_module
    from plugins.mrg.data import load_sample

    root = generate_dataset(tiny_dataset_config(n_scenes=3, train_fraction=1.0, test_fraction=0.0, splits=["train"]),
                            cache_dir=tmp_path / "cache")
    common = dict(source="dataset", dataset_root=str(root), scenes=3, augmentations=2, val_scenes=0,
                  crop_radius=2.0, workers=1)
    one = train_module.prepare_samples(_config(tmp_path / "a", data_dir=str(tmp_path / "one"), **common))
    two = train_module.prepare_samples(_config(tmp_path / "b", data_dir=str(tmp_path / "two"), sample_processes=2,
                                               **common))
    assert len(one) == len(two) == 6
    for a, b in zip(one, two):
        left, right = load_sample(a), load_sample(b)
        flat_left, flat_right = _flatten(left), _flatten(right)
        assert flat_left.keys() == flat_right.keys()
        for name, value in flat_left.items():
            other = flat_right[name]
            if isinstance(value, torch.Tensor):
                assert torch.equal(value, other), name
            else:
                assert value == other, name
    stamps = [path.stat().st_mtime_ns for path in two]
    assert train_module.prepare_samples(_config(tmp_path / "b", data_dir=str(tmp_path / "two"), sample_processes=2,
                                                **common)) == two
    assert [path.stat().st_mtime_ns for path in two] == stamps
    with pytest.raises(ValueError, match="train.sample_processes"):
        train(_config(tmp_path / "c", sample_processes=0), [])


def _flatten(value, prefix=""):
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
        return out
    if isinstance(value, (list, tuple)):
        out = {}
        for index, item in enumerate(value):
            out.update(_flatten(item, f"{prefix}{index}."))
        return out
    return {prefix: value}
