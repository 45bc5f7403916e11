"""One picture of one task's success curves from several ``bench/paper.py`` aggregates (runs of other configurations).

    .venv/bin/python bench/paper_figure.py --task painting --out docs/img/results_painting_all.png \\
        bench/results/paper-proposed3.json="default guard" bench/results/paper-crossfit.json="cross-fitted guard" \\
        bench/results/paper-painting5-gru.json bench/results/paper-painting5-others.json \\
        bench/results/paper-painting5.json@stacked_history

Each argument is an aggregate JSON, optionally ``=PREFIX`` to tell its curves from another run's
of the same method and ``@METHOD,...`` to draw only those methods. Every curve of the task is
drawn (dashed: the optimal path among the planner's candidates), labelled with its method, the
prefix, and how many seeds and test episodes stand behind it: runs of other configurations are
put side by side, not merged. The proposed method's curves get the upper panel, the baselines'
the lower, each with its own colours (the proposed curves repeated there in grey).

``--by-method PNG`` also writes a second picture from the same runs with a panel per baseline method
(its runs in colours of their own, the proposed curves in grey): easier to read than one panel of
every baseline's forty-odd curves.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import _order, draw_curve, dress_axes, is_proposed_method, label, save_figure  # noqa: E402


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


def is_proposed(curve: dict[str, Any]) -> bool:
    """A curve of the proposed method (VI or CEM), not of a baseline."""
    return is_proposed_method(curve["method"])


def panels_of(curves: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """The curves split into a panel of the proposed method's and one of the baselines' (grouped by method), in
    that order; a kind without curves gets no panel. One palette for thirty-odd curves repeats its colours."""
    proposed = [curve for curve in curves if is_proposed(curve)]
    baselines = [curve for curve in curves if not is_proposed(curve)]
    baselines.sort(key=lambda curve: _order(curve["method"]))  # stable: a method's runs together, in run order
    return [(title, group) for title, group in (("the proposed method", proposed), ("baselines", baselines)) if group]


def method_panels(curves: list[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    """The baselines' curves split into a panel per method (titled with its name), in the methods' order;
    each panel keeps its curves in run order. The proposed method's curves get no panel of their own."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for curve in curves:
        if not is_proposed(curve):
            groups.setdefault(curve["method"], []).append(curve)
    return [(label(method), groups[method]) for method in sorted(groups, key=_order)]


MARKERS = ("o", "s", "^", "D", "v", "P")


def styles_of(curves: list[dict[str, Any]]) -> dict[Any, tuple[Any, str]]:
    """A ``(colour, marker)`` per run and method (its optimal-path curve shares it, dashed). Curves of several
    methods: a tab10 hue per method, and its runs (other selection rules, epochs) told apart by shade and
    marker. Curves of one method (the proposed panel): a colour per run, tab10 up to ten, tab20 up to
    twenty; beyond that colours repeat."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    keys = list(dict.fromkeys(curve["color_key"] for curve in curves))
    methods = list(dict.fromkeys(method for _, method in keys))
    if len(methods) == 1:
        palette = plt.get_cmap("tab10" if len(keys) <= 10 else "tab20")
        return {key: (palette(i % palette.N), "o") for i, key in enumerate(keys)}
    hues = plt.get_cmap("tab10")
    styles = {}
    runs_of = Counter[str]()
    for key in keys:
        run = runs_of[key[1]]  # 0 for the method's first run, 1 for its next...
        runs_of[key[1]] += 1
        hue = np.array(to_rgb(hues(methods.index(key[1]) % hues.N)))
        # Shades alternate lighter and darker around the hue: 0, +45 % white, -35 % black, +65 % white, ...
        shade = (0.0, 0.45, -0.35, 0.65, -0.55)[run % 5]
        color = hue + (1.0 - hue) * shade if shade > 0 else hue * (1.0 + shade)
        styles[key] = (tuple(float(c) for c in color), MARKERS[run % len(MARKERS)])
    return styles


def draw_proposed_behind(ax: Any, proposed: list[dict[str, Any]], legend: str) -> None:
    """The proposed method's curves in grey behind a panel's own, one legend entry for all of them."""
    for i, curve in enumerate(proposed):
        xs = [point["steps"] for point in curve["points"]]
        ax.plot(xs, [point["mean"] for point in curve["points"]], color="0.75", lw=1.0, zorder=1,
                label=legend if i == 0 else None)


def draw(curves: list[dict[str, Any]], task: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = panels_of(curves)
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, 4.8 * len(panels)), sharex=True, squeeze=False)
    proposed = [curve for curve in curves if is_proposed(curve) and not curve["oracle"]]
    for ax, (kind, group) in zip(axes[:, 0], panels, strict=True):
        title = kind
        if kind == "baselines" and proposed:
            # The proposed curves again, grey and behind, so each baseline is read against them.
            draw_proposed_behind(ax, proposed, "proposed (VI), every run above")
            title = "baselines (grey: the proposed method's curves above)"
        styles = styles_of(group)
        for curve in group:
            color, marker = styles[curve["color_key"]]
            draw_curve(ax, curve["points"], color=color, label=curve["label"], dashed=curve["oracle"],
                       bold=is_proposed(curve), marker=marker)
        dress_axes(ax, title, legend_size=7)
        ax.label_outer()  # the time-steps axis is labelled once, under the lower panel
    fig.suptitle(f"{task}: success vs training time-steps (mean of five layouts; band: ± std over seeds)")
    save_figure(fig, path)


def draw_by_method(curves: list[dict[str, Any]], task: str, path: Path, columns: int = 2) -> int:
    """A panel per baseline method, ``columns`` wide, each with the proposed curves in grey behind its own
    and its legend beneath it (a row is as tall as its longest legend needs); returns the panel count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = method_panels(curves)
    if not panels:
        raise ValueError(f"no baseline has curves for task {task!r}")
    proposed = [curve for curve in curves if is_proposed(curve) and not curve["oracle"]]
    rows = -(-len(panels) // columns)
    entries = [len(group) + bool(proposed) for _, group in panels]
    heights = [3.0 + 0.115 * max(entries[r * columns:(r + 1) * columns]) for r in range(rows)]
    fig, axes = plt.subplots(rows, columns, figsize=(7 * columns, sum(heights)), sharex=True, sharey=True,
                             squeeze=False, gridspec_kw={"height_ratios": heights})
    for ax, (title, group) in zip(axes.flat, panels, strict=False):  # the last row may have empty places
        draw_proposed_behind(ax, proposed, "proposed (VI), every run")
        styles = styles_of(group)
        for curve in group:
            color, marker = styles[curve["color_key"]]
            draw_curve(ax, curve["points"], color=color, label=curve["label"], dashed=curve["oracle"], bold=False,
                       marker=marker)
        dress_axes(ax, title, legend_size=7, legend_below=True)
        ax.xaxis.set_tick_params(labelbottom=True)  # sharex hides them on all but the last row
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    # y above 1: tight_layout leaves the suptitle out, and the panels' titles would run into it.
    fig.suptitle(f"{task}: success vs training time-steps, a panel per baseline "
                 "(mean of five layouts; band: ± std over seeds; dashed: + optimal path)", y=1.01)
    save_figure(fig, path)
    return len(panels)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("runs", nargs="+", help="aggregate JSON of a run, optionally =PREFIX, optionally @METHOD,...")
    parser.add_argument("--task", required=True)
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--by-method", type=Path, metavar="PNG",
                        help="also write a picture with a panel per baseline method here")
    args = parser.parse_args(argv)
    runs = []
    for spec in args.runs:
        path, prefix, methods = parse_spec(spec)
        runs.append((json.loads(path.read_text()), prefix, methods))
    curves = curves_of(runs, args.task)
    if not curves:
        parser.error(f"no run has curves for task {args.task!r}")
    if args.by_method is not None and not method_panels(curves):  # checked before either picture is written
        parser.error(f"--by-method: no baseline has curves for task {args.task!r}")
    draw(curves, args.task, args.out)
    print(f"wrote {args.out} ({len(curves)} curves)")
    if args.by_method is not None:
        panels = draw_by_method(curves, args.task, args.by_method)
        print(f"wrote {args.by_method} ({panels} panels)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
