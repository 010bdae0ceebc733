"""The mrg_matching stage: registration, checkpoint handling, output types and world-frame semantics."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, NetworkWeights, PointCloud
from mrg_pipeline.geometry import world_to_local
from mrg_pipeline.registry import REGISTRY, key_fields, load_plugins
from plugins.mrg import matching, orientations, runtime
from plugins.mrg import checkpoint_io
from plugins.mrg.checkpoint_io import weights_from_checkpoint
from plugins.mrg.config import config_to_dict
from plugins.mrg.model import MRGNet
from plugins.mrg.matching import mrg_matching, MRGMatchingConfig

from .conftest import tiny_config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    cfg = tiny_config()
    path = tmp_path_factory.mktemp("mrg_ckpt") / "tiny.pt"
    torch.save({"model": MRGNet(cfg).state_dict(), "config": config_to_dict(cfg)}, path)
    return str(path)


def _config(**overrides) -> MRGMatchingConfig:
    return MRGMatchingConfig(k=8, num_correspondences=16, max_candidate_points=32, sinkhorn_iterations=20,
                             threads=1, **overrides)


def _match(checkpoint: str, config: MRGMatchingConfig, model, scene) -> dict:
    """mrg_matching on the network of ``checkpoint``, given as the pipeline gives it (mrg_weights)."""
    return mrg_matching(config, model=model, scene=scene, weights=weights_from_checkpoint(checkpoint))


def test_stage_is_registered_with_its_ports():
    load_plugins()
    spec = REGISTRY.get("mrg_matching")
    assert spec.inputs == {"model": PointCloud, "scene": PointCloud, "weights": NetworkWeights}
    assert spec.optional_inputs == ()  # the network comes from the weights port only
    assert spec.outputs == {"hypotheses": InstanceHypotheses, "correspondences": Correspondences}
    assert spec.source_files == () and "checkpoint" in spec.moved_fields
    assert REGISTRY.get("mrg_weights").source_files == ("checkpoint",)
    assert "checkpoint" not in key_fields(REGISTRY.get("mrg_weights").config)  # its content is keyed, not its path
    keys = key_fields(MRGMatchingConfig)
    assert "device" not in keys and "threads" not in keys and {"k", "tau", "num_hypotheses"} <= set(keys)


def test_outputs_index_the_input_clouds(checkpoint, toy_preprocessed):
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    out = _match(checkpoint, _config(num_hypotheses=5), model, scene)
    hypotheses, corr = out["hypotheses"], out["correspondences"]
    assert isinstance(hypotheses, InstanceHypotheses) and isinstance(corr, Correspondences)
    assert len(hypotheses) <= 5
    assert np.all(np.diff(hypotheses.scores) <= 0)  # best first
    if len(corr):
        assert corr.model_rows.max() < len(model) and corr.scene_rows.max() < len(scene)
        assert corr.score.min() >= 0 and corr.score.max() <= 1
        pairs = corr.model_rows * len(scene) + corr.scene_rows
        assert len(np.unique(pairs)) == len(pairs)


def test_hypotheses_are_world_frame(checkpoint, toy_preprocessed, toy_poses, monkeypatch):
    """A network that returned the GT local poses must yield the GT world poses (origins applied)."""
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    shifted_model = PointCloud(model.points - np.float32([1.0, 2.0, 3.0]), origin=model.origin + [1.0, 2.0, 3.0])
    local = world_to_local(toy_poses, shifted_model.origin, scene.origin)
    assert np.abs(scene.origin).max() > 1e5  # the toy scene is georeferenced: origins matter

    def fake_forward(self, batch, cfg=None):
        j = len(local)
        return {"transforms": torch.tensor(local, dtype=torch.float32), "scores": torch.arange(j, 0, -1).float(),
                "inlier_counts": torch.full((j,), 7), "correspondences": {
                    "model": torch.zeros(0, dtype=torch.long), "scene": torch.zeros(0, dtype=torch.long),
                    "score": torch.zeros(0)}}

    monkeypatch.setattr(MRGNet, "forward", fake_forward)
    out = _match(checkpoint, _config(), shifted_model, scene)["hypotheses"]
    assert np.allclose(out.transforms, toy_poses, atol=1e-3)
    assert out.inlier_counts.tolist() == [7, 7, 7]


def test_checkpoint_errors_name_the_field(checkpoint, toy_preprocessed, tmp_path):
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    with pytest.raises(FileNotFoundError, match="mrg_weights.checkpoint"):
        weights_from_checkpoint(str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="mrg_matching.use_ram"):
        _match(checkpoint, _config(use_ram=False), model, scene)
    with pytest.raises(ValueError, match="mrg_matching.tau"):
        _match(checkpoint, _config(tau=2.0), model, scene)


def test_unset_architecture_switches_take_the_networks_own(checkpoint, toy_preprocessed, tmp_path):
    """Switches left null run any network; a set switch must equal the network's."""
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    torch.manual_seed(0)
    cfg = tiny_config(embedding_nmm="geo", norm_statistics="fixed")
    other = tmp_path / "geo.pt"
    torch.save({"model": MRGNet(cfg).state_dict(), "config": config_to_dict(cfg)}, other)
    assert MRGMatchingConfig().embedding_nmm is None
    for path in (checkpoint, str(other)):
        assert len(_match(path, _config(), model, scene)["hypotheses"].scores) > 0
    assert len(_match(str(other), _config(embedding_nmm="geo"), model, scene)["hypotheses"].scores)
    with pytest.raises(ValueError, match="mrg_matching.embedding_nmm='age' but the network 'geo.pt' .* embedding_nmm='geo'"):
        _match(str(other), _config(embedding_nmm="age"), model, scene)


def test_model_is_loaded_once(checkpoint):
    first, _ = checkpoint_io.load_model(checkpoint)
    second, _ = checkpoint_io.load_model(checkpoint)
    assert first is second


def test_inference_fields_exist_in_the_network_config():
    names = {f.name for f in dataclasses.fields(tiny_config())}
    assert set(matching.INFERENCE_FIELDS) <= names and set(matching.SWITCH_FIELDS) <= names


def test_unset_inference_settings_take_the_networks_own_and_set_ones_replace_them():
    trained = dataclasses.replace(tiny_config(), k=12, tau=0.3)
    own = matching.inference_config(trained, MRGMatchingConfig())
    assert own.k == 12 and own.tau == 0.3 and own.num_correspondences == 256  # N_l is set by default
    assert matching.inference_config(trained, MRGMatchingConfig(k=4, tau=0.6)).k == 4
    assert matching.inference_config(trained, MRGMatchingConfig(k=4, tau=0.6)).tau == 0.6


@pytest.mark.parametrize("name", ["mrg_default.pt", "mrg_catalogue.pt"])
def test_shipped_checkpoints_store_the_inference_settings_the_stage_used_to_default_to(name):
    """The stage's inference settings that default to null (k, tau, ...) defaulted to MRGConfig's
    values before; the shipped networks were trained and stored with those, so a default run is
    the same either way."""
    from plugins.mrg.config import MRGConfig
    from plugins.mrg.model import checkpoint_config, read_checkpoint

    path = str(Path(checkpoint_io.DEFAULT_CHECKPOINT).with_name(name))
    state = read_checkpoint(path, "checkpoint")
    stored = checkpoint_config(state, path, "checkpoint")
    unset = [f for f in matching.INFERENCE_FIELDS if getattr(MRGMatchingConfig(), f) is None]
    assert "k" in unset and stored.k == 16
    for field in unset:
        assert field in state["config"] and getattr(stored, field) == getattr(MRGConfig(), field), field


def test_experiment_mrg_drops_fpfh_and_draws_the_networks_matches(tmp_path):
    from hydra import compose, initialize_config_dir

    from mrg_pipeline.config import conf_dir, register_schemas
    from mrg_pipeline.dag import build_pipeline

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=mrg", f"cache.dir={tmp_path}"])
    pipeline = build_pipeline(cfg)
    assert "correspondences" not in pipeline.nodes
    assert pipeline.nodes["estimator"].spec.name == "mrg_matching"
    assert pipeline.nodes["sim"].wiring["correspondences"] == [("estimator", "correspondences")]
    assert pipeline.nodes["sim"].config.correspondence_labels == ["dense"]


def test_several_networks_each_propose_their_own_best_hypotheses(checkpoint, toy_preprocessed, tmp_path):
    """Networks on the weights port, in wiring order: the hypotheses are each network's own (as
    union_hypotheses joins estimators), the correspondences every network's, one pair per row pair."""
    from plugins.estimators.union import UnionHypothesesConfig, union_hypotheses

    torch.manual_seed(1)
    other = tmp_path / "other.pt"
    torch.save({"model": MRGNet(tiny_config()).state_dict(), "config": config_to_dict(tiny_config())}, other)
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    config = _config(num_hypotheses=6)
    first, second = (_match(path, config, model, scene) for path in (checkpoint, str(other)))
    both = mrg_matching(config, model=model, scene=scene,
                        weights=[weights_from_checkpoint(checkpoint), weights_from_checkpoint(str(other))])
    joined = union_hypotheses(UnionHypothesesConfig(), [first["hypotheses"], second["hypotheses"]])["hypotheses"]
    assert len(first["hypotheses"]) and len(second["hypotheses"])
    assert not np.array_equal(first["hypotheses"].transforms[0], second["hypotheses"].transforms[0])
    for name in ("transforms", "scores", "inlier_counts"):
        assert np.array_equal(getattr(both["hypotheses"], name), getattr(joined, name)), name
    pairs = {(m, s) for one in (first, second)
             for m, s in zip(one["correspondences"].model_rows, one["correspondences"].scene_rows)}
    got = both["correspondences"]
    assert set(zip(got.model_rows, got.scene_rows)) == pairs and len(got) == len(pairs)
    with pytest.raises(ValueError, match=r"mrg_matching.use_ram=False but the network 'other.pt' was trained"):
        mrg_matching(dataclasses.replace(config, use_ram=False), model=model, scene=scene,
                     weights=[weights_from_checkpoint(str(other))])


def test_the_default_estimator_runs_both_shipped_networks_and_estimator_mrg_one(compose_config):
    from mrg_pipeline.dag import build_pipeline

    pipeline = build_pipeline(compose_config([]))
    assert pipeline.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights"),
                                                              ("mrg_weights_catalogue", "weights")]
    assert Path(pipeline.nodes["mrg_weights_catalogue"].config.checkpoint) == \
        Path(checkpoint_io.CATALOGUE_CHECKPOINT)
    single = build_pipeline(compose_config(["estimator=mrg"]))
    assert single.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights")]
    assert "mrg_weights_catalogue" not in single.nodes
    trained = build_pipeline(compose_config(["+experiment=mrg_train"]))
    assert trained.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights")]
    assert trained.nodes["mrg_weights"].spec.name == "train_mrg"


def test_precision_and_threads_settings():
    assert runtime.resolve_precision("float32") == "float32"
    assert runtime.resolve_precision("bfloat16") == "bfloat16"
    assert runtime.resolve_precision("auto", device="cuda") == "float32"
    assert runtime.resolve_precision("auto") in ("float32", "bfloat16")
    with pytest.raises(ValueError, match="mrg_matching.precision"):
        runtime.resolve_precision("fp16")
    assert runtime.resolve_threads(3) == 3
    import os

    assert 1 <= runtime.resolve_threads(0, sample_seconds=0.02) <= (os.cpu_count() or 1)
    assert "precision" in key_fields(MRGMatchingConfig)  # float32 and bfloat16 results are cached apart


def test_auto_threads_use_the_cpus_other_processes_leave_idle():
    assert runtime.threads_for_idle(0.05, cpus=2, machine_cpus=2) == 2
    assert runtime.threads_for_idle(1.0, cpus=2, machine_cpus=2) == 1     # another job holds a core
    assert runtime.threads_for_idle(0.5, cpus=2, machine_cpus=2) == 1     # half a core busy: not idle
    assert runtime.threads_for_idle(2.0, cpus=2, machine_cpus=2) == 1     # never 0
    assert runtime.threads_for_idle(2.0, cpus=4, machine_cpus=8) == 4     # busy CPUs outside our affinity


def test_auto_threads_count_other_processes_not_the_stages_own_input_building(monkeypatch):
    import os
    import time

    hz = os.sysconf("SC_CLK_TCK")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)

    def probe_with(busy_ticks: float, own_ticks: float) -> int:
        """Threads after a 1 s window in which all CPUs ran busy_ticks, of which this process own_ticks."""
        ticks = iter([(1000.0, 100.0), (1000.0 + busy_ticks, 100.0 + own_ticks)])
        clock = iter([50.0, 51.0])
        monkeypatch.setattr(runtime, "_cpu_ticks", lambda: next(ticks))
        monkeypatch.setattr(time, "monotonic", lambda: next(clock))
        probe = runtime.IdleCpuProbe()
        return probe.threads()

    assert probe_with(busy_ticks=2 * hz, own_ticks=2 * hz) == 2       # both CPUs busy, all with our inputs
    assert probe_with(busy_ticks=2 * hz, own_ticks=1 * hz) == 1       # another process held one CPU
    assert probe_with(busy_ticks=0.1 * hz, own_ticks=0.0) == 2        # idle machine


def test_the_key_holds_the_checkpoint_content_not_its_path(compose_config, checkpoint, tmp_path):
    """A copy of the shipped checkpoint elsewhere (another clone) keeps every cached result; other
    weights do not."""
    import shutil

    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.runner import compute_keys

    copy = tmp_path / "elsewhere" / "copy.pt"
    copy.parent.mkdir()
    shutil.copyfile(checkpoint_io.DEFAULT_CHECKPOINT, copy)
    keys = {name: compute_keys(build_pipeline(compose_config(overrides)))
            for name, overrides in {"default": [], "copy": [f"mrg_weights.checkpoint={copy}"],
                                    "other": [f"mrg_weights.checkpoint={checkpoint}"]}.items()}
    for node in ("mrg_weights", "estimator"):  # the weights' entry is shared, and so is everything after it
        assert keys["copy"][node] == keys["default"][node]
        assert keys["other"][node] != keys["default"][node]


def test_the_key_holds_the_precision_auto_resolves_to(compose_config, monkeypatch):
    """precision=auto is keyed as what this machine computes, so a cache shared by CPUs with and
    without native bfloat16 serves each its own results."""
    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.runner import compute_keys

    def key(precision: str) -> str:
        return compute_keys(build_pipeline(compose_config([f"estimator.precision={precision}"])))["estimator"]

    keys = {}
    for machine in ("float32", "bfloat16"):
        monkeypatch.setattr(runtime, "resolve_precision",
                            lambda precision, device="cpu", machine=machine: machine if precision == "auto" else precision)
        keys[machine] = key("auto")
        assert keys[machine] == key(machine)
    assert keys["float32"] != keys["bfloat16"]
    with pytest.raises(Exception, match="precision"):
        monkeypatch.undo()
        key("fp16")


def test_each_orientation_keeps_its_own_best_hypotheses():
    """With several orientations every run keeps its best ``count`` (by score, in one descending
    order), so a run scoring high on clutter cannot push another run's hypotheses out; one run is
    its plain top ``count``."""
    upright = np.array([0.9, 0.5, 0.4, 0.1])
    turned = np.array([0.95, 0.8, 0.7])
    rows = matching.best_of_each_run([upright, turned], 2)
    scores = np.concatenate([upright, turned])
    assert rows.tolist() == [4, 0, 5, 1]
    assert np.all(np.diff(scores[rows]) <= 0)
    assert matching.best_of_each_run([upright], 3).tolist() == [0, 1, 2]
    assert matching.best_of_each_run([upright, np.zeros(0)], 9).tolist() == [0, 1, 2, 3]


def test_an_orientation_is_kept_when_its_best_reaches_the_ratio_of_the_best():
    """A robot hung from the ceiling among upright ones: its orientation's best score is a quarter
    of the upright one's, so a ratio of 0.5 drops it and the default 0 keeps it; the best one is
    always kept."""
    best = np.array([8.0, 2.0, 4.0, 0.0])
    assert matching.kept_orientations(best, 0.5).tolist() == [0, 2]
    assert matching.kept_orientations(best, 0.0).tolist() == [0, 1, 2, 3]
    assert matching.kept_orientations(best, 1.0).tolist() == [0]
    assert matching.kept_orientations(np.zeros(2), 0.5).tolist() == [0, 1]
    with pytest.raises(ValueError, match="orientation_min_score_ratio"):
        mrg_matching(MRGMatchingConfig(orientation_min_score_ratio=1.5), model=None, scene=None, weights=[])


def test_model_orientations_turn_each_model_axis_up():
    rotations = orientations.model_orientations("axes")
    assert rotations.shape == (6, 3, 3)
    assert np.array_equal(rotations[0], np.eye(3))  # upright first
    model_axes = [(0, 0, 1), (0, 0, -1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0)]
    for rotation, axis in zip(rotations, model_axes):
        assert np.allclose(rotation @ rotation.T, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1.0)
        assert np.allclose(rotation @ np.asarray(axis, float), (0.0, 0.0, 1.0))
    assert np.array_equal(orientations.model_orientations("upright"), np.eye(3)[None])
    assert np.array_equal(orientations.model_orientations("inverted"), rotations[:2])
    with pytest.raises(ValueError, match="mrg_matching.orientations"):
        orientations.model_orientations("any")


def _found_with_turned_model(turn, orientation_sets, toy_mesh, toy_scene, toy_poses, pose_errors, weights):
    """The shipped network on the toy scene with its model file turned by ``turn`` (3, 3): for each
    orientation set, which true robots (R,) bool a hypothesis poses within 5 cm / 5 degrees, the
    truth being the turned model file's pose (x_scene = R (turn^T x_turned) + t)."""
    from mrg_pipeline.artefacts import TriangleMesh
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess

    turned = TriangleMesh(toy_mesh.vertices @ turn.T, toy_mesh.faces, name="turned")
    clouds = preprocess(PreprocessConfig(), scene=toy_scene, model=turned)
    truth = toy_poses.copy()
    truth[:, :3, :3] = toy_poses[:, :3, :3] @ turn.T
    found = {}
    for orientations in orientation_sets:
        config = MRGMatchingConfig(k=8, num_correspondences=16, threads=1, orientations=orientations)
        hypotheses = mrg_matching(config, model=clouds["model_coarse"], scene=clouds["scene_coarse"],
                                  weights=weights)["hypotheses"]
        te, re = pose_errors(hypotheses.transforms, truth)
        found[orientations] = ((te < 0.05) & (re < 5.0)).any(axis=0)
    return found


def test_axes_orientations_find_robots_whose_model_file_has_another_up_axis(toy_mesh, toy_scene, toy_poses,
                                                                           pose_errors, shipped_weights):
    """The model file turned so that its up axis is -y (as some CAD exports are): upright matching
    poses no instance within 5 cm / 5 degrees; with orientations=axes an instance is found, and its
    pose maps the turned model file onto the scan."""
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # model +z -> -y
    found = _found_with_turned_model(turn, ("upright", "axes"), toy_mesh, toy_scene, toy_poses, pose_errors,
                                     shipped_weights)
    assert not found["upright"].any()
    assert found["axes"].any()


def test_inverted_orientation_finds_a_robot_hung_upside_down(toy_mesh, toy_scene, toy_poses, pose_errors,
                                                             shipped_weights):
    """The model file turned upside down, as a robot hung from a ceiling stands to its upright
    model: upright matching poses no instance within 5 cm / 5 degrees; orientations=inverted
    (upright and the model's -z up) finds one."""
    turn = np.diag([1.0, -1.0, -1.0])  # half a turn about x: the model's +z points down
    found = _found_with_turned_model(turn, ("upright", "inverted"), toy_mesh, toy_scene, toy_poses, pose_errors,
                                     shipped_weights)
    assert not found["upright"].any()
    assert found["inverted"].any()


def test_native_bfloat16_reads_the_cpu_flags(tmp_path):
    flags = tmp_path / "cpuinfo"
    flags.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f\n")
    assert runtime.native_bfloat16(str(flags)) is False
    flags.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16\n")
    assert runtime.native_bfloat16(str(flags)) is True
    flags.write_text("processor\t: 0\nflags\t\t: fpu amx_bf16 amx_tile\n")
    assert runtime.native_bfloat16(str(flags)) is True


def test_native_bfloat16_agrees_with_torch_on_this_machine():
    import torch

    expected = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    assert runtime.native_bfloat16() == bool(expected)


def test_the_network_file_is_set_on_the_weights_node_and_the_old_spelling_names_it(compose_config):
    """One way to give the network: mrg_weights.checkpoint. estimator.checkpoint fails in one line
    naming it, on the command line (before Hydra's multi-line message) and in a config; a
    checkpoint field of another estimator (PointCLM's) is not touched."""
    from mrg_pipeline.cli import UserError, check_moved_settings
    from mrg_pipeline.dag import PipelineError, build_pipeline

    cfg = compose_config([])
    assert "checkpoint" not in cfg.estimator
    assert list(cfg.estimator.inputs.weights) == ["mrg_weights.weights", "mrg_weights_catalogue.weights"]
    with pytest.raises(UserError, match=r"^estimator.checkpoint is no setting of stage mrg_matching any more; "
                                        r"set mrg_weights.checkpoint=my.pt instead$"):
        check_moved_settings(["estimator.checkpoint=my.pt", "filter.theta=0.7"])
    check_moved_settings(["+experiment=learning_free", "estimator=pointclm", "estimator.checkpoint=my.pt"])
    check_moved_settings(["filter.theta=0.7"])
    plain = OmegaConf.to_container(cfg, resolve=True)
    plain["estimator"]["checkpoint"] = "my.pt"
    with pytest.raises(PipelineError, match=r"estimator.checkpoint is no setting .* set mrg_weights.checkpoint=my.pt"):
        build_pipeline(plain)
