"""Train CONSAC's conditional sampler (``consac_net``) self-supervised on the benchmark's synthetic cells.

    .venv/bin/python -m plugins.estimators.train_consac --train-scenes 24 --val-scenes 10 \\
        --steps 300 --out plugins/estimators/checkpoints/consac_ur10.pt

No labels are used (CONSAC's training is self-supervised): the reward of a rollout is its joint
soft inlier count. Data: ``train_data.load_problems`` (the FPFH correspondences of the benchmark's
UR10 train split; the val split picks the checkpoint, never test). A training step, as published:

* one scene (its ``--max-correspondences`` best-scored correspondences), ``--samples`` (K)
  independent rollouts of ``--instances`` (M) steps with ``--hypotheses`` (S) minimal samples
  each (``consac_net.rollout``);
* the loss of rollout k: l_k = -(sum over steps of its joint inlier count) / (C M); baseline: the
  mean over the K rollouts; REINFORCE: the gradient of l_k - baseline (clamped to
  +-``--loss-clamp``) times the log-probability of every anchor the rollout drew;
* the inlier-masking regulariser (kappa = ``--max-prob-loss``): sampling weights, divided by their
  maximum, above 1 - state (correspondences the found instances explain) are penalised.

Adam (eps 1e-4, weight decay 1e-4) with a cosine schedule. Every ``--eval-every`` steps the
rollout of the stage's settings runs on the val scenes; the checkpoint with the largest mean
joint soft inlier count (per scene, after ``--instances`` steps) is kept.
"""

from __future__ import annotations

import argparse
import logging
import math
import time

import numpy as np

from .consac import DEFAULT_CHECKPOINT
from .train_data import TrainingProblem, add_trainer_arguments, split_problems

log = logging.getLogger(__name__)


def scene_from(problem: TrainingProblem, max_correspondences: int, rng: np.random.Generator | None = None,
               subset: int = 0):
    from .consac_net import scene_of

    rows = np.sort(np.argsort(-problem.score, kind="stable")[:max_correspondences])
    if rng is not None and 0 < subset < len(rows):
        rows = np.sort(rng.choice(rows, subset, replace=False))
    return scene_of(problem.model_corr[rows].astype(np.float64), problem.scene_corr[rows].astype(np.float64),
                    problem.score[rows].astype(np.float64), problem.resolution, problem.diameter)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--channels", type=int, default=32)
    parser.add_argument("--blocks", type=int, default=3)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--samples", type=int, default=4, help="K rollouts per scene")
    parser.add_argument("--instances", type=int, default=6, help="M steps per rollout")
    parser.add_argument("--hypotheses", type=int, default=48, help="S minimal samples per step")
    parser.add_argument("--loss-clamp", type=float, default=0.3)
    parser.add_argument("--max-prob-loss", type=float, default=0.01)
    parser.add_argument("--subset", type=int, default=1000, help="random correspondences per training scene")
    parser.add_argument("--val-hypotheses", type=int, default=400)
    parser.add_argument("--eval-every", type=int, default=50)
    add_trainer_arguments(parser, DEFAULT_CHECKPOINT)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    import torch

    from .consac_net import SamplerConfig, SamplerNet, rollout, save_checkpoint

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    def train_set() -> list:
        return split_problems("train", args.train_scenes, args.data_dir)

    train = train_set()
    val = [scene_from(p, args.max_correspondences)
           for p in split_problems("val", args.val_scenes, args.data_dir)]
    log.info("%d train scenes, %d val scenes", len(train), len(val))
    net = SamplerNet(SamplerConfig(channels=args.channels, blocks=args.blocks)).eval()
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr, eps=1e-4, weight_decay=1e-4)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * step / max(args.steps, 1))))

    def validate() -> float:
        val_rng = np.random.default_rng(12345)
        joint = [float(rollout(net, scene, val_rng, 1, args.instances, args.val_hypotheses).coverage[0, -1].sum())
                 for scene in val]
        return float(np.mean(joint))

    best, best_step, rewards, tick = -math.inf, -1, [], time.perf_counter()
    for step in range(args.steps + 1):
        if step % args.eval_every == 0 or step == args.steps:
            score = validate()
            log.info("step %d: train joint inliers %.1f, val joint inliers %.1f (%.0f s)", step,
                     float(np.mean(rewards)) if rewards else float("nan"), score, time.perf_counter() - tick)
            rewards = []
            if score > best:
                best, best_step = score, step
                save_checkpoint(args.out, net, {"val_joint_inliers": best, "step": step, "args": vars(args)})
        if step == args.steps:
            break
        scene = scene_from(train[rng.integers(len(train))], args.max_correspondences, rng, args.subset)
        count = len(scene.model_corr)
        # Eval mode throughout: the gradient must be that of the weights the rollout sampled with (batch
        # norm's fixed statistics; the instance normalisation normalises each scene).
        result = rollout(net, scene, rng, args.samples, args.instances, args.hypotheses)
        joint = result.coverage.sum(axis=2)                          # (K, M)
        losses = -joint.sum(axis=1) / (count * args.instances)       # (K,)
        advantage = np.clip(losses - losses.mean(), -args.loss_clamp, args.loss_clamp)
        rewards.append(float(joint[:, -1].mean()))
        data = np.concatenate([np.broadcast_to(scene.features, (args.samples, args.instances) + scene.features.shape),
                               result.states[..., None]], axis=3).reshape(-1, count, scene.features.shape[1] + 1)
        log_probs = net(torch.from_numpy(np.ascontiguousarray(data, np.float32)))   # (K M, C)
        weight = torch.from_numpy((result.anchors * advantage[:, None, None]).reshape(-1, count).astype(np.float32))
        surrogate = (log_probs * weight).sum()
        probs = log_probs.exp()
        probs = probs / probs.max(dim=1, keepdim=True).values.clamp(min=1e-8)
        unexplained = torch.from_numpy((1.0 - result.states).reshape(-1, count))
        masking = torch.clamp(probs - unexplained, min=0).sum()
        optimizer.zero_grad()
        (surrogate + args.max_prob_loss * masking).backward()
        optimizer.step()
        scheduler.step()
    log.info("kept step %d (val joint inliers %.1f) in %s", best_step, best, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
