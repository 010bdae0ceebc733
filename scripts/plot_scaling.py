"""Plot every stage's cost against scan points, robots and hypotheses on one figure.

    python scripts/plot_scaling.py [runs/benchmarks/scaling.jsonl] [-o docs/img/scaling.png]

Reads the JSON lines tests/benchmarks/test_bench_scaling.py writes (one per workload: axis,
value, per-stage CPU and wall seconds); the last line of each (axis, value) wins, so a rerun
replaces its points. One panel per axis, one line per stage, CPU seconds on log-log axes, with
a dotted line of slope 1 (linear cost) through the largest stage's first point for reference.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

AXES = (("points", "scan points"), ("robots", "robots in the cell (200 000 points)"),
        ("hypotheses", "estimator hypotheses (4 robots, 200 000 points)"))


def load(path: Path) -> dict[str, dict[int, dict]]:
    """{axis: {value: line}} from a JSON-lines file; the last line of an (axis, value) wins."""
    table: dict[str, dict[int, dict]] = {}
    for number, text in enumerate(path.read_text().splitlines(), 1):
        if not text.strip():
            continue
        try:
            line = json.loads(text)
            table.setdefault(line["axis"], {})[int(line["value"])] = line
        except (ValueError, KeyError) as error:
            raise SystemExit(f"error: {path}:{number} is not a scaling line ({error}); "
                             "rerun tests/benchmarks/test_bench_scaling.py") from None
    return table


def plot(table: dict[str, dict[int, dict]], output: Path) -> None:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.8), dpi=110, layout="constrained")
    panels = figure.subplots(1, len(AXES), sharey=True)
    stages = sorted({s for lines in table.values() for line in lines.values() for s in line["cpu_seconds"]})
    colours = {stage: f"C{i % 10}" for i, stage in enumerate(stages)}
    for panel, (axis, label) in zip(panels, AXES):
        lines = table.get(axis, {})
        values = sorted(lines)
        for stage in stages:
            seconds = [max(lines[v]["cpu_seconds"].get(stage, 0.0), 1e-3) for v in values]
            if values and max(seconds) >= 0.01:
                panel.plot(values, seconds, "o-", color=colours[stage], label=stage, lw=1.4, ms=4)
        if values:
            biggest = max(stages, key=lambda s: lines[values[0]]["cpu_seconds"].get(s, 0.0))
            start = lines[values[0]]["cpu_seconds"][biggest]
            panel.plot(values, [start * v / values[0] for v in values], ":", color="0.4", lw=1.0,
                       label="linear (slope 1)")
        panel.set_xscale("log")
        panel.set_yscale("log")
        if values:  # the measured values as plain tick labels, not powers of ten
            panel.set_xticks(values, [f"{v:,}" for v in values], minor=False)
            panel.set_xticks([], minor=True)
        panel.set_xlabel(label)
        panel.grid(True, which="both", lw=0.3, color="0.85")
        panel.set_title(f"cost against {axis}", fontsize=10)
        if not values:
            panel.text(0.5, 0.5, "no data", ha="center", va="center", transform=panel.transAxes)
    panels[0].set_ylabel("CPU seconds per stage")
    handles, names = panels[0].get_legend_handles_labels()
    figure.legend(handles, names, loc="outside right center", fontsize=8, frameon=False)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, metadata={"Software": None})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="?", default="runs/benchmarks/scaling.jsonl", type=Path)
    parser.add_argument("-o", "--output", default="docs/img/scaling.png", type=Path)
    args = parser.parse_args(argv)
    if not args.results.is_file():
        print(f"error: {args.results} not found; run pytest tests/benchmarks/test_bench_scaling.py --benchmarks "
              "(MRG_SCALING_OUT sets where it writes)", file=sys.stderr)
        return 2
    plot(load(args.results), args.output)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
