"""One scoreboard per task from several ``bench/paper.py`` aggregates: every method, every run, every size.

    .venv/bin/python bench/paper_summary.py --out bench/results/paper-summary \\
        bench/results/paper-crossfit-units.json="cross-fitted guard" bench/results/paper-painting5-gru.json ...

Each argument is an aggregate JSON, optionally ``=PREFIX`` to tell its rows from another run's of
the same method and ``@METHOD,...`` to keep only those methods (as ``bench/paper_figure.py``). A
row is one method variant of one run: its mean success over layouts (± std over seeds) at each
data size, how many layouts, seeds and test episodes stand behind it, and the training steps at
which it first reaches 95 % ("not within N steps": N is the most that run tried). Below the rows,
per method variant, the fewest steps at which any of the given runs reached 95 %. Runs are never
pooled: a row says what one configuration measured.

Writes ``<out>.md`` and ``<out>.json`` and prints the Markdown.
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

from bench.paper import _order, label  # noqa: E402
from bench.paper_figure import parse_spec  # noqa: E402


def rows_of(summary: dict[str, Any], run: str, prefix: str, only: list[str], task: str) -> list[dict[str, Any]]:
    """The scoreboard rows of one run for ``task`` (one per method variant)."""
    rows = []
    curves = summary["curves"].get(task, {})
    for name in sorted(curves, key=_order):
        if only and name.split("+")[0] not in only:
            continue
        points = sorted(curves[name], key=lambda p: p["size"])
        rows.append({
            "run": run,
            "prefix": prefix,
            "variant": name,
            "label": label(name) + (f", {prefix}" if prefix else ""),
            "layouts": max(p["layouts"] for p in points),
            "seeds": sorted({p["seeds"] for p in points}),
            "test_episodes": summary["config"]["test_episodes"],
            "points": {int(p["size"]): {"steps": p["steps"], "mean": p["mean"], "std": p["std"], "seeds": p["seeds"]}
                       for p in points},
            "first_95": summary["first_95"].get(task, {}).get(name),
            "max_steps": max(p["steps"] for p in points),
        })
    return rows


def best_of(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per method variant, the fewest steps any run reached 95 % at (or the most steps tried without)."""
    best: dict[str, dict[str, Any]] = {}
    for row in rows:
        key = row["variant"]
        seen = best.setdefault(key, {"first_95": None, "run": None, "max_steps": 0.0})
        seen["max_steps"] = max(seen["max_steps"], row["max_steps"])
        if row["first_95"] is not None and (seen["first_95"] is None or row["first_95"] < seen["first_95"]):
            seen["first_95"], seen["run"] = row["first_95"], row["run"]
    return best


def reach_text(first: float | None, most: float) -> str:
    return f"{first:,.0f} steps" if first is not None else f"not within {most:,.0f} steps"


def steps_range(rows: list[dict[str, Any]], size: int) -> str:
    steps = [row["points"][size]["steps"] for row in rows if size in row["points"]]
    low, high = min(steps), max(steps)
    return f"{low:,.0f}" if round(low) == round(high) else f"{low:,.0f}–{high:,.0f}"


def markdown(board: dict[str, Any]) -> str:
    lines: list[str] = []
    for task, rows in board["tasks"].items():
        sizes = sorted({n for row in rows for n in row["points"]})
        lines += [f"**{task}** — mean success over layouts (± std over seeds); a run's rows share its data", ""]
        lines.append("| method | run | layouts × seeds, test ep. | " + " | ".join(f"n={n}" for n in sizes)
                     + " | first ≥ 95 % |")
        lines.append("|---" * (len(sizes) + 4) + "|")
        for row in rows:
            cells = []
            for n in sizes:
                p = row["points"].get(n)
                if p is None:
                    cells.append("—")
                else:
                    spread = f" ± {p['std']:.2f}" if p["seeds"] > 1 else ""
                    cells.append(f"{p['mean']:.2f}{spread}")
            seeds = "–".join(str(s) for s in row["seeds"])
            lines.append(f"| {row['label']} | {row['run']} | {row['layouts']} × {seeds}, {row['test_episodes']} | "
                         + " | ".join(cells) + f" | {reach_text(row['first_95'], row['max_steps'])} |")
        lines += ["", "| method | fewest training steps to 95 % in these runs |", "|---|---|"]
        for variant, seen in sorted(board["best"][task].items(), key=lambda kv: _order(kv[0])):
            where = f" ({seen['run']})" if seen["run"] else ""
            lines.append(f"| {label(variant)} | {reach_text(seen['first_95'], seen['max_steps'])}{where} |")
        lines += ["", "Training steps per size (each run's mean over its layouts and seeds, lowest–highest run): "
                  + ", ".join(f"n={n}: {steps_range(rows, n)}" for n in sizes) + ".", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("runs", nargs="+", help="aggregate JSON of a run, optionally =PREFIX, optionally @METHOD,...")
    parser.add_argument("--out", type=Path, required=True, help="writes OUT.md and OUT.json")
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    args = parser.parse_args(argv)
    board: dict[str, Any] = {"runs": args.runs, "tasks": {}, "best": {}}
    runs = [(json.loads(path.read_text()), path.stem, prefix, only)
            for path, prefix, only in map(parse_spec, args.runs)]
    for task in args.tasks:
        rows = [row for summary, name, prefix, only in runs for row in rows_of(summary, name, prefix, only, task)]
        if rows:
            board["tasks"][task] = rows
            board["best"][task] = best_of(rows)
    if not board["tasks"]:
        parser.error("no run has curves for the tasks asked for")
    text = markdown(board)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(board, indent=1))
    args.out.with_suffix(".md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
