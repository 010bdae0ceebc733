"""Why robots are missed and what false fits sit on, instance by instance, on a benchmark split.

For every ground-truth robot: its arm, family, mount, the scene's joint spread, its visible share
and visible points at 1 cm, whether any estimator hypothesis was within twice the paper's
thresholds (30 deg / 0.4 m: "proposed"; the filter's refinement brings those in), whether the
scored output (what evaluate reads) hit it ("found"), and a hit's pose error (RE, TE, and its
height error in the robot's base frame; "strict" at 2 deg / 2 cm). For every false
positive: its overlap, score and what the scan points under the placed model are (a distractor
robot, background, or a target robot at the wrong pose). Prints grouped recall tables and writes
one TSV row per instance and per false positive.

    PYTHONPATH=. .venv/bin/python scripts/failure_breakdown.py out_prefix +dataset@benchmark.dataset=generality_train \
        benchmark.split=val benchmark.dataset.n_scenes=300

Extra arguments are Hydra overrides of ``+experiment=benchmark``; upstream stages come from the
cache like any benchmark run (run the benchmark first, or this computes them).
"""

from __future__ import annotations

import collections
import sys

import numpy as np

from mrg_pipeline.artefacts import GroundTruth
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.geometry import rotation_error_deg, transform_points
from mrg_pipeline.runner import run_pipeline
from plugins.benchmark.benchmark import metrics_subgraph, scene_config, visible_points
from plugins.benchmark.split import open_split
from plugins.dataset.synthetic.format import read_index, read_scene_file
from plugins.evaluate.metrics import (VISIBILITY_EDGES, VISIBLE_POINTS_EDGES, EvaluateConfig, bucket_index,
                                      bucket_labels, pose_error_matrices)
from plugins.lib import meshes

UNDER_DISTANCE_M = 0.02  # a placed model sample "sits on" the scan points within this distance
PROPOSED_FACTOR = 2.0  # "proposed": a hypothesis within this many times the paper's thresholds


def main(prefix: str, overrides: list[str]) -> None:
    from scipy.spatial import cKDTree

    split = open_split(overrides)
    cfg, bench, cache, scenes = split.cfg, split.bench, split.cache, split.scenes
    thresholds = EvaluateConfig()
    records = {r["scene_id"]: r for r in read_index(split.info["root"])["scenes"]}
    rows, false_rows = [], []
    for scene in scenes:
        record = records[scene.scene_id]
        entries, targets = metrics_subgraph(scene_config(cfg, bench.input_node, scene))
        scored_node, _, scored_port = str(entries[targets[-1]]["inputs"]["registrations"]).partition(".")
        outputs = run_pipeline(build_pipeline(entries), cache,
                               requested=[targets[-1], "filter", "estimator", scored_node], progress=False).outputs
        truth = read_scene_file(scene.fields["scene_file"], ("ground_truth",))["ground_truth"]
        artefacts = read_scene_file(scene.fields["scene_file"], ("scene", "model"))
        cloud, model = artefacts["scene"], artefacts["model"]
        points = cloud.world_points()
        labels = np.asarray(cloud.labels)
        visible = visible_points(points, labels, len(truth))
        hypotheses = outputs["estimator"]["hypotheses"].transforms
        metrics = outputs[targets[-1]]["metrics"]
        registrations = outputs[scored_node][scored_port]  # what evaluate scored (articulate adds instances)
        metrics_transforms = registrations.transforms
        found = np.zeros(len(truth), bool)
        matched = metrics.matched_ground_truth
        found[matched[matched >= 0]] = True
        re, te = pose_error_matrices(hypotheses, truth.transforms)
        # Hypotheses within twice the paper's thresholds: the filter's refinement brings those in.
        close = (re <= PROPOSED_FACTOR * thresholds.rotation_threshold_deg) & (
            te <= PROPOSED_FACTOR * thresholds.translation_threshold_m)
        hit_re, hit_te, hit_z = np.full(len(truth), np.nan), np.full(len(truth), np.nan), np.full(len(truth), np.nan)
        for i in np.flatnonzero(matched >= 0):
            j = int(matched[i])
            predicted, true = metrics_transforms[i], truth.transforms[j]
            hit_re[j] = float(rotation_error_deg(predicted[:3, :3], true[:3, :3]))
            hit_te[j] = float(np.linalg.norm(predicted[:3, 3] - true[:3, 3]))
            hit_z[j] = float((true[:3, :3].T @ (predicted[:3, 3] - true[:3, 3]))[2])
        mounts = record.get("mounts", ["?"] * len(truth))
        for j in range(len(truth)):
            ranks = np.flatnonzero(close[:, j])
            rows.append(dict(scene=scene.scene_id, tier=scene.tier, robot=record["robot"],
                             family=record.get("family", record["robot"]), mount=mounts[j],
                             spread=record.get("joint_spread_rad", 0.0), visible=float(truth.visible_fraction[j]),
                             visible_points=int(visible[j]), spacing=record.get("point_spacing_m"),
                             proposed=bool(len(ranks)), first_rank=int(ranks[0]) if len(ranks) else -1,
                             found=bool(found[j]), re_deg=hit_re[j], te_mm=1000 * hit_te[j],
                             z_mm=1000 * hit_z[j],
                             strict=bool(found[j] and hit_re[j] <= 2.0 and hit_te[j] <= 0.02)))
        if (matched < 0).any():
            tree = cKDTree(points)
            samples = meshes.sample_mesh_surface(model.vertices, model.faces, 4000, np.random.default_rng(0))
            rre, rte = pose_error_matrices(registrations.transforms, truth.transforms)
            for i in np.flatnonzero(matched < 0):
                placed = transform_points(registrations.transforms[i], samples)
                distance, index = tree.query(placed, distance_upper_bound=UNDER_DISTANCE_M)
                under = labels[index[np.isfinite(distance)]]
                nearest = int(np.argmin(rte[i])) if len(truth) else -1
                false_rows.append(dict(
                    scene=scene.scene_id, tier=scene.tier, robot=record["robot"],
                    overlap=float(registrations.overlap[i]), score=float(registrations.scores[i]),
                    on_distractor=float(np.mean(under == -2)) if len(under) else 0.0,
                    on_background=float(np.mean(under == -1)) if len(under) else 0.0,
                    on_target=float(np.mean(under >= 0)) if len(under) else 0.0,
                    samples_on_scan=float(np.isfinite(distance).mean()),
                    nearest_re=float(rre[i, nearest]) if nearest >= 0 else np.nan,
                    nearest_te=float(rte[i, nearest]) if nearest >= 0 else np.nan))
        print(f"{scene.scene_id}: {int(found.sum())}/{len(truth)} found, {int(close.any(0).sum())} proposed, "
              f"{int((matched < 0).sum())} false", flush=True)
    _write(prefix + "_instances.tsv", rows)
    _write(prefix + "_false.tsv", false_rows)
    _summary(rows, false_rows)


def _write(path: str, rows: list[dict]) -> None:
    if not rows:
        open(path, "w").close()
        return
    keys = list(rows[0])
    with open(path, "w") as out:
        out.write("\t".join(keys) + "\n")
        for row in rows:
            out.write("\t".join(f"{row[k]:.4g}" if isinstance(row[k], float) else str(row[k]) for k in keys) + "\n")


def _summary(rows: list[dict], false_rows: list[dict]) -> None:
    def table(name, key):
        groups = collections.defaultdict(list)
        for row in rows:
            groups[key(row)].append(row)
        print(f"\n| {name} | robots | proposed % | found % | found of proposed % |\n|---|---|---|---|---|")
        for value in sorted(groups, key=str):
            group = groups[value]
            proposed = sum(r["proposed"] for r in group)
            found = sum(r["found"] for r in group)
            print(f"| {value} | {len(group)} | {100 * proposed / len(group):.0f} | {100 * found / len(group):.0f} | "
                  f"{100 * found / max(proposed, 1):.0f} |")

    visible_names = bucket_labels(VISIBILITY_EDGES)
    points_names = bucket_labels(VISIBLE_POINTS_EDGES, scale=1.0)
    table("family", lambda r: r["family"])
    table("robot", lambda r: r["robot"])
    table("mount", lambda r: r["mount"])
    table("joint spread", lambda r: r["spread"])
    table("tier", lambda r: r["tier"])
    table("visible points", lambda r: points_names[int(bucket_index(r["visible_points"], VISIBLE_POINTS_EDGES))])
    hits = [r for r in rows if r["found"]]
    if hits:
        print("\n| joint spread | hits | strict % | RE median deg | TE median mm | TE p90 mm | mean z mm |\n|---|---|---|---|---|---|---|")
        for value in sorted({r["spread"] for r in hits}):
            group = [r for r in hits if r["spread"] == value]
            te = np.array([r["te_mm"] for r in group])
            print(f"| {value} | {len(group)} | {100 * np.mean([r['strict'] for r in group]):.0f} | "
                  f"{np.median([r['re_deg'] for r in group]):.2f} | {np.median(te):.1f} | {np.percentile(te, 90):.1f} | "
                  f"{np.mean([r['z_mm'] for r in group]):+.1f} |")
    table("visible %", lambda r: visible_names[int(bucket_index(r["visible"], VISIBILITY_EDGES))])
    print(f"\nfalse positives: {len(false_rows)}")
    if false_rows:
        groups = collections.Counter(r["robot"] for r in false_rows)
        print("by scene robot:", dict(groups))
        kind = collections.Counter("distractor" if r["on_distractor"] > 0.3 else
                                   "target" if r["on_target"] > 0.3 else "background" for r in false_rows)
        print("sitting mostly on:", dict(kind))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
