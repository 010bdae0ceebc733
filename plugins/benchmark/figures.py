"""The paper's figures of a method comparison (matplotlib, Agg): MR/MP/MF against the number of
instances (Fig. 11), MR over seeds (Fig. 12), MR/MP/MF against the filter's theta (Table 10)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable


def comparison_figures(output_dir: Path, rows: list[dict], instance_curves: dict, trial_rows: list[dict],
                       theta_rows: list[dict], compare, label: Callable[[str], str]) -> list[str]:
    """The paper's figures of a comparison as PNGs in ``output_dir`` (Fig. 11 per variant, Fig. 12,
    Table 10's curves); returns the file names written. ``compare``: its CompareConfig; ``label``:
    a method's display name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for variant in compare.variants:
        curves = {m: c for (m, v), c in instance_curves.items() if v == variant}
        if not curves:
            continue
        figure, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
        for axis, metric in zip(axes, ("MR", "MP", "MF")):
            for method, curve in curves.items():
                counts = sorted(curve)
                axis.plot(counts, [100 * curve[c][metric] for c in counts], marker="o", label=label(method))
            axis.set_xlabel("instances in the scene")
            axis.set_title(metric)
            axis.grid(alpha=0.3)
        axes[0].set_ylabel("%")
        axes[0].set_ylim(-2, 102)
        axes[-1].legend(fontsize=8)
        figure.suptitle("MR/MP/MF against the number of instances ("
                        + ("estimator + filter_optimize)" if variant == "filtered" else "estimator alone)"))
        figure.tight_layout()
        path = output_dir / f"fig11_instances_{variant}.png"
        figure.savefig(path, dpi=120)
        plt.close(figure)
        written.append(path.name)
    if trial_rows:
        figure, axis = plt.subplots(figsize=(7, 3.8))
        names = [label(r["method"]) for r in trial_rows]
        axis.bar(names, [100 * r["mean"] for r in trial_rows], yerr=[100 * r["std"] for r in trial_rows], capsize=4)
        axis.set_ylabel("MR (%)")
        axis.set_ylim(0, 100)
        axis.set_title(f"MR over {compare.trials} seeds, {compare.trial_scenes} scenes ({compare.trial_variant})")
        plt.setp(axis.get_xticklabels(), rotation=20, ha="right")
        figure.tight_layout()
        path = output_dir / "fig12_trials.png"
        figure.savefig(path, dpi=120)
        plt.close(figure)
        written.append(path.name)
    if theta_rows:
        figure, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
        for axis, metric in zip(axes, ("MR", "MP", "MF")):
            for method in dict.fromkeys(r["method"] for r in theta_rows):
                points = [(r["theta"], r[metric]) for r in theta_rows if r["method"] == method]
                axis.plot([p[0] for p in points], [100 * (p[1] or 0.0) for p in points], marker="o",
                          label=label(method))
            axis.set_xlabel("theta (filter similarity threshold)")
            axis.set_title(metric)
            axis.grid(alpha=0.3)
        axes[0].set_ylabel("%")
        axes[0].set_ylim(-2, 102)
        axes[-1].legend(fontsize=8)
        figure.tight_layout()
        path = output_dir / "table10_theta.png"
        figure.savefig(path, dpi=120)
        plt.close(figure)
        written.append(path.name)
    return written
