"""Merge runs of ``bench/paper.py`` that differ only in their grid (tasks, sizes, seeds, methods) into one aggregate.

    .venv/bin/python bench/paper_merge.py --out bench/results/paper-proposed \\
        bench/results/paper-proposed-full bench/results/paper-proposed-painting300 bench/results/paper-proposed-tire1000

Copies every cell (of ``--methods`` only, if given) into ``--out``/cells, writes its
``config.json`` (the runs' configuration with the union of their grids), then ``<out>.json`` and
``<out>.md`` and the plots ``docs/img/results_<name>_<task>.png`` exactly as ``bench/paper.py``
aggregates a run. The aggregate counts the cells the union grid expects and those found, and lists
every run's machine (``machines``) and command (``runs``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import fields, replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import (  # noqa: E402
    FULL,
    LEGACY_DEFAULTS,
    METHODS,
    PaperConfig,
    aggregate,
    check_directory,
    markdown,
    plot,
)

MAY_DIFFER = ("sizes", "tasks", "seeds", "methods")
SELECTING = ("selection", "validation_episodes")
"""How a baseline's weighting is chosen among ``weightings``: no choice, and so free to differ, when there is one."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories of bench/paper.py")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--plots", type=Path, default=REPO / "docs" / "img")
    # choices: a run directory written after --methods (nargs="+" takes it) is refused by name
    # instead of merged as a method that matches no cell.
    parser.add_argument("--methods", nargs="+", default=None, choices=METHODS, metavar="METHOD",
                        help=f"merge only these methods' cells (of {', '.join(METHODS)}); put it after the runs")
    args = parser.parse_args(argv)
    configs = [{**LEGACY_DEFAULTS, **json.loads((run / "config.json").read_text())} for run in args.runs]
    for run, doc in zip(args.runs[1:], configs[1:], strict=True):
        free = MAY_DIFFER + (SELECTING if len(doc["weightings"]) == 1 else ())
        differ = sorted(k for k in doc if k not in free and doc[k] != configs[0][k])
        if differ:
            raise SystemExit(f"{run} differs from {args.runs[0]} in {', '.join(differ)}: not one configuration")
    merged = dict(configs[0])
    for key in MAY_DIFFER:
        merged[key] = sorted({v for doc in configs for v in doc[key]})
    merged["methods"] = [m for m in METHODS if m in merged["methods"] and (not args.methods or m in args.methods)]
    known = {f.name for f in fields(PaperConfig)}
    config = replace(FULL, **{k: tuple(v) if isinstance(v, list) else v for k, v in merged.items() if k in known})
    shutil.rmtree(args.out, ignore_errors=True)
    check_directory(config, args.out)  # writes its config.json as bench/paper.py does
    (args.out / "cells").mkdir()
    for run in args.runs:
        for cell in (run / "cells").glob("*.json"):
            if cell.name.split("__")[0] in merged["methods"]:
                shutil.copy(cell, args.out / "cells" / cell.name)
    summary = aggregate(config, args.out)
    # Each run's own machine and command (the runs may have run on different CPUs: cell_cpus counts the
    # cells by CPU); a run that is itself a merge contributes the runs it lists.
    summary["machines"], summary["runs"] = [], []
    for run in args.runs:
        path = run.parent / f"{run.name}.json"
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        if "run" in doc:
            summary["machines"].append(doc.get("machine"))
            summary["runs"].append(doc["run"])
        else:
            summary["machines"] += doc.get("machines", [doc.get("machine")])
            summary["runs"] += doc.get("runs", [])
    name = args.out.name.replace("-", "_")
    summary["plots"] = plot(summary, lambda task: args.plots / f"results_{name}_{task}.png")
    (args.out.parent / f"{args.out.name}.json").write_text(json.dumps(summary, indent=1))
    (args.out.parent / f"{args.out.name}.md").write_text(markdown(summary))
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
