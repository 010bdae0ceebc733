"""Input builder: patches, geodesics, GT neighbour masks and superpoint overlaps, augmentation."""

from __future__ import annotations

import numpy as np
import torch

from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.mrg.data import augment, build_inputs, geodesic_knn, partition

from .conftest import tiny_config


def test_partition_caps_patches_nearest_first():
    coarse = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    fine = np.array([[0.3, 0, 0], [0.1, 0, 0], [0.9, 0, 0], [0.2, 0, 0]])
    node, patches, sizes = partition(fine, coarse, patch_size=2)
    assert node.tolist() == [0, 0, 1, 0]
    assert sizes.tolist() == [3, 1]
    assert patches.tolist() == [[1, 3], [2, 4]]  # nearest two of node 0; node 1 padded with the shadow 4


def test_geodesic_follows_the_surface_and_saturates_across_gaps():
    line = np.column_stack([np.arange(6) * 0.1, np.zeros(6), np.zeros(6)])
    island = np.array([[0.0, 0.5, 0.0]])  # 0.5 m from the line's start, no edge to it
    points = np.concatenate([line, island])
    knn = np.array([[0, 5, 6]] + [[i, 0, 6] for i in range(1, 7)])
    geodesic = geodesic_knn(points, knn, edge_radius=0.15, limit=1.0)
    assert np.isclose(geodesic[0, 1], 0.5, atol=1e-6)     # along the line
    assert np.isclose(geodesic[0, 2], 1.0)                  # unreachable -> the limit
    assert geodesic[0, 0] == 0.0


def test_ground_truth_overlap_and_masks(toy_batch):
    gt, scene = toy_batch["gt"], toy_batch["scene"]
    n_scene, n_model = len(scene["coarse_points"]), len(toy_batch["model"]["coarse_points"])
    assert gt["overlap"].shape == (n_scene, n_model) and gt["instance"].shape == (n_scene, n_model)
    labels = scene["coarse_labels"]
    positive = gt["overlap"] > 0.1
    rows = positive.any(1)
    # every scene superpoint with a positive patch lies on an instance, and its best instance is its label
    assert bool((labels[rows] >= 0).all())
    q, p = positive.nonzero(as_tuple=True)
    assert (gt["instance"][q, p] == labels[q]).float().mean() > 0.9
    # every instance has superpoint correspondences
    assert set(gt["instance"][q, p].tolist()) == {0, 1, 2}
    # background superpoints are never "same instance", not even with each other
    mask = scene["gt_mask"]
    assert not bool(mask[labels < 0].any())
    same = labels[:, None] == labels[scene["knn"]]
    assert torch.equal(mask, same & (labels[:, None] >= 0))


def test_overlap_of_an_exact_copy_is_high_on_the_matching_patches():
    rng = np.random.default_rng(0)
    model = rng.random((3000, 3)) * [0.8, 0.8, 0.02]  # a thin slab: every patch sees its copy
    pose = make_transform(yaw_rotation(0.7), [3.0, -1.0, 0.5])
    scene = model @ pose[:3, :3].T + pose[:3, 3]
    batch = build_inputs(model, scene, tiny_config(), np.zeros(len(scene), np.int64), pose[None])
    model_xyz = batch["model"]["coarse_points"].double()
    scene_xyz = batch["scene"]["coarse_points"].double()
    moved = model_xyz @ torch.from_numpy(pose[:3, :3]).T + torch.from_numpy(pose[:3, 3])
    nearest = torch.cdist(scene_xyz, moved).argmin(1)
    best = batch["gt"]["overlap"].argmax(1)
    # the best-overlapping model patch of (almost) every scene patch is its geometric twin
    assert (best == nearest).float().mean() > 0.8
    assert batch["gt"]["overlap"].max(1).values.median() > 0.5


def test_augment_keeps_ground_truth_consistent():
    rng = np.random.default_rng(3)
    model = rng.random((200, 3))
    pose = make_transform(yaw_rotation(0.4), [1.0, 2.0, 0.0])
    scene = model @ pose[:3, :3].T + pose[:3, 3]
    model_moved, scene_moved, labels, transforms = augment(model, scene, np.zeros(200, np.int64), pose[None], rng)
    moved = model_moved @ transforms[0, :3, :3].T + transforms[0, :3, 3]
    assert np.allclose(moved, scene_moved, atol=1e-9)
    assert np.allclose(transforms[0, 2, :3], [0, 0, 1])  # yaw only: z stays up


def test_tiled_geodesics_equal_a_global_dijkstra():
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(4)
    points = rng.random((400, 3)) * [6.0, 4.0, 0.5]
    _, knn = cKDTree(points).query(points, k=6)
    tiled = geodesic_knn(points, knn, edge_radius=0.45, limit=0.8)
    assert np.array_equal(geodesic_knn(points, knn, edge_radius=0.45, limit=0.8, workers=3), tiled)  # threads
    tree = cKDTree(points)
    graph = tree.sparse_distance_matrix(tree, 0.45, output_type="coo_matrix").tocsr()
    full = np.minimum(dijkstra(graph, directed=False, limit=0.8), 0.8)
    assert np.allclose(tiled, full[np.arange(400)[:, None], knn], atol=1e-6)
    assert 0 < (tiled == np.float32(0.8)).mean() < 1  # both reachable and saturated pairs occur


def test_inputs_only_hold_the_shape_inputs_the_embeddings_read(toy_local):
    from plugins.mrg.data import shape_inputs

    model, scene, labels, poses = toy_local
    assert shape_inputs(tiny_config()) == {"normals", "geodesic"}                    # the default, geo & age
    assert shape_inputs(tiny_config(embedding_nmm="geo")) == set()
    assert shape_inputs(tiny_config(embedding_nmm="gde")) == {"geodesic"}
    assert shape_inputs(tiny_config(embedding_nmm="age", use_nmm=False)) == set()
    assert shape_inputs(tiny_config(embedding_ram="age", use_ift=False)) == set()
    geo = tiny_config(embedding_nmm="geo")
    lean = build_inputs(model, scene, geo)
    assert not {"normals", "curvature", "geodesic"} & (set(lean["scene"]) | set(lean["model"]))
    full = build_inputs(model, scene, geo, every_input=True)
    assert {"normals", "curvature", "geodesic"} <= set(full["scene"]) & set(full["model"])
    assert torch.equal(lean["scene"]["knn"], full["scene"]["knn"])
    # the network runs on the lean inputs
    from plugins.mrg.model import MRGNet

    with torch.inference_mode():
        out = MRGNet(geo).eval()(lean, geo)
    assert out["transforms"].shape[1:] == (4, 4)


def test_a_sample_saved_with_the_old_side_names_loads_with_the_new_ones(toy_batch, tmp_path):
    from plugins.mrg.data import load_sample

    path = tmp_path / "sample_0000.pt"
    old = {"src" if name == "model" else "tgt" if name == "scene" else name: value for name, value in toy_batch.items()}
    torch.save(old, path)
    loaded = load_sample(path)
    assert list(loaded) == list(toy_batch)
    assert torch.equal(loaded["scene"]["knn"], toy_batch["scene"]["knn"])
    assert torch.equal(loaded["model"]["fine_points"], toy_batch["model"]["fine_points"])
