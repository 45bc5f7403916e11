"""Per-layout success of ``bench/paper.py`` runs: a row per method variant and data size, a column per layout.

    .venv/bin/python bench/paper_layouts.py bench/results/paper-tire5-gru bench/results/paper-tire5-chiappa

Reads the cells of each run directory (``DIR/cells/*.json``) and prints, per task, a Markdown table
of success rates (mean over the seeds a run has for that layout; ``—``: not run) with the mean over
layouts last — the figure the aggregates' curves average, here shown before averaging.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import _order, label  # noqa: E402
from bench.paper_metrics import success_rates  # noqa: E402


def by_layout(cells: Iterable[Mapping[str, Any]]) -> dict[str, dict[tuple[str, int], dict[int, float]]]:
    """``{task: {(variant, size): {layout: success rate averaged over seeds}}}``."""
    rates: dict[str, dict[tuple[str, int], dict[int, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list)))
    for cell in cells:
        for name, rate in success_rates(cell):
            rates[cell["task"]][(name, int(cell["size"]))][int(cell["layout"])].append(rate)
    return {task: {key: {layout: float(np.mean(v)) for layout, v in layouts.items()} for key, layouts in rows.items()}
            for task, rows in rates.items()}


def markdown(table: dict[str, dict[tuple[str, int], dict[int, float]]]) -> str:
    lines: list[str] = []
    for task, rows in table.items():
        layouts = sorted({layout for per in rows.values() for layout in per})
        lines += [f"**{task}**", "", "| method | n | " + " | ".join(f"layout {x}" for x in layouts) + " | mean |",
                  "|---" * (len(layouts) + 3) + "|"]
        for name, size in sorted(rows, key=lambda key: (_order(key[0]), key[1])):
            per = rows[(name, size)]
            cells = [f"{per[x]:.2f}" if x in per else "—" for x in layouts]
            lines.append(f"| {label(name)} | {size} | " + " | ".join(cells) + f" | {np.mean(list(per.values())):.2f} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories of bench/paper.py")
    args = parser.parse_args(argv)
    cells = [json.loads(p.read_text()) for run in args.runs for p in sorted((run / "cells").glob("*.json"))]
    if not cells:
        parser.error("no cells under the directories given")
    print(markdown(by_layout(cells)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
