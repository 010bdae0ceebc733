"""The ``consac`` stage: CONSAC (Kluger et al., CVPR 2020), multi-instance RANSAC with a learned conditional sampler.

1. the sampling network (``consac_net.SamplerNet``, checkpoint ``checkpoints/consac_ur10.pt``,
   trained self-supervised by ``python -m plugins.estimators.train_consac``) gives every
   correspondence a sampling weight conditioned on the state (its soft inlier score under the
   instances found so far);
2. ``outer`` runs of ``max_instances`` steps (``consac_net.rollout``): per step ``hypotheses``
   minimal samples with anchors drawn by the weights, the one that maximises the joint soft
   inlier count wins, the state is updated and the network re-weights;
3. the run with the largest joint inlier count is kept; its instances are taken in order while
   each adds at least ``min_gain`` (soft) inliers, each re-fitted on its inliers (hard threshold)
   and kept with >= ``min_inliers``; duplicates (ADD < duplicate_factor x diameter) merged.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mrg_pipeline.artefacts import Correspondences, InstanceHypotheses, PointCloud
from mrg_pipeline.registry import non_key, stage

from . import multi_common as common
from . import sampling

NAME = "consac"
DEFAULT_CHECKPOINT = str(Path(__file__).resolve().parent / "checkpoints" / "consac_ur10.pt")



@dataclass
class ConsacConfig:
    # The sampling network (train_consac's output). The key holds the file's content, not its path.
    checkpoint: str = non_key(DEFAULT_CHECKPOINT)
    resolution: float = 0.0            # metres; 0 = the scene's median NN spacing
    inlier_factor: float = 2.0         # inlier distance tau = inlier_factor x resolution
    compat_factor: float = 1.5         # compatibility width (the degree feature, the partners' check)
    near_factor: float = 2.0
    sample_radius_factor: float = 0.5  # partners within this x model diameter of the anchor
    edge_tolerance_factor: float = 1.0
    min_edge_factor: float = 0.08
    # Outer runs (P), steps per run (M, the most instances) and minimal samples per step (S).
    outer: int = 2
    max_instances: int = 16
    hypotheses: int = 400
    # An instance is kept while it adds at least this many (soft) inliers to the joint count.
    min_gain: float = 6.0
    min_inliers: int = 6
    refine_iterations: int = 10
    duplicate_factor: float = 0.05
    # At most this many correspondences (the best matching scores) are weighted.
    max_correspondences: int = 4000
    seed: int = 0
    workers: int = non_key(2)


def _check(config: ConsacConfig) -> None:
    for name in ("inlier_factor", "compat_factor", "sample_radius_factor", "edge_tolerance_factor"):
        common.require(NAME, getattr(config, name) > 0, f"{name} must be > 0, got {getattr(config, name)}")
    common.require(NAME, config.outer >= 1 and config.max_instances >= 1 and config.hypotheses >= 1,
                   f"outer, max_instances and hypotheses must be >= 1, got {config.outer}, "
                   f"{config.max_instances}, {config.hypotheses}")
    common.require(NAME, config.min_inliers >= 3, f"min_inliers must be >= 3 (a rigid motion needs 3), "
                                                  f"got {config.min_inliers}")


def load_net(path: str):
    from . import checkpoint_io
    from .consac_net import load_checkpoint

    return checkpoint_io.cached(NAME, path, lambda file: load_checkpoint(file, f"{NAME}.checkpoint")[0])


def scene_for(problem: common.Problem, config: ConsacConfig):
    from .consac_net import scene_of

    return scene_of(problem.model_corr, problem.scene_corr, problem.weights, problem.resolution, problem.diameter,
                    config.inlier_factor, config.compat_factor, config.near_factor, config.sample_radius_factor,
                    config.edge_tolerance_factor, config.min_edge_factor)


@stage(
    NAME,
    version="1",
    inputs={"correspondences": Correspondences, "model": PointCloud, "scene": PointCloud},
    outputs={"hypotheses": InstanceHypotheses},
    config=ConsacConfig,
    source_files=("checkpoint",),
)
def consac(config: ConsacConfig, correspondences: Correspondences, model: PointCloud, scene: PointCloud) -> dict:
    """Instance hypotheses by CONSAC: sequential minimal-sample search with learned, state-conditioned weights.

    Returns the kept instances of the best outer run as world-frame motions, scores = geometric
    overlap of the placed model with the scan (in [0, 1]), inlier_counts = correspondences within tau.
    """
    _check(config)
    net = load_net(config.checkpoint)
    problem = common.prepare(NAME, correspondences, model, scene, config.resolution, config.inlier_factor,
                             config.max_correspondences)
    if len(problem) < config.min_inliers:
        return common.emit(np.zeros((0, 4, 4)), np.zeros(0), problem)
    import torch

    from .consac_net import rollout

    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    result = rollout(net, scene_for(problem, config), rng, config.outer, config.max_instances, config.hypotheses)
    best = int(np.argmax(result.coverage[:, -1].sum(axis=1)))
    gains = result.gains[best]
    taken = int(np.argmax(gains < config.min_gain)) if (gains < config.min_gain).any() else len(gains)
    transforms, counts = [], []
    for transform in result.transforms[best, :taken]:
        refined, inliers = sampling.refine_on_inliers(transform, problem.model_corr, problem.scene_corr, problem.threshold,
                                                      config.refine_iterations)
        if inliers.sum() >= config.min_inliers:
            transforms.append(refined)
            counts.append(int(inliers.sum()))
    transforms_array = np.array(transforms).reshape(-1, 4, 4)
    counts_array = np.array(counts, np.int64)
    keep = common.suppress_duplicates(transforms_array, counts_array, problem, config.duplicate_factor)
    return common.emit(transforms_array[keep], counts_array[keep], problem, config.workers)
