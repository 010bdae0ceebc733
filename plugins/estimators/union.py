"""The ``union_hypotheses`` stage: several estimators' hypotheses as one set for filter_optimize.

Estimators fail in different places: FPFH correspondences starve a robot in clutter of correct
matches, while point pair voting on the clouds still finds it, and the other way round on
smooth, symmetric parts. filter_optimize ranks, deduplicates, refines and verifies whatever it
is given, so the union of their hypotheses recovers what either finds (at the cost of running
both). Each source is a fan-in input: ``inputs.hypotheses: [estimator.hypotheses, ppf.hypotheses]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrg_pipeline.artefacts import InstanceHypotheses
from mrg_pipeline.registry import stage

NAME = "union_hypotheses"


@dataclass
class UnionHypothesesConfig:
    # At most this many hypotheses from each source, best score first (0: all); scores are not
    # comparable across estimators, so each source is capped on its own.
    max_per_source: int = 0


@stage(
    NAME,
    version="1",
    inputs={"hypotheses": InstanceHypotheses},
    outputs={"hypotheses": InstanceHypotheses},
    config=UnionHypothesesConfig,
    fan_in=("hypotheses",),
)
def union_hypotheses(config: UnionHypothesesConfig, hypotheses: list[InstanceHypotheses]) -> dict:
    """Concatenate H_1 + ... + H_S hypotheses (world frame), each source's in its own order."""
    if config.max_per_source < 0:
        raise ValueError(f"{NAME}: max_per_source must be >= 0, got {config.max_per_source}")
    sources = list(hypotheses) if isinstance(hypotheses, (list, tuple)) else [hypotheses]
    kept = []
    for source in sources:
        order = np.argsort(-source.scores, kind="stable")
        if config.max_per_source > 0:
            order = order[: config.max_per_source]
        else:
            order = np.arange(len(source))
        kept.append((source.transforms[order], source.scores[order], source.inlier_counts[order]))
    return {"hypotheses": InstanceHypotheses(
        np.concatenate([t for t, _, _ in kept]).reshape(-1, 4, 4) if kept else np.zeros((0, 4, 4)),
        np.concatenate([s for _, s, _ in kept]) if kept else np.zeros(0),
        np.concatenate([c for _, _, c in kept]) if kept else np.zeros(0, np.int64),
    )}
