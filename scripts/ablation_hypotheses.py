"""Why theta (Table 10) and IHG (Table 7) leave MF unchanged: their effect on the hypotheses.

Runs the benchmark's pipeline (upstream stages from the cache) on a split and measures, per scene:

theta  the ground-truth robots' pairwise similarity sim = 1 - ADD / r (the filter's r and ADD
       points): theta can only merge two real robots when their sim reaches it; for each theta, how
       many hypotheses survive the filter's first duplicate suppression (before refinement), how
       many registrations come out, with max_shared on (0.5) and off (1.0), and MR/MP/MF.
IHG    mrg_matching with use_ihg on and off at several N_l (num_correspondences): whether region
       growing ran (the "grown" branch of Algorithm 1), how many ground-truth robots the coarse
       correspondences touch (a target superpoint within 0.1 m of the placed model), hypothesis
       recall (a GT robot with any hypothesis within the paper's 15 deg / 0.2 m), MF after the filter.

    .venv/bin/python scripts/ablation_hypotheses.py theta benchmark.split=val
    .venv/bin/python scripts/ablation_hypotheses.py ihg benchmark.split=val benchmark.max_scenes=5
    .venv/bin/python scripts/ablation_hypotheses.py pairs benchmark.split=val   # the robots' pairwise sim only

Extra arguments are Hydra overrides of ``+experiment=benchmark``. Prints markdown tables.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
from omegaconf import OmegaConf
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import GroundTruth, Registrations
from plugins.benchmark.benchmark import metrics_subgraph, scene_config
from plugins.benchmark.split import open_split
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.geometry import model_diameter, pairwise_add, transform_points, world_to_local
from mrg_pipeline.runner import run_pipeline
from plugins.evaluate.metrics import EvaluateConfig, aggregate, evaluate, pose_error_matrices, proposed_counts
from plugins.filter import filter_optimize as fo

THETAS = (0.05, 0.4, 0.6, 0.8, 0.9, 0.99)
# max_shared off (1.0) too at these, to see whether it does theta's job
SHARED_OFF_THETAS = (0.4, 0.99)
SEEDS = (256, 64, 16)


def scenes_and_outputs(overrides: list[str], nodes: list[str]):
    """Yield (scene, outputs of ``nodes``, the scene's resolved config) for every benchmark scene."""
    split = open_split(overrides)
    cfg, bench, cache, scenes = split.cfg, split.bench, split.cache, split.scenes
    for scene in scenes:
        scene_cfg = scene_config(cfg, bench.input_node, scene)
        entries, _ = metrics_subgraph(scene_cfg)
        outputs = run_pipeline(build_pipeline(entries), cache, requested=[*nodes, bench.input_node],
                               progress=False).outputs
        yield scene, outputs, scene_cfg, bench.input_node


def _add_points(model_points: np.ndarray) -> np.ndarray:
    """The filter's ADD subsample of the coarse model (filter_optimize.ADD_POINTS, evenly strided)."""
    count = min(fo.ADD_POINTS, len(model_points))
    return model_points[np.linspace(0, len(model_points) - 1, count).astype(int)]


def _truth(outputs: dict, input_node: str) -> GroundTruth:
    return next(v for v in outputs[input_node].values() if isinstance(v, GroundTruth))


def _hit_matrix(transforms: np.ndarray, truth: GroundTruth, thresholds: EvaluateConfig | None = None) -> np.ndarray:
    """(H, G) bool: hypothesis h within the paper's thresholds of ground-truth robot g."""
    thresholds = thresholds or EvaluateConfig()
    re, te = pose_error_matrices(transforms, truth.transforms)
    return (re <= thresholds.rotation_threshold_deg) & (te <= thresholds.translation_threshold_m)


def _filter_args(outputs: dict) -> dict:
    pre = outputs["preprocess"]
    return {"model": pre["model_coarse"], "scene": pre["scene_coarse"], "model_fine": pre["model_fine"],
            "scene_fine": pre["scene_fine"]}


def _filter_config(scene_cfg) -> fo.FilterOptimizeConfig:
    values = {k: v for k, v in OmegaConf.to_container(scene_cfg.filter, resolve=True).items()
              if k not in ("stage", "inputs")}
    return fo.FilterOptimizeConfig(**values)


def _metrics(registrations: Registrations, truth: GroundTruth):
    return evaluate(EvaluateConfig(), registrations=[registrations], ground_truth=truth)["metrics"]


def _pct(summary: dict, key: str) -> str:
    return f"{100 * summary[key]:.2f}"


class SuppressCounter:
    """Wraps filter_optimize._suppress: records (hypotheses in, kept) of each call."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []
        self.kept: list[list[int]] = []
        self.original = fo._suppress

    def __call__(self, transforms, order, add_points, radius, theta):
        kept = self.original(transforms, order, add_points, radius, theta)
        self.calls.append((len(order), len(kept)))
        self.kept.append(list(kept))
        return kept

    def __enter__(self):
        fo._suppress = self
        return self

    def __exit__(self, *exc):
        fo._suppress = self.original


def theta_study(overrides: list[str]) -> None:
    rows: dict[tuple[float, float], dict] = {}
    sims = []
    for scene, outputs, scene_cfg, input_node in scenes_and_outputs(overrides, ["estimator", "preprocess"]):
        truth = _truth(outputs, input_node)
        hypotheses = outputs["estimator"]["hypotheses"]
        args = _filter_args(outputs)
        model_points = args["model"].points.astype(np.float64)
        radius = model_diameter(model_points)
        add_points = _add_points(model_points)
        if len(truth) > 1:
            add = pairwise_add(truth.transforms, truth.transforms, add_points)
            upper = np.triu_indices(len(truth), 1)
            sims.extend((1.0 - add[upper] / radius).tolist())
        base = _filter_config(scene_cfg)
        for theta in THETAS:
            for max_shared in (base.max_shared, 1.0) if theta in SHARED_OFF_THETAS else (base.max_shared,):
                config = dataclasses.replace(base, theta=theta, max_shared=max_shared)
                tick = time.perf_counter()
                with SuppressCounter() as counter:
                    registrations = fo.filter_optimize(config, hypotheses=hypotheses, **args)["registrations"]
                row = rows.setdefault((theta, max_shared), {"metrics": [], "first": 0, "second_in": 0, "second": 0,
                                                            "pred": 0, "seconds": 0.0, "hypotheses": 0,
                                                            "first_robots": 0, "first_duplicates": 0, "first_false": 0})
                # the first suppression's survivors (before refinement and max_hypotheses): the robots
                # they hit (15 deg / 0.2 m), the further hits of an already hit robot, the misses
                kept = counter.kept[0] if counter.kept else []
                first = hypotheses.transforms[kept] if kept else np.zeros((0, 4, 4))
                hit = _hit_matrix(first, truth)
                robots = int(hit.any(axis=0).sum())
                row["first_robots"] += robots
                row["first_duplicates"] += int(hit.any(axis=1).sum()) - robots
                row["first_false"] += int((~hit.any(axis=1)).sum())
                row["metrics"].append(_metrics(registrations, truth))
                row["first"] += counter.calls[0][1]
                row["second_in"] += counter.calls[1][0] if len(counter.calls) > 1 else 0
                row["second"] += counter.calls[1][1] if len(counter.calls) > 1 else 0
                row["pred"] += len(registrations)
                row["hypotheses"] += counter.calls[0][0]
                row["seconds"] += time.perf_counter() - tick
        print(f"scene {scene.scene_id} ({scene.tier}, {len(truth)} robots, {len(hypotheses)} hypotheses) done",
              file=sys.stderr, flush=True)
        _theta_table(rows, sims)


def _theta_table(rows: dict, sims: list) -> None:
    """The tables over the scenes so far (printed after every scene: a long run can be read early)."""
    n_scenes = len(next(iter(rows.values()))["metrics"])
    sims = np.array(sims) if sims else np.zeros(1)
    print(f"\n## After {n_scenes} scene(s)\n\nGround-truth robot pairs: {len(sims)}; sim = 1 - ADD / r: max "
          f"{sims.max():.3f}, quantiles 50/90/99 % {np.quantile(sims, 0.5):.3f} / {np.quantile(sims, 0.9):.3f} / "
          f"{np.quantile(sims, 0.99):.3f}; pairs with sim >= 0.4: {int((sims >= 0.4).sum())}, >= 0: "
          f"{int((sims >= 0).sum())}\n")
    print("| theta | max_shared | hypotheses in (sum) | kept by the 1st suppression | of them: robots hit / "
          "duplicate hits / misses | refined -> kept by the 2nd | registrations | MR | MP | MF | filter s/scene |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (theta, max_shared), row in rows.items():
        summary = aggregate(row["metrics"])
        print(f"| {theta:.2f} | {max_shared:.1f} | {row['hypotheses']} | {row['first']} | {row['first_robots']} / "
              f"{row['first_duplicates']} / {row['first_false']} | {row['second_in']} -> "
              f"{row['second']} | {row['pred']} | {_pct(summary, 'MR_o2o')} | {_pct(summary, 'MP_o2o')} | "
              f"{_pct(summary, 'MF_o2o')} | {row['seconds'] / n_scenes:.1f} |", flush=True)


def pairs_study(overrides: list[str]) -> None:
    """sim = 1 - ADD / r of every pair of ground-truth robots of the split (no filter run)."""
    sims, distances, scenes = [], [], 0
    for scene, outputs, scene_cfg, input_node in scenes_and_outputs(overrides, ["preprocess"]):
        truth = _truth(outputs, input_node)
        model_points = outputs["preprocess"]["model_coarse"].points.astype(np.float64)
        radius = model_diameter(model_points)
        add_points = _add_points(model_points)
        scenes += 1
        if len(truth) > 1:
            upper = np.triu_indices(len(truth), 1)
            add = pairwise_add(truth.transforms, truth.transforms, add_points)[upper]
            sims.extend((1.0 - add / radius).tolist())
            base = np.linalg.norm(truth.transforms[:, None, :3, 3] - truth.transforms[None, :, :3, 3], axis=-1)[upper]
            distances.extend((base / radius).tolist())
    sims, distances = np.array(sims), np.array(distances)
    print(f"{scenes} scenes, {len(sims)} pairs of ground-truth robots; r = the model diameter")
    gap = 1 - sims
    print(f"sim = 1 - ADD / r: max {sims.max():.3f}, quantiles 1/10/50 % of 1 - sim {np.quantile(gap, 0.01):.3f} / "
          f"{np.quantile(gap, 0.1):.3f} / {np.quantile(gap, 0.5):.3f}; pairs with sim >= 0: {int((sims >= 0).sum())}")
    print(f"base distance / r: min {distances.min():.3f}, 1 % quantile {np.quantile(distances, 0.01):.3f}")


class HypothesisRecorder:
    """Wraps plugins.mrg.model.generate_hypotheses: keeps each call's result, the scene superpoints
    (local frame) and the size of the grown region."""

    def __init__(self) -> None:
        import plugins.mrg.model as model_module

        self.module = model_module
        self.original = model_module.generate_hypotheses
        self.calls: list[dict] = []

    def __call__(self, model_feats, scene_feats, scene_points, scene_knn, scene_mask, num_correspondences,
                 use_ihg=True, grow_fraction=1.0):
        from plugins.mrg.ihg import grow_regions, matching_scores, top_k_correspondences

        out = self.original(model_feats, scene_feats, scene_points, scene_knn, scene_mask, num_correspondences,
                            use_ihg, grow_fraction)
        region = 0
        if scene_mask is not None:
            _, seeds, _ = top_k_correspondences(matching_scores(model_feats, scene_feats), num_correspondences)
            region = int(grow_regions(seeds, scene_knn, scene_mask, grow_fraction).sum())
        self.calls.append({"scene": out["scene"].cpu().numpy(), "grown": bool(out["grown"]), "region": region,
                           "scene_points": scene_points.cpu().numpy().astype(np.float64)})
        return out

    def __enter__(self):
        self.module.generate_hypotheses = self
        return self

    def __exit__(self, *exc):
        self.module.generate_hypotheses = self.original


def _touched(call: dict, truth: GroundTruth, model_points: np.ndarray, scene_origin: np.ndarray,
             model_origin: np.ndarray) -> np.ndarray:
    """(G,) number of the call's coarse correspondences whose scene superpoint lies within 0.1 m of
    each placed ground-truth robot (coarse model points, local frame of the scene)."""
    seeds = call["scene_points"][call["scene"]]
    counts = np.zeros(len(truth), np.int64)
    for g, transform in enumerate(world_to_local(truth.transforms, model_origin, scene_origin)):
        d, _ = cKDTree(transform_points(transform, model_points)).query(seeds, k=1, distance_upper_bound=0.1)
        counts[g] = int(np.isfinite(d).sum())
    return counts


def ihg_study(overrides: list[str]) -> None:
    from plugins.mrg.checkpoint_io import weights_from_checkpoint
    from plugins.mrg.matching import mrg_matching, MRGMatchingConfig

    thresholds = EvaluateConfig()
    weights = None  # the network of the mrg_weights node (estimator=mrg runs it alone), read once
    rows: dict[tuple[int, bool], dict] = {}
    for scene, outputs, scene_cfg, input_node in scenes_and_outputs(overrides, ["preprocess"]):
        truth = _truth(outputs, input_node)
        args = _filter_args(outputs)
        values = {k: v for k, v in OmegaConf.to_container(scene_cfg.estimator, resolve=True).items()
                  if k not in ("stage", "inputs")}
        base = MRGMatchingConfig(**{**values, "threads": 1})
        if weights is None:
            weights = weights_from_checkpoint(OmegaConf.to_container(scene_cfg.mrg_weights, resolve=True)["checkpoint"])
        filter_config = _filter_config(scene_cfg)
        model_points = args["model"].points.astype(np.float64)
        for seeds in SEEDS:
            for use_ihg in (True, False):
                config = dataclasses.replace(base, num_correspondences=seeds, use_ihg=use_ihg)
                tick = time.perf_counter()
                with HypothesisRecorder() as recorder:
                    hypotheses = mrg_matching(config, model=args["model"], scene=args["scene"],
                                              weights=weights)["hypotheses"]
                network = time.perf_counter() - tick
                registrations = fo.filter_optimize(filter_config, hypotheses=hypotheses, **args)["registrations"]
                call = recorder.calls[0]
                touched = _touched(call, truth, model_points, args["scene"].origin, args["model"].origin)
                row = rows.setdefault((seeds, use_ihg), {"metrics": [], "grown": 0, "region": 0, "gt": 0, "touched": 0,
                                                         "touched_min": [], "recalled": 0, "hypotheses": 0,
                                                         "seconds": 0.0, "scenes": 0})
                row["metrics"].append(_metrics(registrations, truth))
                row["grown"] += call["grown"]
                row["region"] += call["region"]
                row["gt"] += len(truth)
                row["touched"] += int((touched > 0).sum())
                row["touched_min"].extend(touched.tolist())
                row["recalled"] += proposed_counts(hypotheses.transforms, truth, thresholds)["recalled_proposed_0"]
                row["hypotheses"] += len(hypotheses)
                row["seconds"] += network
                row["scenes"] += 1
        print(f"scene {scene.scene_id} ({scene.tier}, {len(truth)} robots) done", file=sys.stderr, flush=True)
        _ihg_table(rows)


def _ihg_table(rows: dict) -> None:
    """The table over the scenes so far (printed after every scene)."""
    print(f"\n## After {next(iter(rows.values()))['scenes']} scene(s)\n")
    print("| N_l | IHG | grown (scenes) | region size (mean) | GT robots touched by the coarse corr. | "
          "coarse corr. per robot (median / min) | hypotheses (mean) | hypothesis recall | MR | MP | MF | "
          "network s/scene |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (seeds, use_ihg), row in rows.items():
        summary = aggregate(row["metrics"])
        per_robot = np.array(row["touched_min"])
        n = row["scenes"]
        print(f"| {seeds} | {'on' if use_ihg else 'off'} | {row['grown']}/{n} | {row['region'] / n:.0f} | "
              f"{row['touched']}/{row['gt']} | {np.median(per_robot):.0f} / {per_robot.min()} | "
              f"{row['hypotheses'] / n:.0f} | {row['recalled']}/{row['gt']} | {_pct(summary, 'MR_o2o')} | "
              f"{_pct(summary, 'MP_o2o')} | {_pct(summary, 'MF_o2o')} | {row['seconds'] / n:.1f} |", flush=True)


if __name__ == "__main__":
    studies = {"theta": theta_study, "ihg": ihg_study, "pairs": pairs_study}
    if len(sys.argv) < 2 or sys.argv[1] not in studies:
        sys.exit("usage: scripts/ablation_hypotheses.py theta|ihg|pairs [hydra overrides of +experiment=benchmark]")
    studies[sys.argv[1]](sys.argv[2:])
