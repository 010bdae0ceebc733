"""The network as a pipeline artefact: mrg_weights (a checkpoint file), train_mrg (training as a
cached node), NetworkWeights through MCAP, and mrg_matching fed by its weights port."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from mrg_pipeline.artefacts import NetworkWeights
from mrg_pipeline.cache import Cache
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.registry import REGISTRY, key_fields, load_plugins
from mrg_pipeline.runner import run_pipeline
from plugins.mrg import train_mrg
from plugins.mrg.config import TrainConfig, config_to_dict
from plugins.mrg.model import CheckpointError, MRGNet
from plugins.mrg.matching import mrg_matching, MRGMatchingConfig
from plugins.mrg.weights import mrg_weights, MRGWeightsConfig

from .conftest import tiny_config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    cfg = tiny_config()
    path = tmp_path_factory.mktemp("mrg_weights") / "tiny.pt"
    torch.save({"model": MRGNet(cfg).state_dict(), "config": config_to_dict(cfg), "step": 7}, path)
    return str(path)


def test_weights_survive_mcap_and_name_their_source(checkpoint, tmp_path):
    weights = mrg_weights(MRGWeightsConfig(checkpoint=checkpoint))["weights"]
    assert isinstance(weights, NetworkWeights)
    assert weights.metadata["source"] == "tiny.pt" and weights.metadata["step"] == 7
    assert weights.config == config_to_dict(tiny_config())
    stream = io.BytesIO()
    write_artefacts(stream, {"weights": weights}, {"stage": "mrg_weights"})
    file = tmp_path / "entry.mcap"
    file.write_bytes(stream.getvalue())
    back = read_artefacts(file, {"weights": NetworkWeights})["weights"]
    assert list(back.tensors) == list(weights.tensors)  # state_dict order kept
    for name, value in weights.tensors.items():
        assert back.tensors[name].dtype == value.dtype and back.tensors[name].shape == value.shape
        np.testing.assert_array_equal(back.tensors[name], value)
    assert back.digest() == weights.digest() and back.config == weights.config


def test_digest_changes_with_any_weight():
    weights = NetworkWeights({"a": np.zeros((2, 3), np.float32), "b": np.ones(4, np.int64)}, {"k": 8}, {})
    changed = NetworkWeights({"a": np.zeros((2, 3), np.float32), "b": np.ones(4, np.int64)}, {"k": 8}, {})
    changed.tensors["a"][1, 2] = 1e-7
    assert weights.digest() != changed.digest()
    assert weights.digest() != NetworkWeights(dict(weights.tensors), {"k": 16}, {}).digest()
    with pytest.raises(TypeError, match="'a'"):
        NetworkWeights({"a": [1.0]}, {}, {})


def test_mrg_weights_rejects_what_is_no_checkpoint(tmp_path):
    bad = tmp_path / "notes.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="mrg_weights.checkpoint"):
        mrg_weights(MRGWeightsConfig(checkpoint=str(bad)))
    with pytest.raises(FileNotFoundError, match="no file"):
        mrg_weights(MRGWeightsConfig(checkpoint=str(tmp_path / "missing.pt")))


def _matching(**overrides) -> MRGMatchingConfig:
    values = dict(k=8, num_correspondences=16, max_candidate_points=32, sinkhorn_iterations=20, threads=1)
    values.update(overrides)
    return MRGMatchingConfig(**values)


def test_matching_on_cached_weights_equals_matching_on_the_files_weights(checkpoint, toy_preprocessed, tmp_path):
    """The weights as they come back from the cache (through MCAP) give the same matches."""
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    weights = mrg_weights(MRGWeightsConfig(checkpoint=checkpoint))["weights"]
    stream = io.BytesIO()
    write_artefacts(stream, {"weights": weights}, {"stage": "mrg_weights"})
    file = tmp_path / "entry.mcap"
    file.write_bytes(stream.getvalue())
    cached = read_artefacts(file, {"weights": NetworkWeights})["weights"]
    from_file = mrg_matching(_matching(), model=model, scene=scene, weights=weights)
    from_cache = mrg_matching(_matching(), model=model, scene=scene, weights=cached)
    np.testing.assert_array_equal(from_file["hypotheses"].transforms, from_cache["hypotheses"].transforms)
    np.testing.assert_array_equal(from_file["correspondences"].scene_rows,
                                  from_cache["correspondences"].scene_rows)
    with pytest.raises(ValueError, match="use_ram"):
        mrg_matching(_matching(use_ram=False), model=model, scene=scene, weights=weights)


def test_train_mrg_is_keyed_by_what_shapes_the_weights():
    load_plugins()
    spec = REGISTRY.get("train_mrg")
    assert spec.outputs == {"weights": NetworkWeights} and spec.inputs == {}
    keys = set(key_fields(TrainConfig))
    assert {"model", "lr", "epochs", "scenes", "seed", "source", "init_weights"} <= keys
    assert not {"out_dir", "data_dir", "threads", "workers", "progress", "device", "resume",
                "checkpoint_every"} & keys
    # the code that makes the samples is part of the key through the imports
    # (tests/plugins/mrg/test_code_hash.py), with no list by hand
    assert spec.code_dependencies == ()
    matching = REGISTRY.get("mrg_matching")
    assert matching.inputs["weights"] is NetworkWeights and "weights" not in matching.optional_inputs


def _tiny_training(tmp_path, **overrides) -> dict:
    values = dict(stage="train_mrg", model=dataclasses.asdict(tiny_config()), out_dir=str(tmp_path / "train"),
                  data_dir=str(tmp_path / "samples"), scenes=1, augmentations=2, min_instances=1, max_instances=1,
                  demo_angular_step_deg=1.0, demo_stations=1, crop_radius=2.0, epochs=1, lr=1e-3,
                  checkpoint_every=1, progress=False)
    values.update(overrides)
    return {"mrg_weights": values}


def test_training_node_trains_once_then_comes_from_the_cache(tmp_path, monkeypatch):
    load_plugins()
    cache = Cache(tmp_path / "cache")
    first = run_pipeline(build_pipeline(_tiny_training(tmp_path)), cache, progress=False)
    assert first.records["mrg_weights"].status == "ran"
    weights = first.outputs["mrg_weights"]["weights"]
    assert weights.metadata["step"] == 2 and weights.config["init_dim"] == tiny_config().init_dim
    # the run folder holds the training's own files, named by the run digest
    runs = list((tmp_path / "train").iterdir())
    assert len(runs) == 1 and {"checkpoint.pt", "model.pt", "loss.csv"} <= {p.name for p in runs[0].iterdir()}
    samples = list((tmp_path / "samples").iterdir())  # one folder per code version of the data
    assert len(samples) == 1 and samples[0].name.startswith("code-")
    saved = torch.load(runs[0] / "model.pt", weights_only=False)["model"]
    for name, value in saved.items():
        np.testing.assert_array_equal(weights.tensors[name], value.numpy())

    def no_training(*args, **kwargs):
        raise AssertionError("trained again although nothing that shapes the weights changed")

    monkeypatch.setattr("plugins.mrg.train.train", no_training)
    again = run_pipeline(build_pipeline(_tiny_training(tmp_path, threads=2, out_dir=str(tmp_path / "elsewhere"))),
                         cache, progress=False)
    assert again.records["mrg_weights"].status == "cached"
    assert again.outputs["mrg_weights"]["weights"].digest() == weights.digest()
    monkeypatch.undo()
    other = run_pipeline(build_pipeline(_tiny_training(tmp_path, lr=5e-4)), cache, progress=False)
    assert other.records["mrg_weights"].status == "ran"
    assert other.outputs["mrg_weights"]["weights"].digest() != weights.digest()
    assert len(list((tmp_path / "train").iterdir())) == 2


def test_run_digest_follows_key_fields_and_code():
    base = TrainConfig(model=tiny_config())
    assert train_mrg.run_digest(base, "code") == train_mrg.run_digest(
        dataclasses.replace(base, out_dir="x", threads=4), "code")
    assert train_mrg.run_digest(base, "code") != train_mrg.run_digest(dataclasses.replace(base, seed=1),
                                                                                "code")
    assert train_mrg.run_digest(base, "code") != train_mrg.run_digest(base, "other code")
