"""Stage ``evaluate``: registrations against ground truth, as in the paper's Section 4.1.

Pose errors (world frame): ``RE = arccos((tr(R_gt^T R) - 1) / 2)`` in degrees and
``TE = ||t - t_gt||`` in metres. A prediction *hits* a ground-truth instance when
``RE <= rotation threshold`` and ``TE <= translation threshold`` (inclusive).

Two ways of counting successes, each at two threshold pairs (the paper's Welding-Station
15 deg / 0.2 m, and a strict industrial 2 deg / 0.02 m, suffix ``_strict``):

``pointclm``
    As PointCLM's evaluation code (``cal_precision_and_recall``), which the paper follows:
    a prediction is successful if it hits *any* ground-truth instance, and a ground-truth
    instance is recalled if *any* prediction hits it. Duplicates of one robot all count as
    successes, so precision does not punish them. ``precision = successes / n_pred``,
    ``recall = recalled / n_gt`` (recall counts ground-truth instances, not predictions,
    so it never exceeds 1 however many duplicates there are).
``o2o``
    One-to-one: every ground-truth instance is matched to at most one prediction, by an
    optimal assignment that maximises the number of hits and, among those, minimises the
    summed TE. Unmatched predictions (duplicates included) are false positives.
    ``precision = successes / n_pred``, ``recall = successes / n_gt``.

Conventions for empty sets. A scene whose ground truth is known but holds no instance (a
scan of distractors only) has no recall: ``recall`` is NaN (``null`` in ``metrics.json``)
when ``n_gt == 0``, and so is F1, as PointCLM's and MIRETR's evaluation code give 0/0 there.
Such a scene counts in precision only, so it cannot earn recall it was never asked for, and
``aggregate`` leaves it out of the recall mean. Precision is 1.0 when ``n_pred == 0`` and
``n_gt == 0`` (nothing claimed, nothing wrong), 0.0 when ``n_pred == 0 < n_gt`` (PointCLM's
0/0 there would drop a scene whose robots were all missed from the precision mean). F1 is
``2 P R / (P + R)``, 0.0 when ``P + R == 0``.

Scalars per scene: ``n_gt``, ``n_pred``, and for each ``<mode>`` in ``o2o``, ``pointclm``,
``o2o_strict``, ``pointclm_strict``: ``recall_<mode>``, ``precision_<mode>``, ``f1_<mode>``,
``successes_<mode>``; ``recalled_pointclm`` / ``recalled_pointclm_strict`` (ground-truth
instances hit by any prediction); ``mean_re_deg`` / ``mean_te_m`` over the one-to-one hits
at the paper thresholds and ``mean_error_base_{x,y,z}_m``, their mean translation error in each
robot's base frame (``R_gt^T (t_pred - t_gt)``; NaN without hits).

Recall by visibility: for each bucket ``i`` of ``VISIBILITY_EDGES`` (the share of a robot's
surface the scan sees, ``ground_truth.visible_fraction``), ``n_gt_visible_<i>`` (the scene's
ground-truth instances in the bucket) and ``recalled_visible_<i>`` (those the one-to-one
assignment at the paper thresholds hits); ``aggregate`` pools them over scenes into
``recall_visible_<i>``. ``bucket_labels`` names the buckets (``<5``, ``5-15``, ... ``>=60`` %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from mrg_pipeline.artefacts import GroundTruth, Metrics, Registrations, TriangleMesh
from mrg_pipeline.geometry import rotation_error_deg, translation_error
from mrg_pipeline.registry import stage

MODES = ("o2o", "pointclm", "o2o_strict", "pointclm_strict")
# Bucket edges of the visible share of a robot's surface: the heavy-occlusion split's robots have
# a few percent visible, a user's hard tier about a quarter, a good scan most of it.
VISIBILITY_EDGES = (0.05, 0.15, 0.30, 0.60)
# Bucket edges of a robot's visible points at 1 cm voxels (the independent scans' export spacing):
# below 300 points a robot is a few patches, at 1000 a UR10 is recognisable from any side.
VISIBLE_POINTS_EDGES = (300, 600, 1000)


@dataclass
class EvaluateConfig:
    # The paper's Welding-Station success thresholds (Section 4.1); Scan2CAD uses 0.1 m.
    rotation_threshold_deg: float = 15.0
    translation_threshold_m: float = 0.2
    # What a robot cell needs to reuse a pose without re-teaching: 2 deg / 2 cm.
    strict_rotation_threshold_deg: float = 2.0
    strict_translation_threshold_m: float = 0.02


@stage(
    "evaluate",
    version="1",
    inputs={"registrations": Registrations, "ground_truth": GroundTruth, "model": TriangleMesh},
    outputs={"metrics": Metrics},
    config=EvaluateConfig,
    fan_in=("registrations", "model"),
    optional_inputs=("model",),
)
def evaluate(config: EvaluateConfig, registrations: list[Registrations], ground_truth: GroundTruth,
             model: list[TriangleMesh] | None = None) -> dict:
    """Score J predicted poses against G ground-truth poses of one scene.

    registrations: per model of the run, its predictions; model: the run's models, aligned
    (needed only when there are several, or when the ground truth names its models). A
    prediction can only hit a ground-truth instance of its own model, and ground-truth
    instances of models the run does not look for (when the ground truth names them) are
    not counted: n_gt is the instances of the run's models.

    Returns ``{"metrics": Metrics}``: the scalars of the module docstring;
    ``matched_ground_truth`` (J,) int64, the one-to-one assignment at the paper thresholds
    (-1 = false positive); ``rotation_error_deg`` / ``translation_error_m`` (J,) float64
    against the assigned ground truth, or, for an unassigned prediction, against the
    ground truth nearest by TE (NaN when G == 0). Without ground truth
    (``ground_truth.known`` False) every field is empty.
    """
    for name in ("rotation_threshold_deg", "translation_threshold_m",
                 "strict_rotation_threshold_deg", "strict_translation_threshold_m"):
        if not getattr(config, name) >= 0:
            raise ValueError(f"evaluate: {name} must be a non-negative number, got {getattr(config, name)}")
    registrations = list(registrations) if isinstance(registrations, (list, tuple)) else [registrations]
    models = (list(model) if isinstance(model, (list, tuple)) else [model]) if model is not None else None
    gathered = len(registrations) == 1 and registrations[0].model_index is not None
    if gathered and models is None:
        raise ValueError("evaluate: registrations of several models need the model input (evaluate.inputs.model)")
    if models is not None and len(models) != len(registrations) and not gathered:
        raise ValueError(f"evaluate: {len(registrations)} registrations inputs for {len(models)} models; "
                         "wire them aligned, one registrations source per model")
    if models is None and (len(registrations) > 1 or ground_truth.model_names is not None):
        raise ValueError("evaluate: several registrations inputs or ground truth naming its models need the "
                         "model input (evaluate.inputs.model), to tell which model each prediction is of")
    if not ground_truth.known:
        empty = np.zeros(0)
        return {"metrics": Metrics({}, empty, empty, np.zeros(0, np.int64))}

    predicted = np.concatenate([r.transforms for r in registrations])
    model_names = [m.name or "model" for m in models] if models is not None else ["model"]
    if gathered:
        predicted_model = registrations[0].model_index
    else:
        predicted_model = np.concatenate([np.full(len(r), i) for i, r in enumerate(registrations)]).astype(np.int64)
    # Only the ground truth of the models this run looks for; rows map back to ground_truth's.
    rows_gt = ground_truth.target_rows(model_names)
    truth = ground_truth.transforms[rows_gt]
    n_pred, n_gt = len(predicted), len(truth)
    re, te = pose_error_matrices(predicted, truth)
    if ground_truth.model_names is not None:
        truth_model = np.array([model_names.index(ground_truth.model_names[r]) for r in rows_gt], np.int64)
        same_model = predicted_model[:, None] == truth_model[None, :]
    else:
        same_model = np.ones((n_pred, n_gt), dtype=bool)

    scalars: dict[str, float] = {"n_gt": n_gt, "n_pred": n_pred}
    matched = np.full(n_pred, -1, dtype=np.int64)
    for suffix, rotation_threshold, translation_threshold in (
        ("", config.rotation_threshold_deg, config.translation_threshold_m),
        ("_strict", config.strict_rotation_threshold_deg, config.strict_translation_threshold_m),
    ):
        hits = (re <= rotation_threshold) & (te <= translation_threshold) & same_model
        assignment = one_to_one(hits, te, translation_threshold)
        if suffix == "":
            matched = assignment
        successes = int((assignment >= 0).sum())
        scalars.update(_counts(f"o2o{suffix}", successes, successes, n_pred, n_gt))
        scalars.update(_counts(f"pointclm{suffix}", int(hits.any(axis=1).sum()), int(hits.any(axis=0).sum()),
                               n_pred, n_gt))
        scalars[f"recalled_pointclm{suffix}"] = int(hits.any(axis=0).sum())

    rows = np.arange(n_pred)
    if n_gt:
        # A false positive's errors are against the nearest ground truth of its own model.
        nearest = np.argmin(np.where(same_model, te, np.inf), axis=1)
        reference = np.where(matched >= 0, matched, nearest)
        rotation_errors, translation_errors = re[rows, reference], te[rows, reference]
        no_same = ~same_model.any(axis=1)
        rotation_errors[no_same] = translation_errors[no_same] = np.nan
    else:
        rotation_errors = translation_errors = np.full(n_pred, np.nan)
    hit = matched >= 0
    scalars["mean_re_deg"] = float(rotation_errors[hit].mean()) if hit.any() else float("nan")
    scalars["mean_te_m"] = float(translation_errors[hit].mean()) if hit.any() else float("nan")
    # The mean translation error in each hit robot's base frame: a refinement that is biased
    # (towards the scanner, say) shows here while its TE still looks small.
    if hit.any():
        base = truth[matched[hit]]
        offset = np.einsum("nji,nj->ni", base[:, :3, :3], predicted[hit, :3, 3] - base[:, :3, 3])
    for axis, name in enumerate("xyz"):
        scalars[f"mean_error_base_{name}_m"] = float(offset[:, axis].mean()) if hit.any() else float("nan")
    recalled = np.zeros(n_gt, dtype=bool)
    recalled[matched[hit]] = True
    scalars.update(bucket_counts(ground_truth.visible_fraction[rows_gt], recalled, VISIBILITY_EDGES, "visible"))
    # Assigned indices refer to the ground truth as given (all models), not to the filtered rows.
    matched = np.where(matched >= 0, rows_gt[np.maximum(matched, 0)] if n_gt else -1, -1).astype(np.int64)
    return {"metrics": Metrics(scalars, rotation_errors, translation_errors, matched)}


def pose_error_matrices(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, G) rotation errors in degrees and translation errors in metres of every pair of
    predicted (P, 4, 4) and true (G, 4, 4) poses, vectorised."""
    predicted = np.asarray(predicted, np.float64).reshape(-1, 4, 4)
    truth = np.asarray(truth, np.float64).reshape(-1, 4, 4)
    shape = (len(predicted), len(truth))
    re = rotation_error_deg(truth[None, :, :3, :3], predicted[:, None, :3, :3]).reshape(shape)
    te = translation_error(predicted[:, None, :3, 3], truth[None, :, :3, 3]).reshape(shape)
    return re, te


def one_to_one(hits: np.ndarray, te: np.ndarray, translation_threshold: float) -> np.ndarray:
    """Optimal one-to-one matching of predictions to ground truth.

    hits: (J, G) bool; te: (J, G) float64 metres. Returns (J,) int64 ground-truth index per
    prediction, -1 when unmatched. Maximises the number of matched hits first, then
    minimises their summed TE: a hit costs ``-1 + TE / (threshold (K + 1))`` with
    ``K = min(J, G)``, so the TE terms of any assignment sum to less than one hit and can
    only break ties between assignments with equally many hits; a non-hit costs 0.
    """
    n_pred, n_gt = hits.shape
    matched = np.full(n_pred, -1, dtype=np.int64)
    if n_pred == 0 or n_gt == 0 or not hits.any():
        return matched
    scale = max(translation_threshold, float(te[hits].max()), 1e-12) * (min(n_pred, n_gt) + 1)
    cost = np.where(hits, -1.0 + te / scale, 0.0)
    rows, cols = linear_sum_assignment(cost)
    keep = hits[rows, cols]  # the solver pairs every row it can; only hits are matches
    matched[rows[keep]] = cols[keep]
    return matched


def _counts(mode: str, successes: int, recalled: int, n_pred: int, n_gt: int) -> dict[str, float]:
    """recall/precision/f1/successes of one counting mode, with the empty-set conventions."""
    precision = successes / n_pred if n_pred else (1.0 if n_gt == 0 else 0.0)
    recall = recalled / n_gt if n_gt else float("nan")  # no instance to recall: undefined, not 1
    return {
        f"recall_{mode}": recall,
        f"precision_{mode}": precision,
        f"f1_{mode}": _harmonic(precision, recall) if n_gt else float("nan"),
        f"successes_{mode}": successes,
    }


def bucket_index(values: np.ndarray, edges) -> np.ndarray:
    """(G,) int64 bucket of each value: 0 below ``edges[0]``, ``len(edges)`` at or above the last
    edge (a value on an edge goes to the bucket above it)."""
    return np.searchsorted(np.asarray(edges, np.float64), np.asarray(values, np.float64), side="right")


def bucket_labels(edges, scale: float = 100.0) -> list[str]:
    """Names of the ``len(edges) + 1`` buckets: ``<a``, ``a-b``, ..., ``>=z`` (edges times ``scale``;
    100 gives percent, 1 counts)."""
    shown = [f"{scale * e:g}" for e in edges]
    return [f"<{shown[0]}"] + [f"{a}-{b}" for a, b in zip(shown, shown[1:])] + [f">={shown[-1]}"]


def bucket_counts(values: np.ndarray, recalled: np.ndarray, edges, name: str) -> dict[str, float]:
    """``n_gt_<name>_<i>`` and ``recalled_<name>_<i>`` for every bucket ``i`` of ``edges``.

    values: (G,) float, the quantity bucketed (visible fraction, visible points); recalled: (G,)
    bool, whether each ground-truth instance was hit. Every bucket gets both keys (0 when empty),
    so the scenes of a benchmark sum key by key. An instance whose value is unknown (NaN, as in
    ground truth that carries no visibility, e.g. Scan2CAD's) is in no bucket rather than in the
    last one, where NaN would sort.
    """
    values, recalled = np.asarray(values, np.float64).reshape(-1), np.asarray(recalled, bool).reshape(-1)
    if len(values) != len(recalled):
        raise ValueError(f"bucket_counts: {len(values)} values for {len(recalled)} instances")
    known = np.isfinite(values)
    values, recalled = values[known], recalled[known]
    index = bucket_index(values, edges)
    counts = np.bincount(index, minlength=len(edges) + 1)
    hits = np.bincount(index, weights=recalled.astype(np.float64), minlength=len(edges) + 1)
    out: dict[str, float] = {}
    for i in range(len(edges) + 1):
        out[f"n_gt_{name}_{i}"] = int(counts[i])
        out[f"recalled_{name}_{i}"] = int(hits[i])
    return out


def proposed_counts(transforms: np.ndarray, ground_truth: GroundTruth, config: EvaluateConfig) -> dict[str, float]:
    """``bucket_counts`` of one bucket named ``proposed``: the ground-truth instances, and those with
    any of the estimator's (H, 4, 4) hypothesis ``transforms`` within the paper's thresholds
    (``config``): what the estimator proposes, before any filter. {} without ground truth, and for
    ground truth that names its models (which rows a run's model looks for is evaluate's to say)."""
    if not ground_truth.known or ground_truth.model_names is not None:
        return {}
    re, te = pose_error_matrices(transforms, ground_truth.transforms)
    proposed = ((re <= config.rotation_threshold_deg) & (te <= config.translation_threshold_m)).any(axis=0)
    return bucket_counts(np.zeros(len(ground_truth)), proposed, (), "proposed")


def pooled_bucket_recall(scenes: list[dict], name: str) -> dict[str, float]:
    """``n_gt_<name>_<i>`` (summed) and ``recall_<name>_<i>`` (recalled / n, NaN for an empty
    bucket) over scenes' scalars that carry ``bucket_counts`` keys of ``name``; {} when none does."""
    pattern = f"n_gt_{name}_"
    buckets = sorted({int(k[len(pattern):]) for s in scenes for k in s
                      if k.startswith(pattern) and k[len(pattern):].isdigit()})
    out: dict[str, float] = {}
    for i in buckets:
        total = sum(float(s.get(f"n_gt_{name}_{i}", 0)) for s in scenes)
        hits = sum(float(s.get(f"recalled_{name}_{i}", 0)) for s in scenes)
        out[f"n_gt_{name}_{i}"] = total
        out[f"recall_{name}_{i}"] = hits / total if total else float("nan")
    return out


def _harmonic(a: float, b: float) -> float:
    return 2.0 * a * b / (a + b) if a + b > 0 else 0.0


def aggregate(per_scene: list[Metrics]) -> dict[str, float]:
    """Benchmark means over scenes, as the paper defines them.

    For each counting mode ``<mode>`` (``o2o``, ``pointclm``, ``o2o_strict``,
    ``pointclm_strict``): ``MR_<mode>`` and ``MP_<mode>``, the means of the per-scene recall
    and precision, and ``MF_<mode> = 2 MR MP / (MR + MP)`` computed from those two means
    (not the mean of per-scene F1; 0.0 when MR + MP == 0). A scene without ground-truth
    instances has no recall (module docstring): it is left out of MR and counts in MP. Also
    ``n_scenes`` (scenes with ground truth), ``n_scenes_recall`` (those with at least one
    instance, the scenes MR averages), ``n_gt`` / ``n_pred`` (totals), and ``mean_re_deg`` /
    ``mean_te_m`` (mean over scenes that have one-to-one hits), ``median_re_deg`` / ``p90_re_deg`` /
    ``median_te_m`` / ``p90_te_m`` over every one-to-one hit, and ``mean_error_base_{x,y,z}_m``,
    the mean translation error in the hit robots' base frames; ``n_gt_visible_<i>`` /
    ``recall_visible_<i>``, recall by visibility bucket pooled over every instance (and likewise
    for any other ``bucket_counts`` name the scenes carry, e.g. ``visible_points``). Scenes whose ground truth is
    unknown (empty scalars) are skipped; a mean over no scene is NaN, and so is MF then.
    """
    scenes = [m.scalars for m in per_scene if m.scalars]
    result: dict[str, float] = {"n_scenes": len(scenes)}
    for mode in MODES:
        mean_recall = _finite_mean([s[f"recall_{mode}"] for s in scenes])
        mean_precision = _finite_mean([s[f"precision_{mode}"] for s in scenes])
        mean_f = (_harmonic(mean_precision, mean_recall)
                  if np.isfinite(mean_recall) and np.isfinite(mean_precision) else float("nan"))
        result[f"MR_{mode}"], result[f"MP_{mode}"], result[f"MF_{mode}"] = mean_recall, mean_precision, mean_f
    result["n_scenes_recall"] = sum(bool(s["n_gt"]) for s in scenes)
    result["n_gt"] = float(sum(s["n_gt"] for s in scenes))
    result["n_pred"] = float(sum(s["n_pred"] for s in scenes))
    for name in ("mean_re_deg", "mean_te_m"):
        result[name] = _finite_mean([s[name] for s in scenes])
    # Pose errors of every one-to-one hit of every scene, pooled.
    hits = [m for m in per_scene if m.scalars]
    rotation = np.concatenate([m.rotation_error_deg[m.matched_ground_truth >= 0] for m in hits] or [np.zeros(0)])
    translation = np.concatenate([m.translation_error_m[m.matched_ground_truth >= 0] for m in hits] or [np.zeros(0)])
    for name, values in (("re_deg", rotation), ("te_m", translation)):
        result[f"median_{name}"] = float(np.median(values)) if len(values) else float("nan")
        result[f"p90_{name}"] = float(np.percentile(values, 90)) if len(values) else float("nan")
    counts = np.array([(m.matched_ground_truth >= 0).sum() for m in hits], np.float64)
    for name in "xyz":
        key = f"mean_error_base_{name}_m"
        values = np.array([m.scalars.get(key, np.nan) for m in hits], np.float64)
        usable = np.isfinite(values) & (counts > 0)
        result[key] = float((values[usable] * counts[usable]).sum() / counts[usable].sum()) if usable.any() else float("nan")
    names = sorted({k[len("n_gt_"):].rpartition("_")[0] for s in scenes for k in s
                    if k.startswith("n_gt_") and k.rpartition("_")[2].isdigit()})
    for name in names:
        result.update(pooled_bucket_recall(scenes, name))
    return result


def _finite_mean(values: list[float]) -> float:
    """Mean of the finite values (NaN marks a scene where the quantity is undefined); NaN if none."""
    array = np.asarray(values, dtype=np.float64)
    array = array[np.isfinite(array)]
    return float(array.mean()) if len(array) else float("nan")
