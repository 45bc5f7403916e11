"""Benchmark the MuJoCo robot tasks: env steps per second, data collection, random success.

    .venv/bin/python bench/simulator.py                      # the figures in docs/SIMULATOR.md
    .venv/bin/python bench/simulator.py --steps 5000 --success-episodes 50   # a quick run

Prints a table and writes JSON to bench/results/simulator.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from simulator.collect import collect_dataset  # noqa: E402
from simulator.rollout import run_policy  # noqa: E402
from simulator.tasks import TASKS  # noqa: E402


@dataclass(frozen=True)
class BenchArgs:
    """What to measure (the command-line flags)."""

    steps: int = 100_000
    """Steps of data to collect per task (random policy, layout 0)."""
    speed_steps: int = 5_000
    """Env steps timed without rendering, per task."""
    render_steps: int = 300
    """Env steps timed with a 480 x 360 frame rendered after each, per task."""
    success_episodes: int = 1_000
    """Random-policy episodes per task and layout for the success rates (0: skip)."""
    seed: int = 0
    """Seed of every run."""
    out: str = str(REPO / "bench" / "results" / "simulator.json")
    """Where the JSON goes."""


def steps_per_second(task: str, steps: int, render: bool, seed: int) -> float:
    """Random actions through ``gymnasium.make``'s env (TimeLimit included), resetting at episode ends."""
    env = TASKS[task].make(0, render_mode="rgb_array" if render else None)
    rng = np.random.default_rng(seed)
    try:
        env.reset(seed=seed)
        if render:
            env.render()  # the first frame creates the GL context: not timed
        start = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(6)))
            if render:
                env.render()
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def collection(task: str, steps: int, seed: int) -> dict[str, float]:
    """Time ``collect_dataset`` for at least ``steps`` steps (episodes last at most 100 steps)."""
    episodes = max(1, math.ceil(steps / 100))
    start = time.perf_counter()
    ds = collect_dataset(task, episodes=episodes, layout=0, seed=seed)
    elapsed = time.perf_counter() - start
    return {
        "episodes": episodes,
        "steps": ds.n_steps,
        "seconds": elapsed,
        "steps_per_second": ds.n_steps / elapsed,
        f"seconds_per_{steps}_steps": elapsed * steps / ds.n_steps,
    }


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def success_rates(task: str, episodes: int, seed: int) -> dict[str, Any]:
    per_layout = []
    total = 0
    for layout in range(len(TASKS[task].layouts)):
        summary = run_policy(task, layout, "random", episodes=episodes, seed=seed + layout)
        wins = sum(e.success for e in summary.episodes)
        total += wins
        lo, hi = wilson(wins, episodes)
        per_layout.append({"layout": layout, "episodes": episodes, "successes": wins,
                           "success_rate": wins / episodes, "ci95": [lo, hi]})
    lo, hi = wilson(total, episodes * len(per_layout))
    return {"layouts": per_layout, "overall": total / (episodes * len(per_layout)), "overall_ci95": [lo, hi]}


def main(argv: list[str] | None = None) -> int:
    import mujoco  # after simulator, which picks the offscreen GL backend before MuJoCo loads

    defaults = BenchArgs()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, value in asdict(defaults).items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    args = BenchArgs(**vars(parser.parse_args(argv)))
    results: dict[str, Any] = {
        "args": asdict(args),
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
                    "mujoco": mujoco.__version__, "MUJOCO_GL": os.environ.get("MUJOCO_GL")},
        "tasks": {},
    }
    for task in TASKS:
        row: dict[str, Any] = {
            "steps_per_second": steps_per_second(task, args.speed_steps, False, args.seed),
            "steps_per_second_rendering": steps_per_second(task, args.render_steps, True, args.seed),
            "collection": collection(task, args.steps, args.seed),
        }
        if args.success_episodes > 0:
            row["random_success"] = success_rates(task, args.success_episodes, args.seed)
        results["tasks"][task] = row
        print(f"{task}: done", file=sys.stderr, flush=True)

    print(f"{'task':<10}{'steps/s':>10}{'rendering':>11}{'collect ' + str(args.steps) + ' steps':>22}"
          f"{'random success':>22}")
    for task, row in results["tasks"].items():
        success = row.get("random_success")
        rate = "-" if success is None else (f"{100 * success['overall']:.1f} % "
                                            f"[{100 * success['overall_ci95'][0]:.1f}, "
                                            f"{100 * success['overall_ci95'][1]:.1f}]")
        print(f"{task:<10}{row['steps_per_second']:>10.0f}{row['steps_per_second_rendering']:>11.1f}"
              f"{row['collection'][f'seconds_per_{args.steps}_steps']:>20.1f} s{rate:>22}")
        if success is not None:
            per = ", ".join(f"{row['layout']}: {100 * row['success_rate']:.1f} %" for row in success["layouts"])
            print(f"{'':<10}per layout: {per}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
