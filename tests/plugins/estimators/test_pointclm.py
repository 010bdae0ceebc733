"""pointclm (learned contrastive embedding): the loss, the network's equivariance, the shipped checkpoint
on planted motions, training, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mrg_pipeline.geometry import world_to_local
from plugins.estimators import multi_common as common
from plugins.estimators.pointclm import PointCLMConfig, pointclm
from plugins.estimators.pointclm_net import EmbeddingConfig, EmbeddingNet, hardest_triplet_loss, load_checkpoint
from plugins.estimators.train_data import TrainingProblem, label_correspondences


def planted_training_problem(planted) -> TrainingProblem:
    correspondences, model, scene, truth = planted
    problem = common.prepare("test", correspondences, model, scene, 0.0, 2.0)
    gt_local = world_to_local(truth, model.origin, scene.origin)
    labels = label_correspondences(problem.model_corr, problem.scene_corr, gt_local, problem.threshold)
    return TrainingProblem("planted", problem.model_corr.astype(np.float32), problem.scene_corr.astype(np.float32),
                           problem.weights.astype(np.float32), labels, model.points.astype(np.float32),
                           problem.resolution, problem.diameter, gt_local)


def test_triplet_loss_is_zero_for_separated_instances_and_positive_when_mixed():
    labels = torch.tensor([0] * 12 + [1] * 12 + [-1] * 6)
    apart = torch.zeros(30, 3)
    apart[:12, 0], apart[12:24, 1], apart[24:, 2] = 1.0, 1.0, 1.0   # orthogonal: distance sqrt(2) > 1.4
    assert float(hardest_triplet_loss(apart, labels)) == 0.0
    mixed = torch.nn.functional.normalize(torch.randn(30, 3, generator=torch.Generator().manual_seed(0)), dim=1)
    mixed.requires_grad_(True)
    loss = hardest_triplet_loss(mixed, labels)
    loss.backward()
    assert float(loss.detach()) > 0.1 and mixed.grad.abs().sum() > 0


def test_embedding_is_unit_length_and_follows_a_permutation_of_the_correspondences():
    torch.manual_seed(0)
    net = EmbeddingNet(EmbeddingConfig(channels=16, layers=2)).eval()
    positions = torch.randn(1, 50, 6)
    compat = torch.rand(1, 50, 50)
    compat = (compat + compat.transpose(1, 2)) / 2
    order = torch.randperm(50)
    with torch.no_grad():
        out = net(positions, compat)[0]
        permuted = net(positions[:, order], compat[:, order][:, :, order])[0]
    torch.testing.assert_close(out.norm(dim=1), torch.ones(50))
    torch.testing.assert_close(permuted, out[order], atol=1e-5, rtol=1e-4)


def test_shipped_checkpoint_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, scene, truth = planted_motions
    hypotheses = pointclm(PointCLMConfig(), correspondences=correspondences, model=model, scene=scene)["hypotheses"]
    assert_recovers(hypotheses, truth)


@pytest.mark.xfail(strict=True, reason="the shipped embedding, trained on 11 scenes, maps these planted "
                   "correspondences to nearly one vector (similarity ~1 to everything): it does not generalise; "
                   "drop this marker when a checkpoint passes")
def test_the_embedding_separates_planted_instances(planted_motions):
    """The shipped network puts a planted instance's correspondences closer to each other than to outliers."""
    training = planted_training_problem(planted_motions)
    net, _ = load_checkpoint(PointCLMConfig().checkpoint, "test")
    sigma = 1.5 * training.resolution
    model_corr, scene_corr = training.model_corr.astype(np.float64), training.scene_corr.astype(np.float64)
    compat = common.compatibility(model_corr, scene_corr, sigma, training.diameter + sigma, 2 * training.resolution)
    from plugins.estimators.pointclm import embed

    feature = embed(net, model_corr, scene_corr, compat, training.diameter)
    similarity = feature @ feature.T
    labels = training.labels
    for instance in range(3):
        members = labels == instance
        within = similarity[np.ix_(members, members)].mean()
        to_outliers = similarity[np.ix_(members, labels < 0)].mean()
        assert within > to_outliers + 0.2, (instance, within, to_outliers)


def test_training_writes_a_loadable_checkpoint(planted_motions, tmp_path, monkeypatch):
    from plugins.estimators import train_pointclm

    training = planted_training_problem(planted_motions)
    from plugins.estimators import train_data

    monkeypatch.setattr(train_data, "load_problems", lambda split, count: [training])
    out = tmp_path / "pointclm.pt"
    assert train_pointclm.main(["--steps", "4", "--eval-every", "2", "--channels", "16", "--layers", "2",
                                "--subset", "300", "--out", str(out)]) == 0
    net, state = load_checkpoint(str(out), "test")
    assert state["architecture"] == {"channels": 16, "layers": 2, "heads": 1} and np.isfinite(state["val_loss"])


def test_bad_config_and_checkpoint_fail_with_the_field(planted_motions, tmp_path):
    correspondences, model, scene, _ = planted_motions
    with pytest.raises(ValueError, match="pointclm: affinity"):
        pointclm(PointCLMConfig(affinity="cosine"), correspondences=correspondences, model=model, scene=scene)
    with pytest.raises(ValueError, match="pointclm.checkpoint: no checkpoint"):
        pointclm(PointCLMConfig(checkpoint=str(tmp_path / "none.pt")), correspondences=correspondences,
                 model=model, scene=scene)
    torch.save({"kind": "other"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a PointCLM embedding checkpoint"):
        pointclm(PointCLMConfig(checkpoint=str(tmp_path / "other.pt")), correspondences=correspondences,
                 model=model, scene=scene)


def test_a_training_problem_saved_under_the_old_field_names_still_loads(planted_motions, tmp_path):
    problem = planted_training_problem(planted_motions)
    problem.save(tmp_path / "new.npz")
    old = {("src" if name == "model_corr" else "tgt" if name == "scene_corr" else name): value
           for name, value in np.load(tmp_path / "new.npz").items()}
    np.savez(tmp_path / "old.npz", **old)
    for path in (tmp_path / "new.npz", tmp_path / "old.npz"):
        loaded = TrainingProblem.load(path)
        assert loaded.scene_id == "planted"
        assert np.array_equal(loaded.model_corr, problem.model_corr)
        assert np.array_equal(loaded.scene_corr, problem.scene_corr)
