"""How a network's neighbour mask holds up when a scan holds little but the robots.

    python scripts/mask_context.py plugins/mrg/checkpoints/mrg_default.pt [other.pt ...] [--seed 5]

A demo cell (three UR5 targets, a distractor robot, the usual clutter) is sampled from its meshes
all around (scanner mode "surface"), then matched three ways: whole; cut to the robots and the
floor; cut to the robots alone. For each checkpoint and cut it prints the
superpoints, the share of the target robots' k-NN mask entries the network predicts "same
instance" (ground truth: nearly all), the mask's precision and recall, the hypotheses, and how many
GT robots have a hypothesis within 15 deg / 0.2 m. A network whose features depend on the rest of
the scan (backbone norms with batch statistics) loses its mask on the cut scans.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def mask_figures(checkpoint: str, points: np.ndarray, labels: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                 poses: np.ndarray) -> dict:
    import torch

    from mrg_pipeline.artefacts import PointCloud, TriangleMesh
    from mrg_pipeline.geometry import world_to_local
    from plugins.mrg.data import cloud_inputs, pair_batch
    from plugins.mrg.matching import MRGMatchingConfig
    from plugins.mrg.checkpoint_io import load_model
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess

    clouds = preprocess(PreprocessConfig(), PointCloud(points.astype(np.float32), labels=labels.astype(np.int32)),
                        TriangleMesh(vertices, faces.astype(np.int32)))
    scene, model_cloud = clouds["scene_coarse"], clouds["model_coarse"]
    network, trained = load_model(checkpoint)
    cfg = dataclasses.replace(trained, num_correspondences=MRGMatchingConfig().num_correspondences)
    scene_inputs = cloud_inputs(scene.points, cfg, scene.labels, 2)
    model_inputs = cloud_inputs(model_cloud.points, cfg, None, 2)
    with torch.inference_mode():
        out = network(pair_batch(model_inputs, scene_inputs), cfg)
    truth = torch.as_tensor(scene_inputs[1]["gt_mask"]).bool()
    predicted = out["mask"].bool()
    on_target = torch.as_tensor(scene_inputs[1]["coarse_labels"]) >= 0
    local = world_to_local(poses, model_cloud.origin, scene.origin)
    estimates = out["transforms"].double().numpy()
    offsets = np.linalg.norm(estimates[:, None, :3, 3] - local[None, :, :3, 3], axis=-1)
    trace = np.einsum("hij,gij->hg", estimates[:, :3, :3], local[:, :3, :3])
    angles = np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))
    hits = int((torch.as_tensor(truth & predicted).sum()))
    return {"superpoints": len(scene_inputs[1]["coarse_points"]), "positive": float(predicted[on_target].float().mean()),
            "truth_positive": float(truth[on_target].float().mean()),
            "precision": hits / max(int(predicted.sum()), 1), "recall": hits / max(int(truth.sum()), 1),
            "hypotheses": len(estimates), "found": int(((offsets < 0.2) & (angles < 15)).any(0).sum()),
            "robots": len(poses)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+", help="model.pt files written by plugins.mrg.train")
    parser.add_argument("--seed", type=int, default=5, help="demo cell seed")
    args = parser.parse_args(argv)
    for path in args.checkpoints:
        if not Path(path).is_file():
            parser.error(f"checkpoint '{path}' is not a file")

    from plugins.synth.demo import DemoConfig, make_demo_scene
    from plugins.synth.scanner import ScannerConfig

    cell = make_demo_scene(DemoConfig(robot="ur5", n_instances=3, seed=args.seed, scanner=ScannerConfig(
        mode="surface", surface_density_per_m2=10000.0, visibility_samples=2000)))
    points, labels = cell.scene_points, cell.scene_labels
    floor = (labels == -1) & (points[:, 2] < 0.005)
    cuts = {"whole cell": np.ones(len(points), bool), "robots and floor": (labels != -1) | floor,
            "robots alone": labels != -1}
    print("| checkpoint | scan | superpoints | mask + on targets (truth) | mask P / R | hypotheses | robots found |")
    print("|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        for name, keep in cuts.items():
            f = mask_figures(path, points[keep], labels[keep], cell.model_vertices, cell.model_faces, cell.gt_poses)
            print(f"| {Path(path).name} | {name} | {f['superpoints']} | {100 * f['positive']:.1f} % "
                  f"({100 * f['truth_positive']:.1f} %) | {f['precision']:.2f} / {f['recall']:.2f} | {f['hypotheses']} | "
                  f"{f['found']} / {f['robots']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
