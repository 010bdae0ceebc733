"""The articulated-robot figures of a benchmark run on a posed split (issue 20).

    python -m plugins.benchmark.posed +dataset@benchmark.dataset=posed_medium \
        benchmark.dataset.n_scenes=6 --max-scenes 3 --out articulation.json

runs the benchmark's pipeline (``+experiment=benchmark`` with the given overrides; stages the
benchmark already ran are cache hits) on the split's scenes and measures the base pose's MF at
the paper's and the strict thresholds (of the articulated poses and of the filter's, before the
fit), and, over the predictions the evaluation matched to a ground-truth robot (one-to-one, the
paper's thresholds):

* joint angle error per joint, |q_fit - q_true| (revolute joints wrapped to [-pi, pi]), for joints
  whose child link holds at least ``--min-link-points`` scan points of its robot: the scan points
  labelled with the robot, each given to the link whose true posed surface is nearest (within
  2 cm); median, p90 and max, over all such joints and per joint;
* the share of matched robots whose every link surface lies within 1 cm of the scan: every link
  holding at least ``--min-surface-points`` of its robot's scan points has the 75th percentile
  (``--surface-percentile``) of their point-to-surface distances to the fitted link (nearest link
  sample, along its normal) at most 1 cm. Not the 90th: the scanners' range noise (up to 5 mm
  sigma, whose 90th percentile is 8 mm) puts it near 1 cm at the true link frames already; not the
  median: a link turned about an axis in its side faces' planes leaves half its points in place.
  The same measure with the true link frames (what the scan noise allows) and with the
  rigid pose at the nominal configuration (the filter's, before the fit) is reported beside it;
* the base pose's rotation / translation errors before (filter) and after (articulate) the fit;
* the articulate stage's compute seconds per instance it was given.

Writes ``--out`` (JSON, every instance's figures) and prints a markdown summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

SURFACE_M = 0.01
ASSIGN_M = 0.02


def _wrapped(error: np.ndarray, revolute: np.ndarray) -> np.ndarray:
    return np.where(revolute, (error + np.pi) % (2 * np.pi) - np.pi, error)


def _posed_samples(kinematics, frames: np.ndarray):
    """Every link sample and normal posed at (L, 4, 4) world link frames: (P, 3), (P, 3)."""
    link = kinematics.sample_link.astype(np.int64)
    rotation, translation = frames[link, :3, :3], frames[link, :3, 3]
    points = np.einsum("pij,pj->pi", rotation, kinematics.samples.astype(np.float64)) + translation
    normals = np.einsum("pij,pj->pi", rotation, kinematics.sample_normals.astype(np.float64))
    return points, normals, link


def _link_distance(kinematics, frames: np.ndarray, points: np.ndarray, owner: np.ndarray, min_points: int,
                   percentile: float) -> np.ndarray:
    """(L,) the ``percentile`` of the point-to-surface distances of each link's scan points
    (``owner``) to the link posed at
    ``frames``; NaN for a link with fewer than ``min_points`` points."""
    posed, normals, link = _posed_samples(kinematics, frames)
    links = len(kinematics.link_names)
    out = np.full(links, np.nan)
    for k in range(links):  # a loop over links (a dozen); each query vectorised
        mine = owner == k
        own = link == k
        if mine.sum() < min_points or not own.any():
            continue
        tree = cKDTree(posed[own])
        _, nearest = tree.query(points[mine])
        offset = points[mine] - posed[own][nearest]
        plane = np.abs(np.einsum("ij,ij->i", offset, normals[own][nearest]))
        # along the normal near the sample, the full distance past one sample spacing off it
        distance = np.where(np.linalg.norm(offset, axis=1) < 0.02, plane, np.linalg.norm(offset, axis=1))
        out[k] = float(np.percentile(distance, percentile))
    return out


def scene_figures(kinematics, articulations, fitted_registrations, rigid_registrations, metrics, truth, scene,
                  record: dict, min_link_points: int, min_surface_points: int,
                  surface_percentile: float = 75.0) -> dict:
    """The per-instance figures of one scene (module docstring)."""
    from plugins.io.urdf import link_transforms

    joint_names = list(record.get("joint_names") or [])
    true_joints = np.asarray(record.get("joints") or np.zeros((len(truth.transforms), 0)), np.float64)
    actuated = [kinematics.joint_names[j] for j in kinematics.actuated]
    revolute = np.array([kinematics.joint_types[j] != "prismatic" for j in kinematics.actuated])
    child = kinematics.joint_child[kinematics.actuated]
    labels = scene.labels if scene.labels is not None else np.full(len(scene), -1)
    points = scene.world_points()
    out = []
    for i, g in enumerate(metrics.matched_ground_truth.tolist()):
        if g < 0 or not articulations.joint_names:
            continue
        q_true = kinematics.nominal[kinematics.actuated].copy()
        if joint_names:
            column = {n: c for c, n in enumerate(joint_names)}
            q_true = np.array([true_joints[g, column[n]] if n in column else q_true[a]
                               for a, n in enumerate(actuated)])
        full = kinematics.nominal.copy()
        full[kinematics.actuated] = q_true
        true_frames = truth.transforms[g] @ link_transforms(kinematics, full)
        mine = np.flatnonzero(labels == g)
        posed, _, link = _posed_samples(kinematics, true_frames)
        distance, nearest = cKDTree(posed).query(points[mine], distance_upper_bound=ASSIGN_M)
        found = np.isfinite(distance)
        robot_points, owner = points[mine][found], link[nearest[found]]
        link_points = np.bincount(owner, minlength=len(kinematics.link_names))
        # an instance articulate added (a filter candidate it refitted) has no filter pose
        rigid_pose = rigid_registrations.transforms[i] if i < len(rigid_registrations) else None
        posed_frames = [("fitted", articulations.link_transforms[i]), ("truth", true_frames)]
        if rigid_pose is not None:
            posed_frames.append(("rigid", rigid_pose @ link_transforms(kinematics, kinematics.nominal)))
        surface = {name: _link_distance(kinematics, frames, robot_points, owner, min_surface_points,
                                        surface_percentile) for name, frames in posed_frames}
        error = _wrapped(articulations.joints[i] - q_true, revolute)
        # the base's yaw about the first joint's axis and that joint are one degree of freedom on a
        # round base: the child link's turn about the axis is their sum, what the scan fixes
        combined = None
        first = _base_joint(kinematics)
        if first is not None:
            a, link = first, int(kinematics.joint_child[kinematics.actuated[first]])
            relative = np.linalg.inv(true_frames[link]) @ articulations.link_transforms[i][link]
            axis = kinematics.joint_axes[kinematics.actuated[a]]
            combined = float(Rotation.from_matrix(relative[:3, :3]).as_rotvec() @ axis)
        out.append({
            "scene_id": record["scene_id"], "tier": record["tier"], "robot": record.get("robot"),
            "fitted": bool(articulations.fitted[i]), "status": articulations.status[i],
            "joints": actuated, "error": error.tolist(), "child_points": link_points[child].tolist(),
            "first_joint_combined_error": combined,
            "rigid_error": _wrapped(kinematics.nominal[kinematics.actuated] - q_true, revolute).tolist(),
            "surface_distance": {k: [None if not math.isfinite(v) else float(v) for v in values]
                            for k, values in surface.items()},
            "base_re_deg": _rotation_deg(truth.transforms[g], fitted_registrations.transforms[i]),
            "base_te_m": float(np.linalg.norm(truth.transforms[g][:3, 3] - fitted_registrations.transforms[i][:3, 3])),
            "rigid_re_deg": None if rigid_pose is None else _rotation_deg(truth.transforms[g], rigid_pose),
            "rigid_te_m": None if rigid_pose is None else float(np.linalg.norm(truth.transforms[g][:3, 3]
                                                                               - rigid_pose[:3, 3])),
        })
    return out


def _base_joint(kinematics):
    """The actuated joint (index) that turns on the links no joint moves, when there is one."""
    from plugins.articulate.fk import moved_by

    moved = moved_by(kinematics)
    still = ~moved.any(axis=1)
    on_base = [a for a, j in enumerate(kinematics.actuated)
               if still[kinematics.joint_parent[j]] and kinematics.joint_types[j] != "prismatic"]
    return on_base[0] if len(on_base) == 1 else None


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    relative = a[:3, :3].T @ b[:3, :3]
    return float(np.rad2deg(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1))))


def summary(instances: list[dict], min_link_points: int) -> dict:
    """Pooled figures over instances: joint errors (deg) of observed joints, surface shares, base errors."""
    errors, rigid, combined = [], [], []
    per_joint: dict[str, list[float]] = {}
    for entry in instances:
        for k, (name, e, r, n) in enumerate(zip(entry["joints"], entry["error"], entry["rigid_error"],
                                                entry["child_points"])):
            if n >= min_link_points:
                errors.append(abs(math.degrees(e)))
                rigid.append(abs(math.degrees(r)))
                per_joint.setdefault(f"{entry['robot']}/{name}", []).append(abs(math.degrees(e)))
                # the first joint scored as its sum with the base's yaw where that is one degree of freedom
                first = entry.get("first_joint_combined_error")
                combined.append(abs(math.degrees(first)) if (k == 0 and first is not None) else abs(math.degrees(e)))

    def within(entry, key):
        values = [v for v in entry["surface_distance"].get(key, []) if v is not None]
        return bool(values) and max(values) <= SURFACE_M

    def stats(values):
        if not values:
            return {"n": 0, "median": None, "p90": None, "max": None}
        values = np.asarray(values)
        return {"n": len(values), "median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                "max": float(values.max())}

    count = len(instances)
    share = {key: (sum(within(e, key) for e in instances) / count if count else None)
             for key in ("fitted", "truth", "rigid")}
    return {
        "instances": count, "fitted": sum(e["fitted"] for e in instances),
        "joint_error_deg": stats(errors), "joint_error_rigid_deg": stats(rigid),
        "joint_error_combined_first_deg": stats(combined),
        "per_joint_deg": {k: stats(v) for k, v in sorted(per_joint.items())},
        "surface_within_1cm": share,
        "base_re_deg": stats([e["base_re_deg"] for e in instances]),
        "base_te_mm": stats([1000 * e["base_te_m"] for e in instances]),
        # the instances the filter returned (articulate's added candidates have no rigid pose)
        "rigid_re_deg": stats([e["rigid_re_deg"] for e in instances if e["rigid_re_deg"] is not None]),
        "rigid_te_mm": stats([1000 * e["rigid_te_m"] for e in instances if e["rigid_te_m"] is not None]),
    }


def run(overrides: list[str], max_scenes: int, min_link_points: int, min_surface_points: int,
        surface_percentile: float = 75.0) -> dict:
    """The figures over the first ``max_scenes`` scenes (0: all) of the benchmark ``overrides`` select."""
    from hydra import compose, initialize_config_dir

    from mrg_pipeline.artefacts import Articulations, GroundTruth, KinematicModel, Metrics, PointCloud
    from .benchmark import benchmark_config, metrics_subgraph, scene_config, synthetic_scenes
    from mrg_pipeline.cache import Cache
    from mrg_pipeline.cli import resolve_cache_dir
    from mrg_pipeline.config import conf_dir, register_schemas
    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.runner import run_pipeline
    from plugins.dataset.synthetic.format import read_index
    from plugins.evaluate.metrics import evaluate

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["+experiment=benchmark", "progress=false", *overrides])
    bench = benchmark_config(cfg.benchmark)
    cache = Cache(resolve_cache_dir(cfg.cache.dir), enabled=cfg.cache.enabled, refresh=cfg.cache.refresh)
    scenes, dataset = synthetic_scenes(bench, cache.directory, False)
    scenes = scenes[:max_scenes] if max_scenes > 0 else scenes
    root, split = Path(dataset["root"]), dataset["split"]
    records = {r["scene_id"]: r for r in read_index(root)["scenes"] if r["split"] == split}

    instances, seconds, given = [], 0.0, 0
    scene_metrics: dict[str, list] = {}
    for benchmark_scene in scenes:
        record = records[benchmark_scene.scene_id]
        entries, _ = metrics_subgraph(scene_config(cfg, bench.input_node, benchmark_scene))
        pipeline = build_pipeline(entries)
        source, source_port = pipeline.nodes["articulate"].wiring["registrations"]
        # every node read below, so a run whose nodes are all cache hits still loads them
        result = run_pipeline(pipeline, cache, requested=["evaluate", "articulate", "kinematics", "input", source],
                              progress=False)

        def port(node, kind):
            return next(v for v in result.outputs[node].values() if isinstance(v, kind))

        kinematics = port("kinematics", KinematicModel)
        articulations = port("articulate", Articulations)
        fitted = result.outputs["articulate"]["registrations"]
        rigid = result.outputs[source][source_port]
        record_seconds = result.records["articulate"].compute_seconds
        if record_seconds is not None:
            seconds += record_seconds
            given += len(articulations)
        truth = port("input", GroundTruth)
        metrics = port("evaluate", Metrics)
        # the filter's poses scored alike: what the articulated fit does to the base pose
        evaluate_node = pipeline.nodes["evaluate"]
        models = [result.outputs[src][prt] for src, prt in _sources(evaluate_node.wiring.get("model"))]
        rigid_metrics = evaluate(evaluate_node.config, registrations=[rigid], ground_truth=truth,
                                 **({"model": models} if models else {}))["metrics"]
        for key in ("all", record["tier"]):
            scene_metrics.setdefault(key, []).append((metrics, rigid_metrics))
        if not kinematics.articulated:
            continue
        scene = port("input", PointCloud)
        instances += scene_figures(kinematics, articulations, fitted, rigid, metrics, truth, scene,
                                   record, min_link_points, min_surface_points, surface_percentile)
    out = {"overrides": list(overrides), "scenes": [scene.scene_id for scene in scenes], "split": split,
           "root": str(root),
           "min_link_points": min_link_points, "min_surface_points": min_surface_points,
           "surface_percentile": surface_percentile,
           "articulate_seconds_per_instance": seconds / given if given else None,
           "overall": summary(instances, min_link_points),
           "tiers": {t: summary([e for e in instances if e["tier"] == t], min_link_points)
                     for t in dict.fromkeys(e["tier"] for e in instances)},
           "base_pose": {tier: _base_pose(pairs) for tier, pairs in scene_metrics.items()},
           "instances": instances}
    return out


def _sources(wired):
    if wired is None:
        return []
    return wired if isinstance(wired, list) else [wired]


def _base_pose(pairs) -> dict:
    """MF (paper thresholds and strict) of the articulated poses and of the filter's, over scenes."""
    from plugins.evaluate.metrics import aggregate

    keys = ("MF_o2o", "MR_o2o", "MP_o2o", "MF_o2o_strict", "median_re_deg", "median_te_m")
    fitted, rigid = aggregate([p[0] for p in pairs]), aggregate([p[1] for p in pairs])
    return {**{k: fitted[k] for k in keys}, **{f"filter_{k}": rigid[k] for k in keys}, "n_scenes": len(pairs)}


def markdown(result: dict) -> str:
    def num(value, digits=2):
        return "-" if value is None else f"{value:.{digits}f}"

    def pct(value):
        return "-" if value is None else f"{100 * value:.1f}"

    lines = [f"split {result['split']} (dataset {Path(result['root']).name} in the cache dir)",
             f"articulate: {num(result['articulate_seconds_per_instance'])} s per instance",
             "", "| tier | MF (filter) | MF strict (filter) | robots matched | fitted | joints (>= "
             f"{result['min_link_points']} pts) | joint err median deg | p90 | max |"
             " first joint as base yaw + joint: median / p90 | rigid (nominal q) median / p90 |"
             " surface <= 1 cm: fitted / truth / rigid % | base RE / TE median: filter -> articulate |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for tier, row in {**result["tiers"], "all": result["overall"]}.items():
        pose = result["base_pose"].get(tier, {})
        joint, rigid, share = row["joint_error_deg"], row["joint_error_rigid_deg"], row["surface_within_1cm"]
        combined = row["joint_error_combined_first_deg"]
        lines.append(
            f"| {tier} | {pct(pose.get('MF_o2o'))} ({pct(pose.get('filter_MF_o2o'))}) | "
            f"{pct(pose.get('MF_o2o_strict'))} ({pct(pose.get('filter_MF_o2o_strict'))}) | {row['instances']} | "
            f"{row['fitted']} | {joint['n']} | {num(joint['median'])} | {num(joint['p90'])} | {num(joint['max'])} | "
            f"{num(combined['median'])} / {num(combined['p90'])} | "
            f"{num(rigid['median'])} / {num(rigid['p90'])} | {pct(share['fitted'])} / {pct(share['truth'])} / "
            f"{pct(share['rigid'])} | {num(row['rigid_re_deg']['median'])} deg {num(row['rigid_te_mm']['median'], 1)}"
            f" mm -> {num(row['base_re_deg']['median'])} deg {num(row['base_te_mm']['median'], 1)} mm |")
    lines += ["", "| joint | n | median deg | p90 | max |", "|---|---|---|---|---|"]
    for name, stats in result["overall"]["per_joint_deg"].items():
        lines.append(f"| {name} | {stats['n']} | {num(stats['median'])} | {num(stats['p90'])} | {num(stats['max'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("overrides", nargs="*", help="the benchmark's overrides, e.g. +dataset@benchmark.dataset="
                        "posed_medium benchmark.dataset.n_scenes=6")
    parser.add_argument("--max-scenes", type=int, default=0, help="the split's first N scenes (0: all)")
    parser.add_argument("--out", type=Path, default=Path("articulation.json"))
    parser.add_argument("--min-link-points", type=int, default=200)
    parser.add_argument("--min-surface-points", type=int, default=50)
    parser.add_argument("--surface-percentile", type=float, default=75.0)
    args = parser.parse_args(argv)
    from mrg_pipeline.registry import load_plugins

    load_plugins()
    result = run(args.overrides, args.max_scenes, args.min_link_points, args.min_surface_points,
                 args.surface_percentile)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(markdown(result))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
