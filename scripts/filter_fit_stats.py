"""Per-fit overlap and unexplained_ratio on a benchmark split, labelled against ground truth.

How filter_optimize's explained-scene bound (max_unexplained, unexplained_slope) was chosen: run
the benchmark's pipeline with the overlap gate low and the check off, then print, for every fit the
filter returns, its final overlap, its unexplained_ratio, the bound at that overlap
(max_unexplained_at, at the defaults), whether the defaults keep it, and whether it matches a
ground-truth robot (evaluate's paper thresholds, 15 deg / 0.2 m).

    .venv/bin/python scripts/filter_fit_stats.py benchmark.split=val benchmark.dataset.robot=xarm7
    .venv/bin/python scripts/filter_fit_stats.py --low=0.02 filter.refine_min_overlap=0.02 ...   # small robots too

``--low=X`` sets the overlap gate the fits pass (default 0.1); ``--mount=F1,F2`` adds a column of
the unexplained ratio at each mount_clearance_factor (one filter run judged several ways). Extra arguments are Hydra overrides of ``+experiment=benchmark`` (as for the benchmark itself).
Upstream stages come from the cache like any benchmark run.
"""

from __future__ import annotations

import sys

import numpy as np

from mrg_pipeline.artefacts import GroundTruth
from plugins.benchmark.benchmark import metrics_subgraph, scene_config
from plugins.benchmark.split import open_split
from plugins.dataset.synthetic.format import read_index
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.geometry import rotation_error_deg, transform_points, world_to_local
from mrg_pipeline.runner import run_pipeline
from plugins.evaluate.metrics import EvaluateConfig
from plugins.filter.filter_optimize import FilterOptimizeConfig
from plugins.lib.explained import max_unexplained_at, unexplained_ratio
from plugins.lib import clouds as ops

LOW_OVERLAP = 0.1


def main(arguments: list[str]) -> None:
    low, mounts = LOW_OVERLAP, []
    overrides = []
    for argument in arguments:
        if argument.startswith("--low="):
            low = float(argument.split("=", 1)[1])
        elif argument.startswith("--mount="):
            mounts = [float(value) for value in argument.split("=", 1)[1].split(",")]
        else:
            overrides.append(argument)
    split = open_split([f"filter.min_overlap={low}", f"filter.min_overlap_explained={low}", *overrides])
    cfg, bench, cache, scenes = split.cfg, split.bench, split.cache, split.scenes
    defaults = FilterOptimizeConfig(**{name: value for name, value in cfg.filter.items()
                                        if name in FilterOptimizeConfig.__dataclass_fields__ and name not in
                                        ("min_overlap", "min_overlap_explained")})

    thresholds = EvaluateConfig()  # the paper's success thresholds, as the benchmark counts them
    records = {r["scene_id"]: r for r in read_index(split.info["root"])["scenes"]}
    print("scene tier overlap unexplained_ratio true_fit bound kept inliers rmse_mm score visible_fraction "
          "near_robot near_te_m near_re_deg joint_spread",
          *[f"unexplained_mount{value:g}" for value in mounts])
    for scene in scenes:
        entries, _ = metrics_subgraph(scene_config(cfg, bench.input_node, scene))
        outputs = run_pipeline(build_pipeline(entries), cache, requested=["filter", "preprocess", bench.input_node],
                               progress=False).outputs
        registrations = outputs["filter"]["registrations"]
        truth = next(v for v in outputs[bench.input_node].values() if isinstance(v, GroundTruth))
        model_fine, scene_fine = outputs["preprocess"]["model_fine"], outputs["preprocess"]["scene_fine"]
        model_points, scene_points = model_fine.points.astype(np.float64), scene_fine.points.astype(np.float64)
        distance = defaults.overlap_factor * ops.point_resolution(scene_points)
        local = world_to_local(registrations.transforms, model_fine.origin, scene_fine.origin)
        fits = zip(local, registrations.transforms, registrations.overlap, registrations.inlier_counts,
                   registrations.rmse, registrations.scores)
        for transform, world, overlap, inliers, rmse, score in fits:
            placed = transform_points(transform, model_points)
            ratio = unexplained_ratio(placed, scene_points, distance, defaults.explain_band_factor * distance,
                                      transform[:3, 2], defaults.mount_clearance_factor * distance)
            re = rotation_error_deg(world[None, :3, :3], truth.transforms[:, :3, :3])
            te = np.linalg.norm(truth.transforms[:, :3, 3] - world[:3, 3], axis=1)
            hits = (re <= thresholds.rotation_threshold_deg) & (te <= thresholds.translation_threshold_m)
            true_fit = bool(hits.any())
            near = int(np.argmin(te)) if len(te) else -1
            visible = float(truth.visible_fraction[np.flatnonzero(hits)[0]]) if true_fit else float("nan")
            bound = max_unexplained_at(overlap, defaults)
            kept = overlap >= defaults.min_overlap or (overlap >= defaults.min_overlap_explained and ratio <= bound)
            others = [unexplained_ratio(placed, scene_points, distance, defaults.explain_band_factor * distance,
                                        transform[:3, 2], value * distance) for value in mounts]
            print(f"{scene.scene_id} {scene.tier} {overlap:.3f} {ratio:.3f} {int(true_fit)} {bound:.3f} {int(kept)} "
                  f"{int(inliers)} {1000 * rmse:.2f} {score:.3f} {visible:.3f} {near} "
                  f"{te[near] if near >= 0 else np.nan:.3f} {float(re[near]) if near >= 0 else np.nan:.1f} "
                  f"{records[scene.scene_id].get('joint_spread_rad', 0.0):g}", *[f"{value:.3f}" for value in others])


if __name__ == "__main__":
    main(sys.argv[1:])
