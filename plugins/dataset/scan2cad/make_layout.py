"""Synthetic scenes written as PointCLM's Scan2CAD release lays its files out (``layout.py``).

The real Scan2CAD pairs cannot be downloaded here; this writes scenes of the synthetic generator
in the same files, so the adapter and ``+experiment=benchmark input=scan2cad_pair`` are proven on
that layout end to end. What PointCLM's three scripts write, and what this writes in their place:

* ``make_scan2cad.py --output`` -> ``<out>/raw/data{i:05d}.npz``: ``scan`` (N, 3) float64, the
  scene's points shuffled (PointCLM shuffles too); ``shape`` (10000, 3) float64, uniform surface
  samples of the model mesh in its own frame (open3d's ``sample_points_uniformly(10000)`` there);
  ``trans`` (K, 4, 4) float64, model-to-scene poses, ``x_scan = R x_shape + t``. PointCLM also
  replaces the scan inside each instance's box by CAD samples; here the robots stay as scanned.
* ``extract_feature.py --save_root`` -> ``<out>/data{i:05d}.npz``: ``scan`` and ``shape`` reduced
  to one point per occupied 2.5 cm voxel (the first one, as MinkowskiEngine's sparse_quantize
  keeps), ``scan_ft`` / ``shape_ft`` float32 unit descriptors of those points and ``trans``.
  PointCLM's descriptors are 32-d FCGF; here they are FPFH (33-d, L2-normalised), since no FCGF
  weights are available. The adapter reads no descriptor.
* ``make_correspondence.py`` -> ``<out>/correspondence_topk_score_5cm.npy``: (P, C, 2) int64, row
  i = pair i, lines ``[shape index, scan index]`` into the feature-extracted files: the C scan
  points whose best descriptor similarity is highest, each with its most similar shape point
  (C = 10000 there; here the smallest voxelised scan of the set caps it, so every row is as long).

Pair i is scene i of the generated split; the benchmark finds them with split sizes that put
them in its split (for test: ``+benchmark.scan2cad.train_size=0 +benchmark.scan2cad.val_size=0``
``+benchmark.scan2cad.test_size=<P>``).

    python -m plugins.dataset.scan2cad.make_layout --out /tmp/scan2cad_synth --scenes 3
    python -m mrg_pipeline +experiment=benchmark input=scan2cad_pair benchmark.scan2cad.root=/tmp/scan2cad_synth \\
        +benchmark.scan2cad.train_size=0 +benchmark.scan2cad.val_size=0 +benchmark.scan2cad.test_size=3 \\
        evaluate.translation_threshold_m=0.1 filter.theta=0.7
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from .layout import pair_file

SHAPE_SAMPLES = 10_000          # make_scan2cad.py: sample_points_uniformly(10000)
FEATURE_VOXEL = 0.025           # extract_feature.py: voxel_size = 0.025
TOP_K = 10_000                  # make_correspondence.py: num_sel = 10000
CORRESPONDENCE_FILE = "correspondence_topk_score_5cm.npy"


def first_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M,) int64 sorted rows of ``points`` (N, 3): the first point of each occupied voxel."""
    cells = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(first)


def unit_descriptors(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 33) float32 L2-normalised FPFH of ``points`` (normals from 2.5 voxels, FPFH from 5)."""
    import open3d as o3d

    from plugins.features.fpfh import fpfh_descriptors

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    return fpfh_descriptors(points, np.asarray(cloud.normals), radius=5.0 * voxel, max_nn=100)


def topk_correspondences(scan_ft: np.ndarray, shape_ft: np.ndarray, count: int, block: int = 4096) -> np.ndarray:
    """make_correspondence.py's top-k: (count, 2) int64 ``[shape index, scan index]`` for the
    ``count`` scan points with the highest best similarity (descending), each paired with its most
    similar shape point. scan_ft (N, d), shape_ft (M, d) unit rows."""
    best = np.empty(len(scan_ft), np.float32)
    partner = np.empty(len(scan_ft), np.int64)
    for start in range(0, len(scan_ft), block):  # (block, M) similarities at a time
        sim = scan_ft[start:start + block] @ shape_ft.T
        partner[start:start + block] = sim.argmax(axis=1)
        best[start:start + block] = sim.max(axis=1)
    scan_rows = np.argsort(-best, kind="stable")[:count]
    return np.stack([partner[scan_rows], scan_rows], axis=1).astype(np.int64)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 3) float64 uniform samples of a mesh's surface (its vertices if it has no faces)."""
    from plugins.lib import meshes

    rng = np.random.default_rng(seed)
    if len(faces) == 0:
        return vertices[rng.choice(len(vertices), count, replace=len(vertices) < count)].astype(np.float64)
    return meshes.sample_mesh_surface(vertices, faces, count, rng)


def _save_atomic(path: Path, save, suffix: str) -> None:
    """save(temporary name) then rename to ``path``: a killed run leaves no half-written file.
    The file gets the permissions a plain open() would give (mkstemp's are owner-only)."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(handle)
    try:
        save(temporary)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _save_npz(path: Path, **arrays) -> None:
    _save_atomic(path, lambda name: np.savez(name, **arrays), ".npz")


def write_layout(scene_files: list[str | os.PathLike], out: str | os.PathLike, seed: int = 0) -> Path:
    """Write PointCLM's three outputs for the synthetic ``scene_files`` (.mcap) into ``out``.

    Returns ``out``: ``raw/dataNNNNN.npz``, ``dataNNNNN.npz`` (feature-extracted) and
    ``correspondence_topk_score_5cm.npy``, pair i = scene_files[i].
    """
    from plugins.dataset.synthetic.format import read_scene_file

    if not scene_files:
        raise ValueError("make_layout: no scene files given")
    out = Path(out)
    (out / "raw").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    extracted = []
    for index, scene_file in enumerate(scene_files):
        artefacts = read_scene_file(scene_file, ("scene", "model", "ground_truth"))
        scene, model, truth = artefacts["scene"], artefacts["model"], artefacts["ground_truth"]
        scan = scene.points.astype(np.float64) + scene.origin
        rng.shuffle(scan)
        shape = surface_samples(model.vertices.astype(np.float64) + model.origin, model.faces, SHAPE_SAMPLES,
                                seed + index)
        trans = np.asarray(truth.transforms, np.float64)
        _save_npz(pair_file(out / "raw", index), scan=scan, shape=shape, trans=trans)
        scan_v, shape_v = scan[first_per_voxel(scan, FEATURE_VOXEL)], shape[first_per_voxel(shape, FEATURE_VOXEL)]
        scan_ft, shape_ft = unit_descriptors(scan_v, FEATURE_VOXEL), unit_descriptors(shape_v, FEATURE_VOXEL)
        _save_npz(pair_file(out, index), scan=scan_v, shape=shape_v, scan_ft=scan_ft, shape_ft=shape_ft, trans=trans)
        extracted.append((scan_ft, shape_ft))
    count = min(TOP_K, *(len(scan_ft) for scan_ft, _ in extracted))
    table = np.stack([topk_correspondences(scan_ft, shape_ft, count) for scan_ft, shape_ft in extracted])
    _save_atomic(out / CORRESPONDENCE_FILE, lambda name: np.save(name, table), ".npy")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plugins.dataset.scan2cad.make_layout",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="folder to write (created)")
    parser.add_argument("--scenes", type=int, default=3, help="how many synthetic scenes (pairs)")
    parser.add_argument("--cache-dir", default="runs/cache", help="where the synthetic split is generated")
    parser.add_argument("--tiny", action="store_true", help="the tests' tiny dataset (a 1-degree scanner)")
    parser.add_argument("overrides", nargs="*", help="DatasetConfig fields, e.g. seed=3 robot=ur5")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error("--scenes must be >= 1")

    from omegaconf import OmegaConf

    from plugins.dataset.synthetic.format import read_index, scene_path
    from plugins.dataset.synthetic.generate import as_dataset_config, generate_dataset, tiny_dataset_config

    base = tiny_dataset_config() if args.tiny else as_dataset_config(None)
    values = OmegaConf.merge(OmegaConf.structured(base), OmegaConf.from_dotlist(args.overrides))
    config = dataclasses.replace(as_dataset_config(values), n_scenes=args.scenes, train_fraction=0.0,
                                 val_fraction=0.0, test_fraction=1.0, splits=["test"], progress=False)
    root = generate_dataset(config, cache_dir=args.cache_dir)
    records = [r for r in read_index(root)["scenes"] if r["split"] == "test"][: args.scenes]
    write_layout([scene_path(root, "test", r["scene_id"]) for r in records], args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
