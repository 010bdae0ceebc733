"""consac (learned conditional sampler): the rollout's state, the shipped checkpoint on planted motions, the
learned conditioning, training, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from plugins.estimators import multi_common as common
from plugins.estimators.consac import ConsacConfig, consac, scene_for
from plugins.estimators.consac_net import SamplerConfig, SamplerNet, load_checkpoint, rollout

from .test_pointclm import planted_training_problem


def _scene(planted):
    correspondences, model, target, _ = planted
    problem = common.prepare("test", correspondences, model, target, 0.0, 2.0)
    return problem, scene_for(problem, ConsacConfig())


def test_rollout_state_only_grows_and_each_step_gains_what_it_adds(planted_motions):
    _, scene = _scene(planted_motions)
    torch.manual_seed(0)
    result = rollout(SamplerNet(SamplerConfig(channels=8, blocks=1)).eval(), scene, np.random.default_rng(0),
                     outer=2, steps=4, hypotheses=100)
    assert result.coverage.shape == (2, 4, len(scene.model_corr))
    assert (np.diff(result.coverage, axis=1) >= 0).all() and (result.gains >= 0).all()
    np.testing.assert_allclose(result.coverage.sum(axis=2)[:, -1], result.gains.sum(axis=1), rtol=1e-4)
    np.testing.assert_array_equal(result.states[:, 1:], result.coverage[:, :-1])
    assert (result.anchors.sum(axis=2) > 0).all()


def test_shipped_checkpoint_recovers_three_planted_motions(planted_motions, assert_recovers):
    correspondences, model, target, truth = planted_motions
    hypotheses = consac(ConsacConfig(), correspondences=correspondences, model=model, scene=target)["hypotheses"]
    assert_recovers(hypotheses, truth)


def test_the_sampler_moves_weight_off_what_the_state_explains(planted_motions):
    """Conditioning: once an instance's correspondences are explained, the shipped network gives them
    a smaller share of the sampling weight than before."""
    training = planted_training_problem(planted_motions)
    _, scene = _scene(planted_motions)
    net, _ = load_checkpoint(ConsacConfig().checkpoint, "test")
    members = training.labels == 0
    state = members.astype(np.float32)
    data = torch.from_numpy(np.concatenate([np.stack([scene.features] * 2),
                                            np.stack([np.zeros_like(state), state])[:, :, None]], axis=2))
    with torch.no_grad():
        weights = net(data).exp().numpy()
    assert weights[1, members].sum() < 0.5 * weights[0, members].sum()


def test_training_writes_a_loadable_checkpoint(planted_motions, tmp_path, monkeypatch):
    from plugins.estimators import train_consac

    training = planted_training_problem(planted_motions)
    from plugins.estimators import train_data

    monkeypatch.setattr(train_data, "load_problems", lambda split, count: [training])
    out = tmp_path / "consac.pt"
    assert train_consac.main(["--steps", "3", "--eval-every", "3", "--channels", "8", "--blocks", "1",
                              "--samples", "2", "--instances", "2", "--hypotheses", "16", "--val-hypotheses", "16",
                              "--out", str(out)]) == 0
    net, state = load_checkpoint(str(out), "test")
    assert state["architecture"] == {"channels": 8, "blocks": 1} and state["val_joint_inliers"] > 0


def test_bad_config_and_checkpoint_fail_with_the_field(planted_motions, tmp_path):
    correspondences, model, target, _ = planted_motions
    with pytest.raises(ValueError, match="consac: outer, max_instances and hypotheses"):
        consac(ConsacConfig(hypotheses=0), correspondences=correspondences, model=model, scene=target)
    with pytest.raises(ValueError, match="consac.checkpoint: no checkpoint"):
        consac(ConsacConfig(checkpoint=str(tmp_path / "none.pt")), correspondences=correspondences, model=model,
               scene=target)
