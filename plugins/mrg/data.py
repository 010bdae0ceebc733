"""Turn a scene, a model and (for training) ground truth into the network's input dict.

Everything geometric that does not need a gradient is computed here once per sample, on the CPU
with KD-trees: the KPConv pyramid, the superpoint k-NN graph, the point-to-node partition into
patches, superpoint normals and curvature (local PCA), geodesic distances along the superpoint
graph, and, given labels and poses, the ground truth (superpoint overlaps, GT neighbour masks).

Frames: ``model_points`` and ``scene_points`` are in whatever local frames the caller uses;
``gt_transforms`` map model to scene in those frames (x_scene = R x_model + t).

Batch layout (all torch tensors; nested dicts):
  backbone: stacked pyramid (backbone.stack_pyramids), model rows first
  model / scene:
    coarse_points (N_c, 3) float32, knn (N_c, k') int64 (self first; k' = min(k, N_c)),
    normals (N_c, 3) float32 unit (sign-free PCA), curvature (N_c,) float32 surface variation
      (only for an age embedding), geodesic (N_c, k') float32 metres (clamped at geodesic_limit;
      only for a gde or age embedding: ``shape_inputs``),
    fine_points (N_0, 3) float32, patches (N_c, patch_size) int64 into fine points (shadow N_0),
    node_of_fine (N_0,) int64, input_index (N_0,) int64 row of the caller's cloud nearest each fine point
  scene only, with labels: fine_labels (N_0,), coarse_labels (N_c,), gt_mask (N_c, k') bool
  gt (with poses): transforms (J, 4, 4) float32, overlap (N_c^scene, N_c^model) float32,
    instance (N_c^scene, N_c^model) int8 (GT instance of the best overlap, -1 none; at most 128 instances)
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .backbone import build_pyramid, radius_neighbours, stack_pyramids
from .config import MRGConfig, check_config

# PCA needs a handful of points to give a normal; fewer leaves the default (0, 0, 1), curvature 0.
_MIN_PCA_POINTS = 3
_PCA_NEIGHBOURS = 32
# Geodesic search tiles, in search radii (see _tiled_dijkstra): speed only, smaller subgraphs
# against more of them to cut out; the distances do not depend on it.
_TILE_FACTOR = 4.0


def _knn(points: np.ndarray, k: int, workers: int, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    k = min(k, len(points))
    tree = cKDTree(points) if tree is None else tree
    distance, index = tree.query(points, k=k, workers=workers)
    return np.asarray(distance, np.float64).reshape(len(points), k), np.asarray(index, np.int64).reshape(len(points), k)


def partition(fine: np.ndarray, coarse: np.ndarray, patch_size: int, workers: int = 1,
              nearest: tuple[np.ndarray, np.ndarray] | None = None):
    """Point-to-node partition: every fine point joins its nearest superpoint.

    ``nearest``: (distance, node) of that nearest superpoint when already queried (the pyramid's
    upsampling of level 0 when the superpoints are level 1).
    Returns node_of_fine (N_0,) int64, patches (N_c, patch_size) int64 (the patch's points nearest
    first, shadow N_0) and (N_c,) int64 full patch sizes (before the cap).
    """
    distance, node = cKDTree(coarse).query(fine, k=1, workers=workers) if nearest is None else nearest
    node = np.asarray(node, np.int64)
    order = np.lexsort((distance, node))
    sorted_nodes = node[order]
    starts = np.searchsorted(sorted_nodes, np.arange(len(coarse)))
    rank = np.arange(len(fine)) - starts[sorted_nodes]
    keep = rank < patch_size
    patches = np.full((len(coarse), patch_size), len(fine), np.int64)
    patches[sorted_nodes[keep], rank[keep]] = order[keep]
    sizes = np.bincount(node, minlength=len(coarse)).astype(np.int64)
    return node, patches, sizes


def local_shape(coarse: np.ndarray, fine: np.ndarray, radius: float, workers: int = 1,
                fine_tree: cKDTree | None = None):
    """PCA of the fine points around each superpoint: (N_c, 3) unit normals, (N_c,) surface variation
    lambda_min / sum(lambda) in [0, 1/3] (0 flat, 1/3 isotropic). ``fine_tree``: a cKDTree of ``fine``."""
    neighbours = radius_neighbours(coarse, fine, radius, _PCA_NEIGHBOURS, workers, fine_tree)
    valid = neighbours < len(fine)
    padded = np.concatenate([fine, np.zeros((1, 3), fine.dtype)]).astype(np.float64)
    gathered = padded[neighbours]                                        # (N_c, K, 3)
    counts = valid.sum(axis=1)
    # The shadow row is zero, so the masked sum is the plain sum; the centred points are masked in
    # place (the same values as multiplying by the mask, without the temporaries).
    mean = gathered.sum(axis=1) / np.maximum(counts, 1)[:, None]
    centred = np.subtract(gathered, mean[:, None], out=gathered)
    centred[~valid] = 0.0
    covariance = np.einsum("nki,nkj->nij", centred, centred) / np.maximum(counts, 1)[:, None, None]
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)              # ascending
    normals = eigenvectors[:, :, 0]
    total = eigenvalues.sum(axis=1)
    curvature = np.where(total > 1e-12, eigenvalues[:, 0] / np.maximum(total, 1e-12), 0.0)
    few = counts < _MIN_PCA_POINTS
    normals[few] = (0.0, 0.0, 1.0)
    curvature[few] = 0.0
    return normals.astype(np.float32), np.clip(curvature, 0.0, 1.0 / 3.0).astype(np.float32)


def geodesic_knn(coarse: np.ndarray, knn: np.ndarray, edge_radius: float, limit: float,
                 max_entries: int = 4_000_000, tree: cKDTree | None = None, workers: int = 1) -> np.ndarray:
    """(N_c, k) float32 shortest-path length along the superpoint graph (edges between superpoints
    closer than ``edge_radius``, weighted by length) from each superpoint to its k-NN; pairs with no
    path shorter than ``limit`` read ``limit`` (another object across a gap). ``tree``: a cKDTree
    of ``coarse``. ``workers`` threads search tiles at once (scipy's Dijkstra releases the GIL).

    Exact, and local: a path no longer than ``limit`` never leaves the ball of radius ``limit``
    around its start, so the sources of each tile of the floor plan search only the subgraph of
    the tile grown by the search radius (dense Dijkstra output per tile, not per scene).

    Two searches, because Dijkstra's work grows with the square of its radius on a surface while
    most k-NN lie close: first every superpoint searches to ``limit / 2``, which settles each
    neighbour at most that far along the graph (with the same value a search to ``limit`` gives);
    neighbours in another connected component of the graph are at ``limit`` without any search;
    only superpoints left with an unsettled neighbour of their own component search again to
    ``limit`` (about a fifth of them on a scan).
    """
    out = np.full(knn.shape, limit, np.float32)
    if len(coarse) == 0:
        return out
    tree = cKDTree(coarse) if tree is None else tree
    graph = tree.sparse_distance_matrix(tree, edge_radius, output_type="coo_matrix").tocsr()
    _, component = connected_components(graph, directed=False)
    connected = component[knn] == component[:, None]                                   # (N_c, k)
    first = 0.5 * limit
    settled = _tiled_dijkstra(coarse, graph, knn, np.arange(len(coarse)), first, limit, out, max_entries, workers)
    again = np.flatnonzero((connected & ~settled).any(axis=1))
    _tiled_dijkstra(coarse, graph, knn, again, limit, limit, out, max_entries, workers)
    return out


def _tiled_dijkstra(coarse: np.ndarray, graph, knn: np.ndarray, sources: np.ndarray, radius: float,
                    limit: float, out: np.ndarray, max_entries: int, workers: int = 1) -> np.ndarray:
    """Dijkstra from ``sources`` (S,) to their k-NN, searching to ``radius``; writes
    min(distance, limit) into ``out`` rows of the sources (``limit`` where the search found no
    path) and returns (N_c, k) bool: the entries it found (False for rows not searched).

    Sources are grouped by square tiles of side _TILE_FACTOR * radius (each group searches the
    subgraph of its tile grown by ``radius``): smaller tiles make smaller subgraphs (Dijkstra's
    dense per-source arrays) but more of them to cut out. Tiles own disjoint source rows, so
    ``workers`` threads can search them at once.
    """
    found_any = np.zeros(knn.shape, bool)
    if len(sources) == 0:
        return found_any
    tile = _TILE_FACTOR * radius
    cells = np.floor(coarse[sources, :2] / tile).astype(np.int64)
    _, cell_of, = np.unique(cells, axis=0, return_inverse=True)
    cell_of = cell_of.reshape(-1)
    order = np.argsort(cell_of, kind="stable")
    bounds = np.searchsorted(cell_of[order], np.arange(cell_of.max() + 2))
    # Regions are cut from an x-sorted copy (a binary search for the x-slab, then y inside it)
    # instead of testing every superpoint against every tile.
    by_x = np.argsort(coarse[:, 0], kind="stable")
    xs = coarse[by_x, 0].astype(np.float64)  # compared in float64, like the tile bounds

    def search(cell: int) -> None:
        members = order[bounds[cell]:bounds[cell + 1]]
        if len(members) == 0:
            return
        low = cells[members[0]] * tile - radius
        high = low + tile + 2 * radius
        slab = by_x[np.searchsorted(xs, low[0], "left"):np.searchsorted(xs, high[0], "right")]
        y = coarse[slab, 1].astype(np.float64)
        region = np.sort(slab[(y >= low[1]) & (y <= high[1])])                # sorted: positions by search
        subgraph = graph[region][:, region]
        chunk = max(1, max_entries // len(region))
        for start in range(0, len(members), chunk):
            rows = sources[members[start:start + chunk]]
            distances = dijkstra(subgraph, directed=False, indices=np.searchsorted(region, rows), limit=radius)
            neighbours = knn[rows]
            targets = np.minimum(np.searchsorted(region, neighbours), len(region) - 1)
            inside = region[targets] == neighbours
            values = distances[np.arange(len(rows))[:, None], targets]
            found = inside & np.isfinite(values)
            out[rows] = np.where(found, np.minimum(values, limit), limit)
            found_any[rows] = found

    tiles = range(cell_of.max() + 1)
    if workers > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(search, tiles))
    else:
        for cell in tiles:
            search(cell)
    return found_any


def shape_inputs(cfg: MRGConfig) -> set[str]:
    """The optional superpoint inputs the network of ``cfg`` reads: "normals" (with curvature) for
    an age embedding, "geodesic" for a gde or age one (see the module docstring)."""
    used = set()
    if cfg.use_ift:
        used.add(cfg.embedding_ram)
        if cfg.use_nmm:
            used.add(cfg.embedding_nmm)
    needed = set()
    if "age" in used:
        needed |= {"normals", "geodesic"}
    if "gde" in used:
        needed.add("geodesic")
    return needed


ALL_SHAPE_INPUTS = frozenset({"normals", "geodesic"})


def cloud_inputs(points: np.ndarray, cfg: MRGConfig, labels: np.ndarray | None = None, workers: int = 1,
                 every_input: bool = False):
    """Pyramid and superpoint geometry of one cloud (numpy; see the module docstring).
    ``every_input``: also the optional inputs the network of ``cfg`` does not read (training samples
    carry them all, so one sample folder serves networks with any embedding)."""
    points = np.asarray(points, np.float64)
    if len(points) < 3 or not np.isfinite(points).all():
        raise ValueError(f"mrg input cloud needs >= 3 finite points, got {len(points)} "
                         f"({int((~np.isfinite(points).all(axis=1)).sum())} non-finite)")
    pyramid = build_pyramid(points, cfg.voxel_size, cfg.num_levels, cfg.radius_factor, cfg.neighbour_limit,
                            labels, workers)
    coarse = pyramid["points"][cfg.coarse_level]
    fine = pyramid["points"][0]
    coarse_voxel = cfg.voxel_size * 2**cfg.coarse_level
    # KD-trees of the pyramid levels are reused; with superpoints on level 1 the pyramid's
    # upsampling of level 0 already is the nearest superpoint of every fine point.
    fine_tree, coarse_tree = pyramid["trees"][0], pyramid["trees"][cfg.coarse_level]
    nearest = None
    if cfg.coarse_level == 1:
        nearest = (pyramid["upsampling_distance"][0], pyramid["upsampling"][0])
    _, knn = _knn(coarse, cfg.k, workers, coarse_tree)
    node, patches, sizes = partition(fine, coarse, cfg.patch_size, workers, nearest)
    cloud = {
        "coarse_points": coarse, "knn": knn,
        "fine_points": fine, "patches": patches, "node_of_fine": node, "patch_sizes": sizes,
        "input_index": pyramid["input_index0"],
    }
    # Only the embeddings read the surface shape and the geodesics (PCA and Dijkstra are most of
    # the input building), so a network whose embeddings do not use them skips them.
    needed = ALL_SHAPE_INPUTS if every_input else shape_inputs(cfg)
    if "normals" in needed:
        cloud["normals"], cloud["curvature"] = local_shape(coarse, fine, cfg.radius_factor * coarse_voxel, workers,
                                                           fine_tree)
    if "geodesic" in needed:
        cloud["geodesic"] = geodesic_knn(coarse, knn, cfg.geodesic_edge_factor * coarse_voxel, cfg.geodesic_limit,
                                         tree=coarse_tree, workers=workers)
    if labels is not None:
        fine_labels = pyramid["labels0"]
        values, index = np.unique(fine_labels, return_inverse=True)
        table = np.zeros((len(coarse), len(values)), np.int64)
        np.add.at(table, (node, index.reshape(-1)), 1)
        coarse_labels = values[table.argmax(axis=1)]
        same = coarse_labels[:, None] == coarse_labels[knn]
        if not cfg.background_is_instance:
            same &= coarse_labels[:, None] >= 0
        cloud.update(fine_labels=fine_labels, coarse_labels=coarse_labels, gt_mask=same)
    return pyramid, cloud


def superpoint_overlap(model: dict, scene: dict, transforms: np.ndarray, radius: float, workers: int = 1):
    """GT overlap ratio of every (scene patch, model patch) pair, best over instances.

    For instance j (pose T_j, scene points labelled j): a model point is matched when a scene
    point of j lies within ``radius`` of T_j x, and vice versa; overlap_j(a, b) is the mean of the
    matched fractions of patch a (scene) and patch b (model). Returns (N_c^scene, N_c^model)
    float32 overlap and int64 instance (-1 where no overlap).
    """
    n_scene, n_model = len(scene["coarse_points"]), len(model["coarse_points"])
    best = np.zeros((n_scene, n_model), np.float32)
    instance = np.full((n_scene, n_model), -1, np.int64)
    model_sizes = np.maximum(model["patch_sizes"], 1).astype(np.float64)
    scene_sizes = np.maximum(scene["patch_sizes"], 1).astype(np.float64)
    for j, transform in enumerate(np.asarray(transforms, np.float64)):
        on_instance = np.flatnonzero(scene["fine_labels"] == j)
        if len(on_instance) == 0:
            continue
        moved = model["fine_points"].astype(np.float64) @ transform[:3, :3].T + transform[:3, 3]
        instance_points = scene["fine_points"][on_instance].astype(np.float64)
        model_matched = np.zeros((n_scene, n_model))
        distance, nearest = cKDTree(instance_points).query(moved, k=1, distance_upper_bound=radius, workers=workers)
        hit = np.isfinite(distance)
        np.add.at(model_matched, (scene["node_of_fine"][on_instance[nearest[hit]]], model["node_of_fine"][hit]), 1.0)
        scene_matched = np.zeros((n_scene, n_model))
        distance, nearest = cKDTree(moved).query(instance_points, k=1, distance_upper_bound=radius, workers=workers)
        hit = np.isfinite(distance)
        np.add.at(scene_matched, (scene["node_of_fine"][on_instance[hit]], model["node_of_fine"][nearest[hit]]), 1.0)
        overlap = (model_matched / model_sizes[None, :] + scene_matched / scene_sizes[:, None]) / 2.0
        better = overlap > best
        best[better] = overlap[better]
        instance[better] = j
    return best, instance


def _to_torch(values: dict) -> dict:
    out = {}
    for name, value in values.items():
        if isinstance(value, np.ndarray):
            if value.dtype == np.float64:
                value = value.astype(np.float32)
            out[name] = torch.from_numpy(np.ascontiguousarray(value))
        else:
            out[name] = value
    return out


def build_inputs(model_points: np.ndarray, scene_points: np.ndarray, cfg: MRGConfig,
                 scene_labels: np.ndarray | None = None, gt_transforms: np.ndarray | None = None,
                 workers: int = 1, every_input: bool = False) -> dict:
    """The network's input dict for one (model, scene) pair (see the module docstring).

    model_points (N, 3), scene_points (M, 3): float, local frames, metres.
    scene_labels (M,) int: j >= 0 instance j, -1 background, -2 distractors (training only).
    gt_transforms (J, 4, 4): model -> scene poses of the labelled instances (training only).
    every_input: compute the optional inputs that this network does not read (``cloud_inputs``).
    """
    check_config(cfg)
    if gt_transforms is not None and len(gt_transforms) > 128:
        raise ValueError(f"build_inputs: gt_transforms holds {len(gt_transforms)} instances; at most 128 are supported")
    if gt_transforms is not None and scene_labels is None:
        raise ValueError("build_inputs: gt_transforms need scene_labels (which points belong to which instance)")
    model_inputs = cloud_inputs(model_points, cfg, None, workers, every_input)
    scene_inputs = cloud_inputs(scene_points, cfg, scene_labels, workers, every_input)
    batch = pair_batch(model_inputs, scene_inputs)
    if gt_transforms is not None:
        transforms = np.asarray(gt_transforms, np.float64).reshape(-1, 4, 4)
        overlap, instance = superpoint_overlap(model_inputs[1], scene_inputs[1], transforms, cfg.matching_radius,
                                               workers)
        # int8 instance ids: the dense (N_scene, N_model) table dominates a sample's size on disk
        batch["gt"] = _to_torch({"transforms": transforms, "overlap": overlap,
                                 "instance": np.clip(instance, -1, 127).astype(np.int8)})
    return batch


def pair_batch(model_inputs: tuple[dict, dict], scene_inputs: tuple[dict, dict]) -> dict:
    """The network's input dict (no ground truth) from the ``cloud_inputs`` (pyramid, cloud) of the
    model and of the scene: one cloud's inputs can serve several pairs (the stage pairs one scan
    with the model in several orientations). Neither input is modified."""
    (model_pyramid, model), (scene_pyramid, scene) = model_inputs, scene_inputs
    return {"backbone": stack_pyramids(model_pyramid, scene_pyramid), "model": _to_torch(model),
            "scene": _to_torch(scene)}


# Sample files written before the sides were named model/scene hold them as src/tgt.
LEGACY_SIDES = {"src": "model", "tgt": "scene"}


def load_sample(path) -> dict:
    """A training sample (``build_inputs`` dict) saved with torch.save; a sample of an older
    version (sides ``src``/``tgt``) is read with today's names."""
    batch = torch.load(path, weights_only=False)
    return {LEGACY_SIDES.get(name, name): value for name, value in batch.items()}


def to_device(batch, device):
    """Move every tensor of a (nested) batch to ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, dict):
        return {name: to_device(value, device) for name, value in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(value, device) for value in batch)
    return batch


# ---------------------------------------------------------------------------------------------
# Training-time augmentation (numpy, before build_inputs)
# ---------------------------------------------------------------------------------------------

def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def augment(model: np.ndarray, scene: np.ndarray, labels: np.ndarray, transforms: np.ndarray,
            rng: np.random.Generator, crop_radius: float = 0.0, noise_sigma: float = 0.0):
    """Random yaw of both clouds (robots stand upright: z stays up), optional crop of the scene to a
    vertical cylinder of ``crop_radius`` metres around a random instance, Gaussian jitter.

    Returns model (N, 3), scene (M', 3), labels (M',), transforms (J, 4, 4) model -> scene.
    """
    transforms = np.asarray(transforms, np.float64).reshape(-1, 4, 4)
    model_rotation, scene_rotation = _yaw(rng.uniform(0, 2 * np.pi)), _yaw(rng.uniform(0, 2 * np.pi))
    centre = scene.mean(axis=0)
    model = np.asarray(model, np.float64) @ model_rotation.T
    scene = (np.asarray(scene, np.float64) - centre) @ scene_rotation.T + centre
    moved = transforms.copy()
    moved[:, :3, :3] = scene_rotation @ transforms[:, :3, :3] @ model_rotation.T
    moved[:, :3, 3] = (transforms[:, :3, 3] - centre) @ scene_rotation.T + centre
    if crop_radius > 0 and len(moved):
        anchor = moved[rng.integers(len(moved)), :3, 3] + rng.normal(0.0, crop_radius / 4, 3)
        keep = np.linalg.norm((scene - anchor)[:, :2], axis=1) <= crop_radius
        if keep.sum() >= 3:
            scene, labels = scene[keep], labels[keep]
    if noise_sigma > 0:
        model = model + rng.normal(0.0, noise_sigma, model.shape)
        scene = scene + rng.normal(0.0, noise_sigma, scene.shape)
    return model, scene, labels, moved
