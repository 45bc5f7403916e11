"""False units and power of discovery's guards (held-out split, cross-fitted, prequential) on synthetic painting.

    .venv/bin/python bench/guard.py                  # 15 null datasets per case, 10 power datasets per size
    .venv/bin/python bench/guard.py --null 5 --power 4
    .venv/bin/python bench/guard.py --guards prequential --out /tmp/guard.json

Null: the reward is pure noise (``noise_reward``), with and without a distractor attribute and
with noisy moves; every unit found is a false one. Power: the bucket task at small sizes; a hit is
a unit centred on the bucket. Prints a table and writes ``bench/results/guard.json``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from model.discovery import DiscoveryConfig, discover  # noqa: E402
from model.synthetic import GridTask, SyntheticOptions, generate  # noqa: E402

_PREQUENTIAL: dict[str, Any] = {"guard": "prequential", "smoothing": "average"}
GUARDS: dict[str, dict[str, Any]] = {
    "holdout": {},
    "crossfit": {"guard": "crossfit"},
    "prequential": _PREQUENTIAL,
    "prequential-geometric": {**_PREQUENTIAL, "ball_prior": "geometric"},
    "prequential-b20": {**_PREQUENTIAL, "prequential_blocks": 20},
    "prequential-b40": {**_PREQUENTIAL, "prequential_blocks": 40},
    "prequential-geometric-b20": {**_PREQUENTIAL, "ball_prior": "geometric", "prequential_blocks": 20},
    "prequential-geometric-b40": {**_PREQUENTIAL, "ball_prior": "geometric", "prequential_blocks": 40},
    "prequential-swap": {**_PREQUENTIAL, "swap_units": True},
    "prequential-b40-swap": {**_PREQUENTIAL, "prequential_blocks": 40, "swap_units": True},
    "prequential-geometric-b40-swap": {**_PREQUENTIAL, "ball_prior": "geometric", "prequential_blocks": 40,
                                       "swap_units": True},
    "prequential-geometric-b40-swap-refit": {**_PREQUENTIAL, "ball_prior": "geometric", "prequential_blocks": 40,
                                             "swap_units": True, "refit_units": True},
    "prequential-b40-swap-refit": {**_PREQUENTIAL, "prequential_blocks": 40, "swap_units": True,
                                   "refit_units": True},
}
"""Each guard's discovery options (the prequential one scores with averaged back-off strengths;
``-geometric``: its union bound with the geometric prior over the balls, centres and radii;
``-b20``, ``-b40``: 20 or 40 prequential blocks instead of 10, so the first, never-scored block is
smaller and each block is predicted from fits closer to it; ``-swap``: ``swap_units``, pending units may
take the place of an accepted one; ``-refit``: ``refit_units``, each accepted unit's ball is searched
again given the others)."""
DEFAULT_GUARDS = ["holdout", "crossfit", "prequential"]
"""What a bare ``bench/guard.py`` compares (``bench/results/guard.json``)."""
NULL_CASES = {
    "noise reward": SyntheticOptions(noise_reward=0.05),
    "noise reward + distractor": SyntheticOptions(noise_reward=0.05, distractor=True),
    "noise reward + noisy moves": SyntheticOptions(noise=0.1, noise_reward=0.05),
}


def null_rows(datasets: int, sizes: tuple[int, ...], guards: list[str]) -> list[dict[str, Any]]:
    rows = []
    for case, options in NULL_CASES.items():
        for n in sizes:
            for guard in guards:
                started, false_units = time.perf_counter(), 0
                for seed in range(datasets):
                    data = generate(GridTask.painting(), n, seed=1000 + seed, options=options)
                    config = DiscoveryConfig(seed=seed, **GUARDS[guard])
                    false_units += len(discover(data, config).memory_units)
                rows.append({"case": case, "episodes": n, "guard": guard, "datasets": datasets,
                             "false_units": false_units, "seconds": time.perf_counter() - started})
    return rows


def power_rows(datasets: int, sizes: tuple[int, ...], guards: list[str]) -> list[dict[str, Any]]:
    task = GridTask.painting(bucket=(1, 3, 2))
    rows = []
    for n in sizes:
        for guard in guards:
            started, hits = time.perf_counter(), 0
            for seed in range(datasets):
                graph = discover(generate(task, n, seed=500 + seed), DiscoveryConfig(seed=seed, **GUARDS[guard]))
                hits += any(np.linalg.norm(np.array(u.center) - np.array(task.events[0])) <= 0.5
                            for u in graph.memory_units)
            rows.append({"episodes": n, "guard": guard, "datasets": datasets, "bucket_found": hits,
                         "seconds": time.perf_counter() - started})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--null", type=int, default=15, help="null datasets per (case, size, guard)")
    parser.add_argument("--power", type=int, default=10, help="bucket datasets per (size, guard)")
    parser.add_argument("--guards", nargs="+", choices=list(GUARDS), default=DEFAULT_GUARDS, help="guards to compare")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "guard.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    null = null_rows(args.null, (100, 300), args.guards)
    power = power_rows(args.power, (20, 40, 60, 80), args.guards)
    print("| null case | episodes | guard | false units / datasets |\n|---|---|---|---|")
    for r in null:
        print(f"| {r['case']} | {r['episodes']} | {r['guard']} | {r['false_units']} / {r['datasets']} |")
    print("\n| episodes | guard | bucket found / datasets | seconds |\n|---|---|---|---|")
    for r in power:
        print(f"| {r['episodes']} | {r['guard']} | {r['bucket_found']} / {r['datasets']} | {r['seconds']:.1f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "bench/guard.py", *(sys.argv[1:] if argv is None else argv)])
    args.out.write_text(json.dumps({"null": null, "power": power, "command": command}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
