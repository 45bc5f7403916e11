"""Does discovery find the true hidden causes on the paper's MuJoCo data, and from how few episodes?

    .venv/bin/python bench/discovery_power.py [--cache bench/results/paper-holdout-units/data ...]
    .venv/bin/python bench/discovery_power.py --tasks tire --sizes 150 300 --seeds 0 --guards prequential

Discovery alone (no fit, no planning) on the random-exploration datasets ``bench/paper.py`` trains
on (the same seeds, so the same episodes), for each guard configuration of ``bench/guard.py``. A
dataset *has its causes* when the memory units of the reward sit on every event cell (the bucket;
all four nuts) and on no other cell; ``extra`` counts the units on other cells. The event cells come
from the simulator's layout geometry, a unit's cell from its centre (rounded to the grid). Without
all its causes the planner cannot succeed (a missing nut), so this bounds the success curves.

Prints a Markdown table (a row per task, guard and size: datasets with their causes, extra units,
seconds per discovery) and writes ``--out`` JSON with every dataset's row.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.guard import GUARDS  # noqa: E402
from bench.paper_delays import add_cache_argument, event_cells, exploration_data  # noqa: E402
from bench.paper_runs import prefix, seeds_of  # noqa: E402
from model.discovery import DiscoveryConfig, discover  # noqa: E402
from model.memory import MemoryUnit  # noqa: E402
from simulator.scripted import ScriptedPolicy  # noqa: E402

Cell = tuple[int, int, int]


def score_units(units: Sequence[MemoryUnit], events: Sequence[Cell],
                cell_of: Callable[[np.ndarray], Cell]) -> dict[str, int]:
    """How many event cells carry a unit of the reward, and how many of its units sit elsewhere."""
    cells = [tuple(int(v) for v in cell_of(np.asarray(u.center))) for u in units if u.target == "reward"]
    event_set = {tuple(e) for e in events}
    return {"events": len(events), "found": sum(1 for e in events if tuple(e) in cells),
            "extra": sum(1 for c in cells if c not in event_set)}


def has_causes(score: dict[str, int]) -> bool:
    return score["found"] == score["events"] and score["extra"] == 0


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (task, guard, episodes): datasets with all their causes and nothing else."""
    keys = sorted({(r["task"], r["guard"], r["episodes"]) for r in rows},
                  key=lambda k: (k[0], list(GUARDS).index(k[1]), k[2]))
    out = []
    for task, guard, episodes in keys:
        group = [r for r in rows if (r["task"], r["guard"], r["episodes"]) == (task, guard, episodes)]
        out.append({"task": task, "guard": guard, "episodes": episodes, "datasets": len(group),
                    "with_causes": sum(has_causes(r) for r in group), "extra_units": sum(r["extra"] for r in group),
                    "seconds": float(np.mean([r["seconds"] for r in group]))})
    return out


def markdown(summary: Sequence[dict[str, Any]]) -> str:
    lines = ["| task | guard | episodes | datasets with all causes, nothing else | extra units | s / discovery |",
             "|---|---|---|---|---|---|"]
    for r in summary:
        lines.append(f"| {r['task']} | {r['guard']} | {r['episodes']} | {r['with_causes']} / {r['datasets']} | "
                     f"{r['extra_units']} | {r['seconds']:.2f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    parser.add_argument("--layouts", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--sizes", nargs="+", type=int, default=[50, 100, 150, 200, 250, 300, 600])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="benchmark seeds")
    parser.add_argument("--guards", nargs="+", choices=list(GUARDS), default=["holdout", "prequential"])
    add_cache_argument(parser, REPO / "bench" / "results" / "paper-power" / "data")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "discovery-power.json")
    args = parser.parse_args(argv)
    rows = []
    for task in args.tasks:
        for layout in args.layouts:
            events, cell_of = event_cells(task, layout), ScriptedPolicy(task, layout).cell_of
            for seed in args.seeds:
                data = exploration_data(args.cache, task, layout, max(args.sizes), seeds_of(seed)["train"])
                for size in args.sizes:
                    train = prefix(data, size)
                    for guard in args.guards:
                        started = time.perf_counter()
                        graph = discover(train, DiscoveryConfig(seed=seed, **GUARDS[guard]))
                        seconds = time.perf_counter() - started
                        rows.append({"task": task, "layout": layout, "seed": seed, "episodes": size, "guard": guard,
                                     "rewarded_steps": int((train.rewards > 0).sum()), "seconds": seconds,
                                     **score_units(graph.memory_units, events, cell_of)})
    summary = summarize(rows)
    print(markdown(summary))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "bench/discovery_power.py", *(sys.argv[1:] if argv is None else argv)])
    args.out.write_text(json.dumps({"command": command, "summary": summary, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
