"""Per-layout success of ``bench/paper.py`` runs: a row per method variant and data size, a column per layout.

    .venv/bin/python bench/paper_layouts.py bench/results/paper-tire5-gru bench/results/paper-tire5-chiappa

Reads the cells of each run directory (``DIR/cells/*.json``) and prints, per task, a Markdown table
of success rates (mean over the seeds a run has for that layout; ``—``: not run) with the mean over
layouts last — the figure the aggregates' curves average, here shown before averaging. Cells of
one method from several directories are averaged together: give runs of one configuration.
``--seeds`` keeps only those seeds' cells; ``--cells`` also lists every baseline cell's chosen
reward weighting, how many held-out steps it predicts reward 1 at, and how often its planner
chose the handed-in optimal path. ``--trials`` lists, for the cells of ``--selection planning``
runs, every candidate weighting's validation success and average precision, the weighting chosen,
the one average precision alone would have chosen from the same trained candidates, and the CPU
the cell ran on; then how many cells the two rules split on.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import _order, label  # noqa: E402
from bench.paper_metrics import cell_cpu, success_rates  # noqa: E402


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


def _fmt(value: float | None, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def cell_lines(cells: Iterable[Mapping[str, Any]]) -> str:
    """One Markdown row per baseline cell: weighting ``q``, reward-1 predictions, success, optimal path chosen."""
    lines = ["| method | task | layout | n | seed | q | reward 1 predicted (held-out steps) | success (CEM) "
             "| + optimal path | optimal path chosen |", "|---" * 10 + "|"]
    for cell in sorted(cells, key=lambda c: (c["method"], c["task"], c["layout"], c["size"], c["seed"])):
        details = cell.get("details")
        config = details.get("config") if isinstance(details, Mapping) else None
        if not config or "reward_weighting" not in config:
            continue  # the proposed method and the model-free ones have no reward weighting
        success = cell.get("success") or {}
        oracle = success.get("cem_oracle") or {}
        shown = [_fmt((success.get("cem") or {}).get("rate"), ".2f"), _fmt(oracle.get("rate"), ".2f"),
                 _fmt(oracle.get("chose_optimal_path"), ".2%")]
        lines.append(f"| {cell['method']} | {cell['task']} | {cell['layout']} | {cell['size']} | {cell['seed']} "
                     f"| {config['reward_weighting']:g} | {cell['reward']['1.0']['n_predicted']} | "
                     + " | ".join(shown) + " |")
    return "\n".join(lines) + "\n"


def kept_weighting(trials: Sequence[Mapping[str, Any]], selection: str) -> float:
    """The weighting ``paper_runs.run_baseline_rules`` keeps among a cell's recorded ``trials`` under ``selection``
    (the first of the best, as ``max`` returns it)."""
    from bench.paper_runs import selection_score  # torch and the models only when asked for

    scores = [selection_score({k.removeprefix("validation_"): v for k, v in t.items()}, selection) for t in trials]
    return float(trials[max(range(len(trials)), key=scores.__getitem__)]["reward_weighting"])


def trial_lines(cells: Iterable[Mapping[str, Any]]) -> str:
    """One Markdown row per planning-selected cell: each candidate's ``planning / average precision``
    on its validation episodes, the chosen ``q``, the ``q`` average precision alone would pick, the CPU."""
    header = ["| method | task | layout | n | seed | candidates: q planning / average precision | q chosen "
              "| q by average precision | CPU |", "|---" * 9 + "|"]
    rows: list[str] = []
    split = never_planned = 0
    for cell in sorted(cells, key=lambda c: (c["method"], c["task"], c["layout"], c["size"], c["seed"])):
        details = cell.get("details")
        trials = details.get("trials") if isinstance(details, Mapping) else None
        if not trials or any("validation_planning" not in t for t in trials):
            continue  # not a planning-selected baseline cell
        chosen = details["config"]["reward_weighting"]
        q_precision = kept_weighting(trials, "average_precision")
        split += q_precision != chosen
        never_planned += all(t["validation_planning"] == 0 for t in trials)
        candidates = ", ".join(f"{t['reward_weighting']:g}: {t['validation_planning']:.2f} / "
                               f"{_fmt(t.get('validation_average_precision'), '.3f')}" for t in trials)
        assert kept_weighting(trials, "planning") == chosen, f"cell {cell['method']} {cell['layout']} {cell['size']}"
        rows.append(f"| {cell['method']} | {cell['task']} | {cell['layout']} | {cell['size']} | {cell['seed']} "
                    f"| {candidates} | {chosen:g} | {q_precision:g} | {cell_cpu(cell)} |")
    summary = (f"{len(rows)} planning-selected cells: average precision alone would have chosen another weighting "
               f"in {split}; no candidate planned a validation episode in {never_planned} (average precision decided).")
    return "\n".join(header + rows) + "\n\n" + summary + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories of bench/paper.py")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="only these seeds' cells")
    parser.add_argument("--cells", action="store_true", help="also list every baseline cell")
    parser.add_argument("--trials", action="store_true",
                        help="also list every planning-selected cell's candidates and both rules' choice")
    args = parser.parse_args(argv)
    cells = [json.loads(p.read_text()) for run in args.runs for p in sorted((run / "cells").glob("*.json"))]
    cells = [c for c in cells if args.seeds is None or int(c["seed"]) in args.seeds]
    if not cells:
        parser.error("no cells under the directories given")
    print(markdown(by_layout(cells)))
    if args.cells:
        print(cell_lines(cells))
    if args.trials:
        print(trial_lines(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
