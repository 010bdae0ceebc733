"""How close the scan lets a pose get: per robot, the filter's pose error next to an oracle fit's.

The oracle fits the model to the robot's own raw points (the dataset's per-point instance labels),
scene-to-model point-to-plane ICP from the true pose at 3, 2 and 1.5 cm. What it misses is in the
points themselves (station misregistration, range noise), not in the method; the filter's error
beyond it is. One row per ground-truth robot (te/re: filter's hit, NaN if missed; base-frame error
vectors ex..ez of the filter, ox..oz of the oracle, metres):

    .venv/bin/python scripts/pose_oracle.py out.tsv benchmark.split=val <dataset overrides> [filter.x=...]

Extra arguments are Hydra overrides of ``+experiment=benchmark``; upstream stages come from the cache.
It ends with the medians and p90s over the found robots (``pose_oracle.py --summary out.tsv`` reprints them).
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import GroundTruth
from plugins.benchmark.benchmark import metrics_subgraph, scene_config
from plugins.benchmark.split import open_split
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.geometry import invert_transform, rotation_error_deg, transform_points
from mrg_pipeline.runner import run_pipeline
from plugins.lib.icp import icp_step

ORACLE_DISTANCES = (0.03, 0.02, 0.015)


def oracle_fit(pose: np.ndarray, model: np.ndarray, normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """pose (4, 4) refined so that the robot's own points (K, 3) lie on the model (N, 3) surface."""
    tree = cKDTree(model)
    for distance in ORACLE_DISTANCES:
        for _ in range(40):
            moved = transform_points(invert_transform(pose), points)
            d, nearest = tree.query(moved, distance_upper_bound=distance)
            hit = np.isfinite(d)
            if hit.sum() < 10:
                return pose
            step = icp_step(moved[hit], model[nearest[hit]], normals[nearest[hit]], "point_to_plane")
            pose = pose @ invert_transform(step)
            if np.abs(step[:3, 3]).max() < 1e-7:
                break
    return pose


def main(out: str, overrides: list[str]) -> None:
    split = open_split(overrides)
    cfg, bench, cache, scenes = split.cfg, split.bench, split.cache, split.scenes
    with open(out, "w") as table:
        table.write("scene tier j te_pipe re_pipe te_oracle re_oracle d_pipe_oracle ex ey ez ox oy oz npts\n")
        for scene in scenes:
            entries, _ = metrics_subgraph(scene_config(cfg, bench.input_node, scene))
            outputs = run_pipeline(build_pipeline(entries), cache, requested=["filter", "preprocess", bench.input_node],
                                   progress=False).outputs
            found = outputs["filter"]["registrations"].transforms
            source = outputs[bench.input_node]
            truth = next(v for v in source.values() if isinstance(v, GroundTruth))
            model_fine = outputs["preprocess"]["model_fine"]
            model = model_fine.points.astype(np.float64) + model_fine.origin
            normals = model_fine.normals.astype(np.float64)
            points = source["scene"].points.astype(np.float64) + source["scene"].origin
            for j, true_pose in enumerate(truth.transforms):
                own = points[source["scene"].labels == j]
                if len(own) < 50:
                    continue
                oracle = oracle_fit(true_pose.copy(), model, normals, own)
                te_oracle = np.linalg.norm(oracle[:3, 3] - true_pose[:3, 3])
                re_oracle = float(rotation_error_deg(oracle[None, :3, :3], true_pose[None, :3, :3])[0])
                oracle_base = true_pose[:3, :3].T @ (oracle[:3, 3] - true_pose[:3, 3])
                values = [np.nan] * 8 + list(oracle_base)
                if len(found):
                    te = np.linalg.norm(found[:, :3, 3] - true_pose[:3, 3], axis=1)
                    k = int(np.argmin(te))
                    re = float(rotation_error_deg(found[k][None, :3, :3], true_pose[None, :3, :3])[0])
                    if te[k] <= 0.2 and re <= 15.0:  # evaluate's paper thresholds
                        values = [te[k], re, te_oracle, re_oracle, np.linalg.norm(found[k][:3, 3] - oracle[:3, 3]),
                                  *(true_pose[:3, :3].T @ (found[k][:3, 3] - true_pose[:3, 3])), *oracle_base]
                if np.isnan(values[2]):
                    values[2:4] = [te_oracle, re_oracle]
                table.write(f"{scene.scene_id} {scene.tier} {j} " + " ".join(f"{v:.5f}" for v in values)
                            + f" {len(own)}\n")
    summarise(out)


def summarise(path: str) -> None:
    """Median and p90 of the filter's and the oracle's errors over the robots the filter found."""
    rows = np.array([[float(v) for v in line.split()[3:]] for line in open(path).readlines()[1:]]).reshape(-1, 12)
    hit = np.isfinite(rows[:, 0])
    print(f"{int(hit.sum())} of {len(rows)} robots found")
    for name, column, scale in (("TE filter mm", 0, 1e3), ("TE oracle mm", 2, 1e3), ("|filter - oracle| mm", 4, 1e3),
                                ("RE filter deg", 1, 1.0), ("RE oracle deg", 3, 1.0)):
        values = rows[hit, column] * scale
        print(f"{name:22s} median {np.median(values):6.2f}  p90 {np.percentile(values, 90):6.2f}")
    print("mean base-frame error mm: filter", np.round(rows[hit, 5:8].mean(axis=0) * 1e3, 2),
          "oracle", np.round(rows[hit, 8:11].mean(axis=0) * 1e3, 2))


if __name__ == "__main__":
    if sys.argv[1] == "--summary":
        summarise(sys.argv[2])
    else:
        main(sys.argv[1], sys.argv[2:])
