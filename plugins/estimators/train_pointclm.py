"""Train PointCLM's contrastive correspondence embedding (``pointclm_net``) on the benchmark's synthetic cells.

    .venv/bin/python -m plugins.estimators.train_pointclm --train-scenes 24 --val-scenes 10 \\
        --steps 600 --out plugins/estimators/checkpoints/pointclm_ur10.pt

Data: ``train_data.load_problems`` (the FPFH correspondences of the benchmark's UR10 train split,
labelled by ground-truth instance; val split for the checkpoint choice, never test). A step is
one scene: a random ``--subset`` of its ``--max-correspondences`` best-scored correspondences (the
stage keeps the best-scored ones; the random subset is the augmentation and bounds the (C, C)
attention), the network's embedding, the hardest-triplet loss over its instances
(``pointclm_net.hardest_triplet_loss``). Adam (lr 1e-3) with a cosine schedule by default, since
a CPU budget allows few steps; ``--optimizer sgd --lr 1e-2`` is the published SGD (momentum 0.9,
weight decay 1e-6); the checkpoint with the lowest loss on the val scenes
(all their kept correspondences) is kept.
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np

from . import multi_common as common
from .pointclm import DEFAULT_CHECKPOINT
from .train_data import TrainingProblem, add_trainer_arguments, split_problems

log = logging.getLogger(__name__)


def prepared(problem: TrainingProblem, max_correspondences: int, compat_factor: float, near_factor: float):
    """(positions (C, 6), compatibility (C, C), labels (C,)) of one problem, the top-score rows kept."""
    from .pointclm_net import normalised_positions

    rows = np.sort(np.argsort(-problem.score, kind="stable")[:max_correspondences])
    model_corr, scene_corr = problem.model_corr[rows].astype(np.float64), problem.scene_corr[rows].astype(np.float64)
    sigma = compat_factor * problem.resolution
    compat = common.compatibility(model_corr, scene_corr, sigma, problem.diameter + sigma, near_factor * problem.resolution)
    return normalised_positions(model_corr, scene_corr, problem.diameter), compat, problem.labels[rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--layers", type=int, default=4)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--optimizer", choices=("adam", "sgd"), default="adam",
                        help="sgd: the published SGD (lr 1e-2, momentum 0.9); adam trains in fewer steps")
    parser.add_argument("--margin-positive", type=float, default=0.1)
    parser.add_argument("--margin-negative", type=float, default=1.4)
    parser.add_argument("--subset", type=int, default=1000)
    parser.add_argument("--compat-factor", type=float, default=1.5)
    parser.add_argument("--near-factor", type=float, default=2.0)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--keep", choices=("best", "last"), default="best",
                        help="best: the checkpoint with the lowest val loss; last: the final step's")
    add_trainer_arguments(parser, DEFAULT_CHECKPOINT)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    import torch

    from .pointclm_net import EmbeddingConfig, EmbeddingNet, hardest_triplet_loss, save_checkpoint

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    def train_set() -> list:
        problems = split_problems("train", args.train_scenes, args.data_dir)
        items = [prepared(p, args.max_correspondences, args.compat_factor, args.near_factor) for p in problems]
        return [item for item in items if (np.bincount(item[2][item[2] >= 0]) >= 10).any()]

    train = train_set()
    val = [prepared(p, args.max_correspondences, args.compat_factor, args.near_factor)
           for p in split_problems("val", args.val_scenes, args.data_dir)]
    log.info("%d train scenes with an instance of >= 10 inliers, %d val scenes", len(train), len(val))
    net = EmbeddingNet(EmbeddingConfig(channels=args.channels, layers=args.layers))
    if args.optimizer == "sgd":
        optimizer = torch.optim.SGD(net.parameters(), lr=args.lr, momentum=0.9, weight_decay=1e-6)
    else:
        optimizer = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=1e-6)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * step / max(args.steps, 1))))

    def loss_of(positions, compat, labels):
        embedding = net(torch.from_numpy(positions)[None], torch.from_numpy(compat)[None])[0]
        return hardest_triplet_loss(embedding, torch.from_numpy(labels), args.margin_positive, args.margin_negative)

    def validate() -> float:
        net.eval()
        with torch.no_grad():
            value = float(np.mean([float(loss_of(*item)) for item in val]))
        net.train()
        return value

    best, best_step, kept, losses, tick = math.inf, -1, math.inf, [], time.perf_counter()
    for step in range(args.steps + 1):
        if step % args.eval_every == 0 or step == args.steps:
            score = validate()
            log.info("step %d: train loss %.4f, val loss %.4f (%.0f s)", step,
                     float(np.mean(losses)) if losses else float("nan"), score, time.perf_counter() - tick)
            losses = []
            if score < best or (args.keep == "last" and step == args.steps):
                best, best_step, kept = min(score, best), step, score
                save_checkpoint(args.out, net, {"val_loss": score, "step": step, "args": vars(args)})
        if step == args.steps:
            break
        positions, compat, labels = train[rng.integers(len(train))]
        rows = np.sort(rng.permutation(len(labels))[: args.subset])
        loss = loss_of(positions[rows], np.ascontiguousarray(compat[np.ix_(rows, rows)]), labels[rows])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
        losses.append(float(loss.detach()))
    log.info("kept step %d (val loss %.4f) in %s", best_step, kept, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
