"""Tiny MRG fixtures: a small network config and input batches from the shared toy scene
(tests/plugins/conftest.py: three instances of a robot-like arm at known poses, floor, clutter)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mrg_pipeline.geometry import world_to_local
from plugins.mrg.config import MRGConfig
from plugins.mrg.data import augment, build_inputs


def tiny_config(**overrides) -> MRGConfig:
    """A network small enough for a forward+backward in a fraction of a second."""
    values = dict(k=8, init_dim=8, hidden_dim=16, num_heads=2, embedding_dim=8, num_blocks=2, expand_k=4,
                  max_candidate_points=32, sinkhorn_iterations=20, num_fine_samples=8, num_correspondences=16)
    values.update(overrides)
    return MRGConfig(**values)


@pytest.fixture(scope="session")
def toy_local(toy_preprocessed, toy_poses):
    """(model points, scene points, scene labels, GT poses) in the clouds' local frames."""
    scene, model = toy_preprocessed["scene_coarse"], toy_preprocessed["model_coarse"]
    return (model.points, scene.points, scene.labels, world_to_local(toy_poses, model.origin, scene.origin))


@pytest.fixture(scope="session")
def toy_batch(toy_local):
    model, scene, labels, poses = toy_local
    # every input, so tests of any embedding can use it (as training samples carry them all)
    return build_inputs(model, scene, tiny_config(), labels, poses, every_input=True)


@pytest.fixture(scope="session")
def toy_sample_files(toy_local, tmp_path_factory):
    """Three augmented toy samples saved as training sample files."""
    model, scene, labels, poses = toy_local
    folder = tmp_path_factory.mktemp("mrg_samples")
    paths = []
    for index in range(3):
        rng = np.random.default_rng(index)
        model_points, scene_points, scene_labels, transforms = augment(model, scene, labels, poses, rng,
                                                                       crop_radius=2.0)
        path = folder / f"sample_{index:04d}.pt"
        torch.save(build_inputs(model_points, scene_points, tiny_config(), scene_labels, transforms, every_input=True),
                   path)
        paths.append(path)
    return paths


@pytest.fixture(scope="session")
def shipped_weights():
    """The shipped network as the ``weights`` input of mrg_matching (what conf/mrg_weights/default.yaml gives)."""
    from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, weights_from_checkpoint

    return weights_from_checkpoint(DEFAULT_CHECKPOINT)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    # Tiny tensors: a second OpenMP thread only adds synchronisation (and spins against other jobs).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
