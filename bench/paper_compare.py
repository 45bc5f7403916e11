"""Cell by cell, two ``bench/paper.py`` run directories: do the same cells give the same results?

    .venv/bin/python bench/paper_compare.py bench/results/paper-painting5-markov /tmp/rerun [--methods markov_mlp]

For every cell file the two directories share (same method, task, layout, size, seed), prints one
Markdown row: the CPU each ran on (``cpu`` in the cell; ``unrecorded`` for cells written before
cells recorded it), the successes of every planner variant (``A → B`` of the test episodes), and
the reward-1 recall and precision on the held-out episodes. Then a summary: how many cells agree in
every variant to the episode, how many variants differ, the mean absolute difference of the
success rate, and how many cells have the same reward-1 recall and precision (the held-out episodes
do not depend on the test-episode count, so a run re-tested on more episodes keeps them wherever it
trained the same model) — of them, how many predict reward 1 nowhere (precision undefined: there
the match says nothing), and how many of the cells whose two runs recorded the same CPU match. Use
it to check that a re-run reproduces a run (same machine: it should, exactly), or how far two
machines, or two configurations run on the same data, apart. Runs with different test-episode
counts cannot agree to the episode; the summary says so and the rates are what to compare.
``--json`` writes the rows and the summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper_metrics import cell_cpu, fmt_ratio  # noqa: E402


def _successes(cell: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """``{variant: (successes, episodes)}`` of every planner variant the cell was tested with."""
    out = {}
    for variant, summary in (cell.get("success") or {}).items():
        if summary is not None and summary.get("successes") is not None:
            out[variant] = (int(summary["successes"]), int(summary["episodes"]))
    return out


def _reward_one(cell: Mapping[str, Any]) -> tuple[float | None, float | None]:
    table = (cell.get("reward") or {}).get("1.0") or {}
    return table.get("recall"), table.get("precision")


def _blind(recall_precision: Sequence[float | None]) -> bool:
    """The model predicts reward 1 at no held-out step (or there is none): recall and precision say nothing."""
    return any(value is None for value in recall_precision)


def compare(a: Path, b: Path, methods: Sequence[str] | None = None) -> dict[str, Any]:
    """Rows for the cells ``a`` and ``b`` share, and their summary."""
    names = sorted({p.name for p in (a / "cells").glob("*.json")} & {p.name for p in (b / "cells").glob("*.json")})
    rows = []
    for name in names:
        left, right = (json.loads((d / "cells" / name).read_text()) for d in (a, b))
        if methods and left["method"] not in methods:
            continue
        ok_a, ok_b = _successes(left), _successes(right)
        variants = sorted(set(ok_a) | set(ok_b))
        reward_1 = [_reward_one(left), _reward_one(right)]
        rows.append({
            "cell": name.removesuffix(".json"), "cpu": [cell_cpu(left), cell_cpu(right)],
            "success": {v: [ok_a.get(v), ok_b.get(v)] for v in variants},
            "same": all(ok_a.get(v) == ok_b.get(v) for v in variants),
            "reward_1": reward_1,
            "same_reward_1": reward_1[0] == reward_1[1],
        })

    same_cpu = [row for row in rows if row["cpu"][0] == row["cpu"][1] != "unrecorded"]
    differing = sum(pair[0] != pair[1] for row in rows for pair in row["success"].values())
    tested_in_both = [p for row in rows for p in row["success"].values() if p[0] is not None and p[1] is not None]
    deltas = [abs(p[0][0] / p[0][1] - p[1][0] / p[1][1]) for p in tested_in_both]
    summary = {"cells": len(rows), "same_cells": sum(row["same"] for row in rows),
               "variants": len(deltas), "differing_variants": differing,
               "mean_abs_rate_difference": sum(deltas) / len(deltas) if deltas else None,
               # counts of test episodes differ: such a pair cannot agree to the episode
               "unequal_episode_variants": sum(p[0][1] != p[1][1] for p in tested_in_both),
               "same_reward_1_cells": sum(row["same_reward_1"] for row in rows),
               "same_reward_1_blind_cells": sum(row["same_reward_1"] and _blind(row["reward_1"][1]) for row in rows),
               "same_cpu_cells": len(same_cpu),
               "same_cpu_same_reward_1_cells": sum(row["same_reward_1"] for row in same_cpu)}
    return {"a": str(a), "b": str(b), "rows": rows, "summary": summary}


def _pair(pair: Sequence[Any]) -> str:
    shown = ["—" if p is None else f"{p[0]}/{p[1]}" for p in pair]
    return shown[0] if pair[0] == pair[1] else f"{shown[0]} → {shown[1]}"


def markdown(result: Mapping[str, Any]) -> str:
    lines = [f"A: `{result['a']}`, B: `{result['b']}`", "",
             "| cell | CPU (A / B) | successes (A → B) | reward 1 R/P (A / B) |", "|---|---|---|---|"]
    for row in result["rows"]:
        cpu = row["cpu"][0] if row["cpu"][0] == row["cpu"][1] else " / ".join(row["cpu"])
        success = "; ".join(f"{v} {_pair(p)}" for v, p in row["success"].items())
        r1 = " / ".join(f"{fmt_ratio(r)}/{fmt_ratio(p)}" for r, p in row["reward_1"])
        lines.append(f"| {row['cell']} | {cpu} | {success} | {r1} |")
    s = result["summary"]
    mean = "n/a" if s["mean_abs_rate_difference"] is None else f"{s['mean_abs_rate_difference']:.3f}"
    if s["variants"] and s["unequal_episode_variants"] == s["variants"]:
        agreement = "the test-episode counts differ in every variant, so no cell can agree to the episode"
    else:
        agreement = (f"{s['same_cells']} of {s['cells']} cells the same to the episode in every variant; "
                     f"{s['differing_variants']} of {s['variants']} variants differ")
        if s["unequal_episode_variants"]:
            agreement += f" ({s['unequal_episode_variants']} of them tested on a different number of episodes)"
    reward_1 = f"{s['same_reward_1_cells']} of {s['cells']} cells with the same reward-1 recall and precision"
    if s["same_reward_1_blind_cells"]:
        reward_1 += (f" ({s['same_reward_1_blind_cells']} of them predict reward 1 nowhere: "
                     "there the match says nothing)")
    if s["same_cpu_cells"]:
        reward_1 += (f"; of the {s['same_cpu_cells']} cells that ran on the same recorded CPU in both, "
                     f"{s['same_cpu_same_reward_1_cells']}")
    lines += ["", f"{agreement}; mean |difference| of the success rate {mean}; {reward_1}."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="a run directory (holding cells/)")
    parser.add_argument("b", type=Path, help="another run directory")
    parser.add_argument("--methods", nargs="+", default=None, help="compare only these methods' cells")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows and summary here")
    args = parser.parse_args(argv)
    for d in (args.a, args.b):
        if not (d / "cells").is_dir():
            parser.error(f"{d} holds no cells/ directory")
    result = compare(args.a, args.b, args.methods)
    if not result["rows"]:
        parser.error("the two directories share no cell")
    print(markdown(result), end="")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
