"""Instance hypothesis generation (Algorithm 1) on hand-made mask graphs."""

from __future__ import annotations

import torch

from plugins.mrg.ihg import farthest_point_sampling, generate_hypotheses, grow_regions


def _chain_graph():
    """Eight superpoints, k = 3 (self first). 0-1-2-3 is one instance, 4-5 another, 6 and 7 background.

    Mask: 0, 1, 2 have all three neighbours on their instance (they pass); 3 borders the
    background (fails); 4 and 5 pass; 6, 7 fail.
    """
    knn = torch.tensor([
        [0, 1, 2], [1, 0, 2], [2, 1, 3], [3, 2, 6],
        [4, 5, 4], [5, 4, 5], [6, 3, 7], [7, 6, 3],
    ])
    mask = torch.tensor([
        [True, True, True], [True, True, True], [True, True, True], [True, True, False],
        [True, True, True], [True, True, True], [False, False, False], [True, False, False],
    ])
    return knn, mask


def test_region_growing_reaches_the_passing_superpoints_of_the_seeded_instance():
    knn, mask = _chain_graph()
    grown = grow_regions(torch.tensor([0]), knn, mask)
    assert grown.nonzero().squeeze(1).tolist() == [0, 1, 2]  # 3 fails the sum == K test; 4, 5 unreachable
    grown = grow_regions(torch.tensor([0, 5]), knn, mask)
    assert grown.nonzero().squeeze(1).tolist() == [0, 1, 2, 4, 5]


def test_a_failing_seed_grows_nothing_and_relaxed_fraction_admits_borders():
    knn, mask = _chain_graph()
    assert not grow_regions(torch.tensor([3]), knn, mask).any()
    assert not grow_regions(torch.tensor([6, 7]), knn, mask).any()
    relaxed = grow_regions(torch.tensor([0]), knn, mask, grow_fraction=2 / 3)
    # 3 now passes (2 of 3), but growth only follows edges its mask keeps, so 6 is not entered
    assert relaxed.nonzero().squeeze(1).tolist() == [0, 1, 2, 3]


def test_growth_is_transitive_over_long_chains():
    n = 50
    knn = torch.stack([torch.arange(n), (torch.arange(n) + 1).clamp(max=n - 1), (torch.arange(n) - 1).clamp(min=0)], 1)
    mask = torch.ones(n, 3, dtype=torch.bool)
    assert grow_regions(torch.tensor([25]), knn, mask).all()


def test_farthest_point_sampling_spreads_out():
    points = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [5.0, 0, 0], [5.1, 0, 0], [10.0, 0, 0]])
    assert farthest_point_sampling(points, 3, start=0).tolist() == [0, 4, 2]


def test_generate_hypotheses_branches():
    knn, mask = _chain_graph()
    points = torch.arange(8, dtype=torch.float32)[:, None].repeat(1, 3)
    angles = torch.arange(8, dtype=torch.float32) * 0.2
    scene_feats = torch.stack([angles.cos(), angles.sin()], 1)
    model_feats = torch.tensor([[1.0, 0.0]])            # scores fall with the scene index: 0 best, then 1, ...
    # N_l = 2: seeds 0 and 1; growth gives {0, 1, 2} >= 2 entries -> FPS branch
    out = generate_hypotheses(model_feats, scene_feats, points, knn, mask, num_correspondences=2)
    assert out["grown"] and sorted(out["scene"].tolist()) == [0, 2]   # FPS over {0, 1, 2}: the two ends
    assert out["model"].tolist() == [0, 0] and out["score"].shape == (2,)
    # N_l = 4 > |L_Q| = 3: plain top-k
    out = generate_hypotheses(model_feats, scene_feats, points, knn, mask, num_correspondences=4)
    assert not out["grown"] and out["scene"][0].item() == 0 and len(out["scene"]) == 4
    # switched off or no mask: plain top-k
    assert not generate_hypotheses(model_feats, scene_feats, points, knn, mask, 2, use_ihg=False)["grown"]
    assert not generate_hypotheses(model_feats, scene_feats, points, knn, None, 2)["grown"]
