"""One picture of one task's success curves from several ``bench/paper.py`` aggregates (runs of other configurations).

    .venv/bin/python bench/paper_figure.py --task painting --out docs/img/results_painting_all.png \\
        bench/results/paper-proposed3.json="default guard" bench/results/paper-crossfit.json="cross-fitted guard" \\
        bench/results/paper-painting5-gru.json bench/results/paper-painting5-others.json \\
        bench/results/paper-painting5.json@stacked_history

Each argument is an aggregate JSON, optionally ``=PREFIX`` to tell its curves from another run's
of the same method and ``@METHOD,...`` to draw only those methods. Every curve of the task is
drawn (dashed: the optimal path among the planner's candidates), labelled with its method, the
prefix, and how many seeds and test episodes stand behind it: runs of other configurations are
put side by side, not merged.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import _order, draw_curve, finish_figure, label  # noqa: E402


def parse_spec(spec: str) -> tuple[Path, str, list[str]]:
    """``PATH[=PREFIX][@METHOD,...]`` -> ``(path, prefix, methods)`` (no methods: all of them)."""
    spec, _, methods = spec.partition("@")
    path, _, prefix = spec.partition("=")
    return Path(path), prefix, [m for m in methods.split(",") if m]


def curves_of(runs: list[tuple[Any, ...]], task: str) -> list[dict[str, Any]]:
    """Every curve of ``task`` in the runs, in the runs' order: ``{"label", "method", "oracle", "points",
    "color_key"}``. A run is ``(summary, prefix)`` or ``(summary, prefix, methods)``: only those methods."""
    out = []
    for index, (summary, prefix, *only) in enumerate(runs):
        config = summary["config"]
        for name in sorted(summary["curves"].get(task, {}), key=_order):
            if only and only[0] and name.split("+")[0] not in only[0]:
                continue
            points = sorted(summary["curves"][task][name], key=lambda p: p["steps"])
            low, high = min(p["seeds"] for p in points), max(p["seeds"] for p in points)
            seeds = f"{low}–{high} seeds" if low != high else f"{high} seed{'s' if high != 1 else ''}"
            text = label(name) + (f", {prefix}" if prefix else "")
            method = name.replace("+cem_oracle", "+cem")
            out.append({"label": f"{text} ({seeds}, {config['test_episodes']} test ep.)",
                        "method": method, "oracle": name.endswith("+cem_oracle"), "points": points,
                        "color_key": (index, method)})
    return out


def draw(curves: list[dict[str, Any]], task: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 5.5))
    keys = list(dict.fromkeys(curve["color_key"] for curve in curves))
    palette = plt.get_cmap("tab10" if len(keys) <= 10 else "tab20")  # more than ten runs x methods: tab20
    colors = {key: palette(i % palette.N) for i, key in enumerate(keys)}
    for curve in curves:
        color = colors[curve["color_key"]]
        draw_curve(ax, curve["points"], color=color, label=curve["label"], dashed=curve["oracle"],
                   bold=curve["method"].startswith("proposed"))
    finish_figure(fig, ax, f"{task}: success vs training time-steps (mean of five layouts; band: ± std over seeds)",
                  path, legend_size=7)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("runs", nargs="+", help="aggregate JSON of a run, optionally =PREFIX, optionally @METHOD,...")
    parser.add_argument("--task", required=True)
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args(argv)
    runs = []
    for spec in args.runs:
        path, prefix, methods = parse_spec(spec)
        runs.append((json.loads(path.read_text()), prefix, methods))
    curves = curves_of(runs, args.task)
    if not curves:
        parser.error(f"no run has curves for task {args.task!r}")
    draw(curves, args.task, args.out)
    print(f"wrote {args.out} ({len(curves)} curves)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
