"""What the old-against-new benchmarks share: the per-measure medians of the two trees' rounds."""

from __future__ import annotations

import statistics


def old_new_summary(runs: dict[str, list[dict[str, float]]]) -> dict[str, dict]:
    """runs: {"old": [round measures], "new": [...]} -> {measure: {"old", "new" medians, "ratio" new / old}}."""
    summary = {}
    for key in runs["new"][0]:
        old, new = (statistics.median(r[key] for r in runs[name]) for name in ("old", "new"))
        summary[key] = {"old": old, "new": new, "ratio": round(new / old, 3) if old else None}
    return summary
