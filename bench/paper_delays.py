"""How long the time delay is in the exploration data: steps from the latching event to the reward.

    .venv/bin/python bench/paper_delays.py --episodes 600 [--cache bench/results/paper-tire5/data ...]

For every rewarded episode of the random-exploration datasets ``bench/paper.py`` trains on (the
same seeds, so the same episodes), the *lag* is the number of steps between the step that last put
the tool tip in an event cell and the rewarded step -- on tire the largest such lag over the four
nuts (all four must be loose), on painting the lag since the last bucket visit. A model that sees
only the last ``W`` steps ("Stacking History", ``W = 50``) has the reward's cause in view exactly
when ``lag <= W``; the memory units see it at any lag. The event cells come from the simulator's
layout geometry, the tip's cell from the observation (rounded to the grid).

The last column is the same lag along a shortest successful plan (the scripted oracle's, the
largest over start cells): the delay a planner has to bridge at test time, as opposed to the
delays the model must learn the cause across in the random data.

Prints a Markdown table, a row per task and layout (rewarded episodes, lag percentiles, the
fraction within each window), and writes ``--out`` JSON.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper_runs import cached_dataset, cached_sizes, prefix, seeds_of  # noqa: E402
from model.data import Dataset  # noqa: E402
from simulator.scripted import ScriptedPolicy, shortest_plan, successor  # noqa: E402
from simulator.tasks import get_task  # noqa: E402
from simulator.tire import TireLayout  # noqa: E402

NEVER = -1
"""Lag of a rewarded episode whose event cell the data never shows before the reward."""


def exploration_data(caches: Sequence[Path], task: str, layout: int, episodes: int, seed: int) -> Dataset:
    """The first ``episodes`` of the smallest cached dataset of at least that size in ``caches``
    (collection is prefix-consistent); if none, ``cached_dataset`` collects it into the first cache."""
    found = [(size, cache) for cache in caches for size in cached_sizes(cache, task, layout, seed) if size >= episodes]
    if not found:
        return cached_dataset(caches[0], task, layout, episodes, seed)
    size, cache = min(found, key=lambda f: f[0])
    return prefix(cached_dataset(cache, task, layout, size, seed), episodes)


def add_cache_argument(parser: argparse.ArgumentParser, default: Path) -> None:
    """``--cache``: the NPZ caches :func:`exploration_data` reads, ``default`` first."""
    parser.add_argument("--cache", type=Path, nargs="+", default=[default],
                        help="NPZ caches of collected datasets (bench/paper.py's naming: a run's data/ folder); "
                             "a larger cached size is used by prefix, missing ones are collected into the first")


def event_cells(task: str, layout: int) -> tuple[tuple[int, int, int], ...]:
    """The cells whose visit latches the hidden state: the bucket (painting), the four nuts (tire)."""
    spec = get_task(task).layouts[layout].spec
    cells = spec.nuts if isinstance(spec, TireLayout) else (spec.bucket,)
    return tuple((int(c[0]), int(c[1]), int(c[2])) for c in cells)


def lag(visited: np.ndarray, cells: np.ndarray) -> int:
    """Steps from the last visit of the longest-unvisited of ``cells`` (``(K, 3)``) to the last step.

    ``visited[s]`` (``(t + 1, 3)``) is the cell step ``s``'s action moved the tip to; a visit at step
    ``s`` and the reward at step ``t`` are ``t - s`` steps apart (0: the rewarded step entered the
    cell). :data:`NEVER` if some cell is not in ``visited``.
    """
    hit = (visited[:, None, :] == cells[None]).all(-1)  # (t+1, K): step s put the tip in cell k
    if not hit.any(0).all():
        return NEVER
    last_visit = np.array([np.flatnonzero(hit[:, k]).max() for k in range(len(cells))])  # (K,)
    return int(len(visited) - 1 - last_visit.min())


def reward_lags(dataset: Dataset, attribute: str, cells: Sequence[Sequence[int]],
                cell_of: Callable[[np.ndarray], Sequence[int]]) -> np.ndarray:
    """:func:`lag` at the first reward of every rewarded episode of ``dataset``."""
    targets = np.asarray(cells, dtype=np.int64)
    lags = []
    for e in range(dataset.n_episodes):
        episode = dataset.episode(e)
        rewarded = np.flatnonzero(episode.rewards > 0)
        if len(rewarded):
            t = int(rewarded[0])
            rows = episode.observations[attribute][1: t + 2]  # the tip after steps 0..t
            lags.append(lag(np.array([cell_of(row) for row in rows], dtype=np.int64), targets))
    return np.array(lags, dtype=np.int64)


def optimal_lags(task: str, layout: int) -> np.ndarray:
    """:func:`lag` of a shortest successful plan from every start cell: what a planner must bridge."""
    policy = ScriptedPolicy(task, layout)
    env = get_task(task).make(layout)
    try:
        starts = env.unwrapped.start_cells()  # type: ignore[attr-defined]
    finally:
        env.close()
    targets = np.asarray(event_cells(task, layout), dtype=np.int64)
    lags = []
    for start in starts:
        policy.reset()
        state = (tuple(start), policy.hidden)
        visited = []
        for action in shortest_plan(policy.spec, policy.shape, state):
            state, _ = successor(policy.spec, policy.shape, state, action)
            visited.append(state[0])
        lags.append(lag(np.array(visited, dtype=np.int64), targets))
    return np.array(lags, dtype=np.int64)


def summarize(lags: np.ndarray, windows: Sequence[int]) -> dict[str, Any]:
    """Counts, lag percentiles over the episodes with a lag, and the fraction within each window."""
    seen = lags[lags != NEVER]
    out: dict[str, Any] = {"rewarded_episodes": int(len(lags)), "never": int((lags == NEVER).sum())}
    if len(seen):
        out.update({f"p{q}": float(np.percentile(seen, q)) for q in (10, 50, 90)}, max=int(seen.max()))
    # "never" counts as outside every window: the cause is not in the data's view at all
    out["within"] = {str(w): float((seen <= w).sum() / len(lags)) if len(lags) else None for w in windows}
    return out


def markdown(rows: Sequence[dict[str, Any]], windows: Sequence[int]) -> str:
    head = "| task | layout | rewarded episodes | lag p10 / p50 / p90 | max | " + " | ".join(
        f"≤ {w} steps" for w in windows) + " | optimal path, max lag |"
    lines = [head, "|---" * (6 + len(windows)) + "|"]
    for row in rows:
        pct = " / ".join(f"{row[k]:.0f}" for k in ("p10", "p50", "p90")) if "p50" in row else "—"
        within = " | ".join("—" if row["within"][str(w)] is None else f"{row['within'][str(w)]:.2f}" for w in windows)
        lines.append(f"| {row['task']} | {row['layout']} | {row['rewarded_episodes']} | {pct} | "
                     f"{row.get('max', '—')} | {within} | {row.get('optimal_path_max_lag', '—')} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    parser.add_argument("--layouts", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=600, help="exploration episodes per layout")
    parser.add_argument("--seed", type=int, default=0, help="benchmark seed (its training stream)")
    parser.add_argument("--windows", nargs="+", type=int, default=[10, 25, 50, 75])
    add_cache_argument(parser, REPO / "bench" / "results" / "paper-delays" / "data")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "paper-delays.json")
    args = parser.parse_args(argv)
    rows = []
    for task in args.tasks:
        info = get_task(task)
        for layout in args.layouts:
            data = exploration_data(args.cache, task, layout, args.episodes, seeds_of(args.seed)["train"])
            lags = reward_lags(data, info.attribute, event_cells(task, layout), ScriptedPolicy(task, layout).cell_of)
            planned = optimal_lags(task, layout)
            rows.append({"task": task, "layout": layout, "episodes": args.episodes, "seed": args.seed,
                         **summarize(lags, args.windows), "optimal_path_max_lag": int(planned.max())})
    print(markdown(rows, args.windows))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "bench/paper_delays.py", *(sys.argv[1:] if argv is None else argv)])
    args.out.write_text(json.dumps({"command": command, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
