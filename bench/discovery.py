"""Discovery cost versus dataset size (wall time and peak memory), painting and tire.

    python bench/discovery.py [--sizes 10000 100000 1000000] [--tasks painting tire] [--quick]
    python bench/discovery.py --discovery '{"guard": "prequential", "smoothing": "average"}' \
        --out bench/results/discovery-prequential.json

Each run is a fresh subprocess, so its peak resident memory (ru_maxrss) is its own.
The data are the gridded synthetic tasks of ``model.synthetic`` (random exploration,
100-step episodes). Prints a table and writes ``bench/results/discovery.json``.
Targets from the issue (2 cores): painting 50k steps < 2 s, tire 100k steps < 10 s,
cost growing linearly with steps (log-log slope about 1 or below).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "discovery.json"

CHILD = r"""
import json, resource, sys, time
import numpy as np
import torch
from model.discovery import DiscoveryConfig, discover
from model.synthetic import GridTask, generate
task_name, steps, seed, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
options = json.loads(sys.argv[5])
torch.set_num_threads(threads)
task = GridTask.painting() if task_name == "painting" else GridTask.tire()
# Episodes end early on success: draw enough episodes, then keep the first `steps` worth.
probe = generate(task, 200, seed=seed)
per_episode = probe.n_steps / probe.n_episodes
episodes = max(2, int(round(steps / per_episode)))
data = generate(task, episodes, seed=seed)
start = time.perf_counter()
graph = discover(data, DiscoveryConfig.from_json({"seed": 0, **options}))
wall = time.perf_counter() - start
cells = [list(map(float, e)) for e in task.events]
found = sum(any(np.linalg.norm(np.array(u.center) - np.array(c)) <= 0.5 for u in graph.memory_units) for c in cells)
print(json.dumps({"task": task_name, "steps": data.n_steps, "episodes": data.n_episodes, "wall_s": wall,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "units": len(graph.memory_units), "causes_found": found, "causes": len(cells)}))
"""


def run(task: str, steps: int, seed: int, threads: int, options: dict | None = None) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, task, str(steps), str(seed), str(threads),
                          json.dumps(options or {})],
                         capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parent.parent)
    return json.loads(out.stdout.strip().splitlines()[-1])


def slope(rows: list[dict]) -> float | None:
    if len(rows) < 2:
        return None
    xs = [math.log(r["steps"]) for r in rows]
    ys = [math.log(r["wall_s"]) for r in rows]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum((x - mx) ** 2 for x in xs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000, 100_000, 1_000_000])
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="sizes 10k and 50k only")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads in each run")
    parser.add_argument("--discovery", type=json.loads, default={}, metavar="JSON",
                        help='discovery options besides seed=0, e.g. \'{"guard": "prequential"}\'')
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    sizes = [10_000, 50_000] if args.quick else args.sizes
    load_before = os.getloadavg()
    rows = []
    print(f"{'task':9} {'steps':>9} {'episodes':>8} {'wall s':>8} {'peak MiB':>9} {'units':>5} {'found':>7}")
    for task in args.tasks:
        for size in sizes:
            row = run(task, size, args.seed, args.threads, args.discovery)
            rows.append(row)
            print(f"{row['task']:9} {row['steps']:9d} {row['episodes']:8d} {row['wall_s']:8.2f} "
                  f"{row['peak_rss_mib']:9.0f} {row['units']:5d} {row['causes_found']:>3}/{row['causes']}")
    slopes = {t: slope([r for r in rows if r["task"] == t]) for t in args.tasks}
    for task, value in slopes.items():
        print(f"log-log slope of wall time vs steps, {task}: {value:.2f}" if value is not None else "")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": shlex.join(["python", *sys.argv]), "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "discovery": args.discovery,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "platform": platform.platform()},
        "torch_threads": args.threads, "load_average_before": load_before,
        "rows": rows, "loglog_slope": slopes,
    }, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
