"""The inference paths (no autograd: chunked, fused, folded) compute what the training paths compute.

Every optimised module keeps its straightforward autograd form, which training runs; under
``torch.inference_mode`` (the stage) the modules take their inference forms instead. These tests run
the same network on the same batch both ways and compare every output: features, mask logits,
assignments, poses, scores and correspondences. Chunk sizes are shrunk so that several chunks, and a
partial last one, occur on the small toy scene.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from plugins.mrg import backbone as backbone_module
from plugins.mrg import ift as ift_module
from plugins.mrg.backbone import KernelGeometry, _Norm, kernel_points
from plugins.mrg.config import EMBEDDINGS
from plugins.mrg.fine_matching import log_optimal_transport
from plugins.mrg.ift import InstanceFocusedTransformer, PairEmbedding
from plugins.mrg.model import MRGNet
from plugins.mrg.matching import MRGMatchingConfig, inference_config
from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, load_model

from .conftest import tiny_config


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunk sizes that leave a partial last chunk on every toy-scene tensor."""
    monkeypatch.setattr(ift_module, "INFERENCE_CHUNK", 7)
    monkeypatch.setattr(ift_module, "EMBEDDING_CHUNK", 11)
    monkeypatch.setattr(backbone_module, "INFERENCE_CHUNK", 13)


def _both_ways(function):
    """(reference: autograd paths, inference paths) outputs of ``function()``."""
    with torch.enable_grad():
        reference = function()
    with torch.inference_mode():
        fast = function()
    return reference, fast


def _close(a: torch.Tensor, b: torch.Tensor, atol: float = 1e-4, rtol: float = 1e-4) -> None:
    assert a.shape == b.shape
    assert torch.allclose(a.detach().double(), b.double(), atol=atol, rtol=rtol), \
        float((a.detach().double() - b.double()).abs().max())


def _assert_same_outputs(reference: dict, fast: dict) -> None:
    """Hypotheses and correspondences of MRGNet's inference forward agree."""
    assert reference["coarse"]["model"].tolist() == fast["coarse"]["model"].tolist()
    assert reference["coarse"]["scene"].tolist() == fast["coarse"]["scene"].tolist()
    # A pose fitted to a handful of dense matches can be ill-posed (near-collinear points leave a
    # rotation about their line free), and float rounding then picks another one: compare the poses
    # of fits with enough support; the counts and the matches themselves must agree everywhere.
    supported = reference["inlier_counts"] >= 8
    _close(reference["transforms"][supported], fast["transforms"][supported], atol=1e-4)
    _close(reference["scores"][supported], fast["scores"][supported], atol=1e-3)
    assert reference["inlier_counts"].tolist() == fast["inlier_counts"].tolist()
    for name in ("model", "scene"):
        assert reference["correspondences"][name].tolist() == fast["correspondences"][name].tolist()
    _close(reference["correspondences"]["score"], fast["correspondences"]["score"], atol=1e-4)


@pytest.mark.parametrize("switches", [
    {}, {"embedding_ram": "age", "embedding_nmm": "gde"}, {"embedding_ram": "none", "embedding_nmm": "geo"},
    {"use_ram": False}, {"use_nmm": False},
])
def test_network_outputs_match_the_training_paths(toy_batch, small_chunks, switches):
    cfg = tiny_config(**switches)
    torch.manual_seed(0)
    model = MRGNet(cfg).eval()
    reference, fast = _both_ways(lambda: model(toy_batch, cfg))
    _close(reference["model_feats_coarse"], fast["model_feats_coarse"], atol=1e-5)
    _close(reference["scene_feats_coarse"], fast["scene_feats_coarse"], atol=1e-5)
    for a, b in zip(reference["mask_logits"], fast["mask_logits"]):
        _close(a, b, atol=1e-4)
    assert len(reference["mask_logits"]) == len(fast["mask_logits"])
    _assert_same_outputs(reference, fast)


def test_shipped_checkpoint_gives_the_same_hypotheses(toy_batch, small_chunks):
    """The trained default network (hidden 128, k 16) on the toy scene, both ways."""
    model, trained = load_model(DEFAULT_CHECKPOINT)
    cfg = dataclasses.replace(trained, k=tiny_config().k)  # the toy batch was built with tiny_config's k
    cfg = inference_config(cfg, MRGMatchingConfig())
    reference, fast = _both_ways(lambda: model(toy_batch, cfg))
    assert len(fast["scores"]) > 0
    assert float((reference["inlier_counts"] >= 8).float().mean()) > 0.5   # most poses are compared
    _assert_same_outputs(reference, fast)


def test_backbone_matches_the_training_path(toy_batch, small_chunks):
    torch.manual_seed(1)
    model = MRGNet(tiny_config()).eval()
    (coarse_ref, fine_ref), (coarse, fine) = _both_ways(lambda: model.backbone(toy_batch["backbone"]))
    _close(coarse_ref, coarse, atol=1e-5)
    _close(fine_ref, fine, atol=1e-5)


@pytest.mark.parametrize("kind", [kind for kind in EMBEDDINGS if kind != "none"])
def test_pair_embeddings_match_the_layer_by_layer_form(toy_batch, small_chunks, kind):
    torch.manual_seed(2)
    module = PairEmbedding(kind, tiny_config(embedding_dim=7))  # odd width: the zero channel too
    reference, fast = _both_ways(lambda: module(toy_batch["scene"]))
    _close(reference, fast, atol=1e-5)


@pytest.mark.parametrize("other", ["geo", "age"])
def test_paired_embeddings_are_the_two_embeddings(toy_batch, small_chunks, other):
    """The RAM's and the NMM's geo embeddings computed in one pass equal the two computed apart
    (and the layer-by-layer forms); other kinds fall back to two calls."""
    torch.manual_seed(4)
    cfg = tiny_config(embedding_dim=7)
    first, second = PairEmbedding("geo", cfg), PairEmbedding(other, cfg)
    reference, fast = _both_ways(lambda: first.paired_with(second, toy_batch["scene"]))
    with torch.inference_mode():
        apart = first(toy_batch["scene"]), second(toy_batch["scene"])
    for index in range(2):
        _close(reference[index], fast[index], atol=1e-5)
        _close(apart[index], fast[index], atol=1e-6)
    assert not torch.allclose(fast[0], fast[1])


def test_transformer_with_a_mask_matches(toy_batch, small_chunks):
    cfg = tiny_config(num_blocks=3)
    generator = torch.Generator().manual_seed(3)
    n_model, n_scene = len(toy_batch["model"]["coarse_points"]), len(toy_batch["scene"]["coarse_points"])
    model_feats, scene_feats = torch.randn(n_model, 24, generator=generator), torch.randn(n_scene, 24, generator=generator)
    torch.manual_seed(3)
    module = InstanceFocusedTransformer(cfg, 24).eval()
    reference, fast = _both_ways(lambda: module(model_feats, scene_feats, toy_batch["model"], toy_batch["scene"], 0.5))
    _close(reference["scene_feats_coarse"], fast["scene_feats_coarse"], atol=1e-5)
    assert torch.equal(reference["mask"], fast["mask"])


def test_kernel_geometry_is_the_written_out_formula():
    generator = torch.Generator().manual_seed(4)
    supports = torch.rand(50, 3, generator=generator)
    queries = supports[:20]
    neighbours = torch.randint(0, 51, (20, 9), generator=generator)  # 50 = the shadow
    kernel = kernel_points(0.3)
    relative = torch.cat([supports, torch.full((1, 3), backbone_module.SHADOW_DISTANCE)])[neighbours] - queries[:, None]
    squared = (relative.square().sum(-1, keepdim=True) + kernel.square().sum(-1) - 2.0 * relative @ kernel.T)
    expected = torch.relu(1.0 - squared.clamp_min(0.0).sqrt() / 0.2)
    geometry = KernelGeometry(queries, supports, neighbours, kernel, 0.2)
    assert torch.equal(geometry.influence(slice(3, 17)), expected[3:17])
    assert torch.equal(geometry.counts, (neighbours < 50).sum(1).clamp_min(1).float())


def test_group_norm_inference_form_matches_group_norm():
    torch.manual_seed(5)
    norm = _Norm(24)
    norm.norm.weight.data.uniform_(0.5, 2.0)
    norm.norm.bias.data.uniform_(-1.0, 1.0)
    x = torch.randn(300, 24) * 3.0 + 5.0
    reference, fast = _both_ways(lambda: norm(x))
    _close(reference, fast, atol=1e-5)


def _log_domain(scores, slack, iterations, row_valid, col_valid):
    with torch.enable_grad():  # the training path: the log-domain iteration
        return log_optimal_transport(scores, slack, iterations, row_valid, col_valid)


@pytest.mark.parametrize("spread", [1.0, 20.0, 200.0])
def test_sinkhorn_scaling_matches_the_log_domain(spread):
    """Spread 200: the scaling form would underflow, so the log-domain iteration takes over."""
    generator = torch.Generator().manual_seed(6)
    scores = torch.randn(4, 9, 11, generator=generator) * spread
    row_valid = torch.ones(4, 9, dtype=torch.bool)
    col_valid = torch.ones(4, 11, dtype=torch.bool)
    row_valid[1, 5:] = False
    col_valid[2, 3:] = False
    row_valid[3], col_valid[3] = False, False  # a candidate without any point
    slack = torch.tensor(0.7)
    reference = _log_domain(scores, slack, 50, row_valid, col_valid)
    with torch.inference_mode():
        fast = log_optimal_transport(scores, slack, 50, row_valid, col_valid)
    real = torch.cat([row_valid, torch.ones(4, 1, dtype=torch.bool)], 1)[:, :, None] \
        & torch.cat([col_valid, torch.ones(4, 1, dtype=torch.bool)], 1)[:, None, :]
    _close(reference[real], fast[real], atol=1e-4 * max(1.0, spread / 20))
    assert torch.isfinite(fast).all()
    _close(reference.exp(), fast.exp(), atol=1e-5)


def test_stage_results_are_those_of_the_reference_paths(toy_preprocessed, monkeypatch, small_chunks, shipped_weights):
    """End to end through mrg_matching: the stage (inference mode) against the same stage with the
    network's forward run in the reference paths."""
    from plugins.mrg.matching import mrg_matching

    config = MRGMatchingConfig(k=8, num_correspondences=16, threads=1, precision="float32")
    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    fast = mrg_matching(config, model=model, scene=scene, weights=shipped_weights)
    forward = MRGNet.forward

    def reference_forward(self, batch, cfg=None):
        with torch.inference_mode(False), torch.enable_grad():
            return detached(forward(self, batch, cfg))

    def detached(value):  # the stage reads the outputs with .numpy()
        if isinstance(value, torch.Tensor):
            return value.detach()
        if isinstance(value, dict):
            return {k: detached(v) for k, v in value.items()}
        if isinstance(value, list):
            return [detached(v) for v in value]
        return value

    monkeypatch.setattr(MRGNet, "forward", reference_forward)
    reference = mrg_matching(config, model=model, scene=scene, weights=shipped_weights)
    assert len(fast["hypotheses"]) == len(reference["hypotheses"]) > 0
    assert np.allclose(fast["hypotheses"].transforms, reference["hypotheses"].transforms, atol=1e-4)
    assert np.allclose(fast["hypotheses"].scores, reference["hypotheses"].scores, atol=1e-3)
    assert np.array_equal(fast["hypotheses"].inlier_counts, reference["hypotheses"].inlier_counts)
    for name in ("model_rows", "scene_rows"):
        assert np.array_equal(getattr(fast["correspondences"], name), getattr(reference["correspondences"], name))
    assert np.allclose(fast["correspondences"].score, reference["correspondences"].score, atol=1e-4)


def test_bfloat16_blocks_find_the_instances_float32_finds(toy_preprocessed, toy_poses, pose_errors, shipped_weights):
    """precision=bfloat16 (the default on CPUs with native bfloat16) runs the transformer blocks in
    bfloat16. Single hypotheses may move by a centimetre or so (they are fits to a handful of dense
    matches, and filter_optimize refines them), so the check is what the pipeline uses them for: on
    the toy scene with the shipped network, every instance that a float32 hypothesis poses within
    5 cm / 5 degrees, a bfloat16 one poses as well, as closely to within 1 cm / 1 degree. The
    conversion copies only the blocks and leaves the float32 model as it was."""
    from plugins.mrg.matching import mrg_matching

    model, scene = toy_preprocessed["model_coarse"], toy_preprocessed["scene_coarse"]
    best = {}
    for precision in ("float32", "bfloat16"):
        config = MRGMatchingConfig(k=8, num_correspondences=16, threads=1, precision=precision)
        hypotheses = mrg_matching(config, model=model, scene=scene, weights=shipped_weights)["hypotheses"]
        te, re = pose_errors(hypotheses.transforms, toy_poses)
        best[precision] = (te.min(axis=0), re.min(axis=0))
        print(precision, np.round(te.min(axis=0), 4), np.round(re.min(axis=0), 2))
    found = (best["float32"][0] < 0.05) & (best["float32"][1] < 5.0)
    assert found.any()
    assert np.all(best["bfloat16"][0][found] < best["float32"][0][found] + 0.01)
    assert np.all(best["bfloat16"][1][found] < best["float32"][1][found] + 1.0)
    float_model, _ = load_model(DEFAULT_CHECKPOINT, precision="float32")
    half_model, _ = load_model(DEFAULT_CHECKPOINT, precision="bfloat16")
    assert float_model.transformer.ram[0].norm.weight.dtype == torch.float32
    assert half_model.transformer.ram[0].norm.weight.dtype == torch.bfloat16
    assert half_model.transformer.input.weight.dtype == torch.float32  # only the blocks are converted
