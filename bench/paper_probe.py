"""What a world model expects at the start of a test episode: the reward through its cause, or without it.

    .venv/bin/python bench/paper_probe.py --methods stacked_history --sizes 150 300 --seeds 0 \\
        [--cells bench/results/paper-painting5-stacked-s012 ...] [--cache DIR ...]

A sampling planner can only follow what its model predicts. For every test start of
``bench/paper.py``'s cells (the same exploration data, seeds, training and start cells), two action
sequences are imagined through the trained model from the real start observation, scored by the
planner's own return (CEM's horizon and discount, the episode ending at a reward):

* the *optimal* plan: the scripted shortest plan through the cause (the bucket; the four nuts) to the
  rewarding step;
* the *shortcut*: the shortest way to the optimal plan's rewarding step (the same cell, the same last
  action: the same press of the canvas, the same arrival at the hub) that does not go by the cause,
  which the task never pays. Both are fitted to the horizon as the optimal-path guide fits them (the
  last action repeated: both keep pressing). Ending on the same step, the two differ only in their
  history: a model without memory predicts the same reward at both ends.

A model that has learned the time-delayed cause expects more from the optimal plan; one that has
learned only *where* rewards happen expects more from the shortcut (it is shorter), and CEM, which
keeps the sequence with the highest imagined return, follows it. The model's probability of the
reward at the last step of each plan says whether it tells the two histories apart at all. CEM's
own first decision from each start, with the optimal path among its candidates (the cells'
``cem_oracle`` test), says what the planner makes of it, and whether its choice truly pays. Both
plans are also compared with the best of ``--samples`` random sequences. Starts whose shortcut
cannot avoid the cause are counted, not compared.

Every reward weighting ``q`` of the grid is probed (``paper.py`` trains all of them and keeps one);
with ``--cells`` the row of the weighting a run's cell kept carries that cell's success rate, and
``--kept-only`` probes that weighting alone. Each row says whether its model is the one the cell
trained (``same_model_as_cell``: the cell's validation scores for that weighting, or the proposed
method's memory units, reproduced), so the probe explains the very models that planned.
Prints a Markdown table (mean over layouts and seeds per task, size, method and weighting) and
writes ``--out`` JSON with a row per cell and weighting.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.paper import FULL, cpu_record, label, one_torch_thread, setup_of  # noqa: E402
from bench.paper_delays import add_cache_argument, exploration_data  # noqa: E402
from bench.paper_metrics import CellKey, cell_cpu  # noqa: E402
from bench.paper_runs import (  # noqa: E402
    OptimalPathGuide,
    Setup,
    baseline_config,
    discovery_config,
    fit_config,
    seeds_of,
    start_cells,
    validation_scores,
)
from model.baselines import BASELINES, BatchCEM, fit_horizon, train_baseline  # noqa: E402
from model.data import Dataset  # noqa: E402
from model.dbn import fit_dbn  # noqa: E402
from model.discovery import discover  # noqa: E402
from model.planning import CEMConfig, imagined_rollout  # noqa: E402
from simulator.scripted import ScriptedPolicy, shortest_plan, successor  # noqa: E402
from simulator.tasks import get_task  # noqa: E402
from simulator.tire import TireLayout  # noqa: E402

PROBE_METHODS = ("proposed", *BASELINES)


@dataclass(frozen=True)
class StartPlans:
    """The test starts of one task layout and the two plans from each."""

    observations: dict[str, np.ndarray]
    """``{attr: (S, dim)}``: the real start observations."""
    optimal: np.ndarray
    """``(S, H)``: the scripted shortest plan, through the cause."""
    shortcut: np.ndarray
    """``(S, H)``: the shortest way to the same rewarding step not by the cause."""
    shortcut_pays: np.ndarray
    """``(S,)``: whether the shortcut succeeds in the true task anyway (it passes the cause)."""
    optimal_reward_step: np.ndarray
    """``(S,)``: the step of the optimal plan that pays (its last before the fitting)."""
    shortcut_reward_step: np.ndarray
    """``(S,)``: the step of the shortcut that is the optimal plan's rewarding step."""
    n_actions: int
    states: list[Any]
    """The true ``(cell, hidden)`` at each start."""
    oracle: ScriptedPolicy
    """The layout's true geometry (its ``spec`` and ``shape``)."""

    def truly_pays(self, sequences: np.ndarray) -> np.ndarray:
        """``(S,)``: whether each start's sequence (``(S, H)``), executed open loop, succeeds in the true task."""
        return np.array([_succeeds(self.oracle, state, seq) for state, seq in zip(self.states, sequences, strict=True)])


def probe_plans(task: str, layout: int, starts: Sequence[tuple[int, int, int]], horizon: int) -> StartPlans:
    """Both plans from each start cell, fitted to ``horizon``, and whether the shortcut truly pays."""
    info = get_task(task)
    policy = ScriptedPolicy(task, layout)
    env = info.make(layout)
    observations, optimal, shortcut, pays, steps, states = [], [], [], [], [], []
    try:
        n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
        for cell in starts:
            obs, _ = env.reset(options={"start": cell})
            policy.reset()
            state = policy.observe({info.attribute: obs})  # the true (cell, hidden) at the start
            best = shortest_plan(policy.spec, policy.shape, state)
            plans = best, shortcut_to_the_same_step(policy, state, best)
            if max(map(len, plans)) > horizon:
                raise ValueError(f"a plan from {cell} is longer than the horizon ({horizon})")
            observations.append(obs)
            optimal.append(fit_horizon(plans[0], horizon))
            shortcut.append(fit_horizon(plans[1], horizon))
            pays.append(_succeeds(policy, state, shortcut[-1]))
            steps.append([len(plans[0]) - 1, len(plans[1]) - 1])
            states.append(state)
    finally:
        env.close()
    reward_steps = np.array(steps, dtype=np.int64)  # (S, 2)
    return StartPlans({info.attribute: np.stack(observations)}, np.stack(optimal), np.stack(shortcut),
                      np.array(pays, dtype=bool), reward_steps[:, 0], reward_steps[:, 1], n_actions, states, policy)


def shortcut_to_the_same_step(policy: ScriptedPolicy, start: Any, optimal: Sequence[int]) -> list[int]:
    """The shortest way from ``start`` to the rewarding step of ``optimal`` -- its last cell, then its last
    action -- by cell moves that never enter the cause's cells (the bucket; the nuts) or the hub.

    Ending on the same step as the optimal plan makes the two plans differ in their history only: a
    model without memory predicts the same reward at both ends.
    """
    state = start
    for action in optimal[:-1]:
        state, _ = successor(policy.spec, policy.shape, state, int(action))
    target = state[0]
    spec = policy.spec
    # the cause's cells, and the hub before the last step (arriving there is the rewarding step)
    avoid = {*spec.nuts, spec.hub} if isinstance(spec, TireLayout) else {spec.bucket}
    parent: dict[Any, tuple[Any, int] | None] = {start[0]: None}
    frontier = [start[0]]
    while target not in parent:  # breadth-first over cells (the layout's walls and the board still block)
        nxt = []
        for cell in frontier:
            for action in range(6):
                moved, blocker = spec.transition(cell, action, policy.shape)
                if blocker is None and moved not in parent and moved not in avoid:
                    parent[moved] = (cell, action)
                    nxt.append(moved)
        if not nxt:
            raise ValueError(f"cell {target} cannot be reached from {start[0]}")
        frontier = nxt
    path: list[int] = []
    cell = target
    while parent[cell] is not None:
        cell, action = parent[cell]  # type: ignore[misc]
        path.append(action)
    return path[::-1] + [int(optimal[-1])]


def _succeeds(policy: ScriptedPolicy, state: Any, actions: np.ndarray) -> bool:
    for action in actions:
        state, done = successor(policy.spec, policy.shape, state, int(action))
        if done:
            return True
    return False


def real_histories(task: str, layout: int, plans: StartPlans) -> list[list[np.ndarray]]:
    """Per start, the real observations ``(T + 1, dim)`` along the optimal plan and along the shortcut up to
    (not including) their rewarding step: each plan executed in the simulator from the start cell."""
    info = get_task(task)
    env = info.make(layout)
    out = []
    try:
        for i, state in enumerate(plans.states):
            pair = []
            for plan, step in ((plans.optimal[i], plans.optimal_reward_step[i]),
                               (plans.shortcut[i], plans.shortcut_reward_step[i])):
                obs, _ = env.reset(options={"start": state[0]})
                seen = [obs]
                for action in plan[:step]:
                    obs, *_ = env.step(int(action))
                    seen.append(obs)
                pair.append(np.stack(seen))
            out.append(pair)
    finally:
        env.close()
    return out


def real_reward_probabilities(model: Any, attribute: str, plans: StartPlans,
                              histories: list[list[np.ndarray]]) -> np.ndarray:
    """``(S, 2)``: the model's probability of the reward at each plan's last step, fed the *real* history
    that led there (as in a test episode, where the planner's model sees what happened) -- not its own
    imagined one."""
    out = np.zeros((len(histories), 2))
    for i, pair in enumerate(histories):
        for j, (seen, plan, step) in enumerate(zip(pair, (plans.optimal[i], plans.shortcut[i]),
                                                   (plans.optimal_reward_step[i], plans.shortcut_reward_step[i]),
                                                   strict=True)):
            state = model.reset({attribute: seen[0]})
            for t in range(step):
                state = model.advance(state, plan[t:t + 1], {attribute: seen[t + 1][None]})
            out[i, j] = float(model.predict_step(state, plan[step:step + 1]).positive_probability()[0])
    return out


def imagine(model: Any, observations: dict[str, np.ndarray], sequences: np.ndarray, cem: CEMConfig
            ) -> tuple[np.ndarray, np.ndarray]:
    """Imagined returns ``(S, K)`` of ``sequences (S, K, H)``, each row from its own start observation, and
    the probability of a positive reward at every imagined step ``(S, K, H)``."""
    s, k, h = sequences.shape
    state = model.tile(model.reset_batch(observations), k)  # rollout i * k + j: start i, sequence j
    returns, positive = imagined_rollout(model, state, sequences.reshape(s * k, h), cem.discount,
                                         cem.terminal_on_reward)
    return returns.reshape(s, k), positive.reshape(s, k, h)


def first_decision(model: Any, task: str, layout: int, observations: dict[str, np.ndarray], cem: CEMConfig
                   ) -> np.ndarray:
    """The sequences ``(S, H)`` CEM chooses at its first decision from every start, with the optimal path
    among its candidates, as the cells' ``cem_oracle`` test decides (with the cell's seed in ``cem``: for
    their first batch of episodes, the very same decision)."""
    starts = next(iter(observations.values())).shape[0]
    plans: dict[Any, list[int]] = {}
    controller = BatchCEM(model, cem, [OptimalPathGuide(task, layout, plans) for _ in range(starts)])
    controller.act(observations)
    assert controller.plan is not None
    return controller.plan


def compare(returns: np.ndarray, shortcut_pays: np.ndarray, reward_probability: np.ndarray | None = None
            ) -> dict[str, Any]:
    """Summary of ``returns (S, 2 + R)``: column 0 the optimal plan, 1 the shortcut, the rest random.

    ``reward_probability (S, 2)``: the model's probability of the reward at the step of each plan that
    pays (the shortcut's: would pay with the cause done).
    """
    kept = returns[~shortcut_pays]
    out: dict[str, Any] = {"starts": int(len(returns)), "compared": int(len(kept)),
                           "shortcut_pays": int(shortcut_pays.sum())}
    if not len(kept):
        return out
    opt, short, best_random = kept[:, 0], kept[:, 1], kept[:, 2:].max(axis=1, initial=-np.inf)
    out.update({
        "prefers_optimal": float((opt > short).mean()),
        "prefers_shortcut": float((short > opt).mean()),
        "return_optimal": float(opt.mean()),
        "return_shortcut": float(short.mean()),
        "return_best_random": float(best_random.mean()) if returns.shape[1] > 2 else None,
        "optimal_beats_random": float((opt > best_random).mean()) if returns.shape[1] > 2 else None,
        "shortcut_beats_random": float((short > best_random).mean()) if returns.shape[1] > 2 else None,
    })
    if reward_probability is not None:
        out.update(probability_summary(reward_probability, shortcut_pays))
    return out


def probability_summary(probability: np.ndarray, shortcut_pays: np.ndarray, prefix: str = "") -> dict[str, float]:
    """Means over the compared starts of ``probability (S, 2)`` (the reward at the optimal plan's and the
    shortcut's last step), as ``<prefix>reward_probability_optimal`` / ``_shortcut``."""
    p = probability[~shortcut_pays]
    if not len(p):
        return {}
    return {f"{prefix}reward_probability_optimal": float(p[:, 0].mean()),
            f"{prefix}reward_probability_shortcut": float(p[:, 1].mean())}


def reward_probabilities(plans: StartPlans, positive: np.ndarray) -> np.ndarray:
    """``(S, 2)``: from ``positive (S, K, H)``, the probability at the optimal plan's and the shortcut's
    rewarding steps (columns 0 and 1 of ``K``)."""
    rows = np.arange(len(plans.shortcut_pays))
    return np.stack([positive[rows, 0, plans.optimal_reward_step], positive[rows, 1, plans.shortcut_reward_step]],
                    axis=1)


def train(method: str, data: Dataset, q: float | None, setup: Setup, seed: int) -> Any:
    """The model ``bench/paper.py`` trains for this cell and weighting (the proposed method: ``q`` is None)."""
    if method == "proposed":
        graph = discover(data, discovery_config(setup, seed))
        return fit_dbn(data, graph, fit_config(setup, seed))
    assert q is not None
    return train_baseline(method, data, baseline_config(method, setup, q), seed)


def cell_outcome(run_dirs: Sequence[Path], method: str, task: str, layout: int, size: int, seed: int
                 ) -> dict[str, Any] | None:
    """What the cell of the first run holding it kept: its weighting, success rates, and what identifies
    its models (each weighting's validation scores; the proposed method's memory units)."""
    for run in run_dirs:
        path = run / "cells" / CellKey(method, task, layout, size, seed).filename
        if path.exists():
            cell = json.loads(path.read_text())
            details = cell.get("details", {})
            return {"run": run.name, "reward_weighting": details.get("config", {}).get("reward_weighting"),
                    "success": {k: v["rate"] for k, v in cell["success"].items() if v},
                    "trials": {t["reward_weighting"]: t for t in details.get("trials", [])},
                    "memory_units": details.get("memory_units"), "cpu": cell_cpu(cell)}
    return None


def same_as_cell(method: str, model: Any, data: Dataset, seed: int, q: float | None,
                 outcome: dict[str, Any] | None) -> bool | None:
    """Whether the probed model is the one the cell trained (None: the cell does not say).

    A baseline: the cell's validation scores for weighting ``q``, reproduced (relative 1e-6). The
    proposed method: the same memory units (centres and radii within 1e-4, a thousandth of a cell).
    Training on another CPU than the cell's can give a close model that is not the same.
    """
    if outcome is None:
        return None
    if method == "proposed":
        units = outcome["memory_units"]
        if units is None:
            return None
        mine = [(u.attribute, list(u.center), u.radius) for u in model.graph.memory_units]
        return len(mine) == len(units) and all(
            a == u["attribute"] and np.allclose(c, u["center"], rtol=0, atol=1e-4)
            and np.isclose(r, u["radius"], rtol=0, atol=1e-4)
            for (a, c, r), u in zip(mine, units, strict=True))
    trial = outcome["trials"].get(q)
    recorded = {k: trial[f"validation_{k}"] for k in ("average_precision", "macro_f1")
                if trial and trial.get(f"validation_{k}") is not None}
    if not recorded:
        return None
    scores = validation_scores(model, data, seed)
    return all(scores[k] is not None and np.isclose(scores[k], v, rtol=1e-6) for k, v in recorded.items())


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Means over layouts and seeds per (task, size, method) for the weighting each cell kept (``"kept"``),
    and per weighting where every weighting was probed."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    every_weighting = {(r["task"], r["size"], r["method"]) for r in rows
                       if not r.get("cell_kept_this") and r["method"] != "proposed"}
    for row in rows:
        key = (row["task"], row["size"], row["method"])
        if key in every_weighting:
            groups[(*key, row["reward_weighting"])].append(row)
        if row.get("cell_kept_this") or key not in every_weighting:
            groups[(*key, "kept")].append(row)
    keys = ("prefers_optimal", "prefers_shortcut", "return_optimal", "return_shortcut", "optimal_beats_random",
            "reward_probability_optimal", "reward_probability_shortcut", "cem_takes_optimal",
            "return_cem_choice", "cem_choice_pays", "real_reward_probability_optimal",
            "real_reward_probability_shortcut", "cell_success", "cell_success_optimal_path")
    out = []
    for (task, size, method, q), members in groups.items():
        known = [m["same_model_as_cell"] for m in members if m.get("same_model_as_cell") is not None]
        entry: dict[str, Any] = {"task": task, "size": size, "method": method, "reward_weighting": q,
                                 "cells": len(members), "same_model_as_cell": f"{sum(known)}/{len(known)}"}
        for key in keys:
            values = [m[key] for m in members if m.get(key) is not None]
            entry[key] = float(np.mean(values)) if values else None
        out.append(entry)
    order = {m: i for i, m in enumerate(PROBE_METHODS)}
    return sorted(out, key=lambda e: (e["task"], e["size"], order[e["method"]], str(e["reward_weighting"])))


def markdown(summary: Sequence[dict[str, Any]]) -> str:
    lines = ["| task | n | method | q | cells | prefers optimal / shortcut | return: optimal / shortcut "
             "| p(reward) at the rewarding step: optimal / shortcut | the same after the real history "
             "| CEM takes the optimal path "
             "| CEM's choice: return / pays | cells' success: CEM / + optimal path | the cells' models |",
             "|---" * 13 + "|"]

    def f(x: float | None) -> str:
        return "—" if x is None else f"{x:.2f}"

    for e in summary:
        q = "kept" if e["reward_weighting"] == "kept" else f"{e['reward_weighting']:g}"
        lines.append(f"| {e['task']} | {e['size']} | {label(e['method'] + '+cem').removesuffix(' (CEM)')} | {q} "
                     f"| {e['cells']} | {f(e['prefers_optimal'])} / {f(e['prefers_shortcut'])} "
                     f"| {f(e['return_optimal'])} / {f(e['return_shortcut'])} "
                     f"| {f(e['reward_probability_optimal'])} / {f(e['reward_probability_shortcut'])} "
                     f"| {f(e['real_reward_probability_optimal'])} / {f(e['real_reward_probability_shortcut'])} "
                     f"| {f(e['cem_takes_optimal'])} "
                     f"| {f(e['return_cem_choice'])} / {f(e['cem_choice_pays'])} "
                     f"| {f(e['cell_success'])} / {f(e['cell_success_optimal_path'])} "
                     f"| {e['same_model_as_cell']} |")
    return "\n".join(lines)


def plot(summary: Sequence[dict[str, Any]], path: Path) -> None:
    """Per task, a pair of bars per method and size (the weighting each cell kept): the model's probability
    of the reward at the rewarding step after the optimal plan (through the cause) and after the shortcut
    (the same step, without the cause); dots: how often CEM's first choice truly pays, and the cells'
    success with the optimal path among the candidates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept = [e for e in summary if e["reward_weighting"] == "kept" and e["reward_probability_optimal"] is not None]
    tasks = sorted({e["task"] for e in kept})
    fig, axes = plt.subplots(len(tasks), 1, figsize=(9.5, 3.4 * max(1, len(tasks))), squeeze=False)
    for ax, task in zip(axes[:, 0], tasks, strict=False):
        entries = [e for e in kept if e["task"] == task]
        x = np.arange(len(entries))
        ax.bar(x - 0.2, [e["reward_probability_optimal"] for e in entries], 0.4, color="tab:blue",
               label="p(reward) after the optimal plan")
        ax.bar(x + 0.2, [e["reward_probability_shortcut"] for e in entries], 0.4, color="tab:orange",
               label="p(reward) after the shortcut (no cause)")
        ax.plot(x, [e["cem_choice_pays"] for e in entries], "kD", ms=5, label="CEM's first choice truly pays")
        oracle = [(i, e["cell_success_optimal_path"]) for i, e in enumerate(entries)
                  if e["cell_success_optimal_path"] is not None]
        if oracle:
            ax.plot(*zip(*oracle, strict=True), "g*", ms=9, label="cells' success, optimal path offered")
        names = [f"{label(e['method'] + '+cem').removesuffix(' (CEM)')}\nn={e['size']}" for e in entries]
        ax.set_xticks(x, names, fontsize=7)
        ax.set(ylim=(0, 1.05), title=f"{task}: first 50 test starts of every layout (and seed) probed")
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def probe(args: argparse.Namespace, setup: Setup) -> list[dict[str, Any]]:
    """A row per (seed, task, layout, size, method, weighting) of the grid ``args`` names."""
    cem = setup.cem
    rows = []
    for seed in args.seeds:
        for task in args.tasks:
            for layout in args.layouts:
                starts = start_cells(task, layout, args.test_episodes, seeds_of(seed)["test"])
                plans = probe_plans(task, layout, starts, cem.horizon)
                rng = np.random.default_rng([seed, layout])
                random = rng.integers(0, plans.n_actions, size=(len(starts), args.samples, cem.horizon))
                sequences = np.concatenate([plans.optimal[:, None], plans.shortcut[:, None], random],
                                           axis=1)  # (S, 2 + R, H)
                histories = real_histories(task, layout, plans)
                attribute = get_task(task).attribute
                for size in args.sizes:
                    data = exploration_data(args.cache, task, layout, size, seeds_of(seed)["train"])
                    for method in args.methods:
                        outcome = cell_outcome(args.cells, method, task, layout, size, seed) if args.cells else None
                        if args.kept_only and outcome is None:
                            print(f"{task} l{layout} n{size} s{seed} {method}: no cell in --cells, skipped",
                                  file=sys.stderr, flush=True)
                            continue
                        if method == "proposed":
                            weightings = [None]
                        else:
                            weightings = [outcome["reward_weighting"]] if args.kept_only else args.weightings
                        for q in weightings:
                            model = train(method, data, q, setup, seed)
                            returns, positive = imagine(model, plans.observations, sequences, cem)
                            chosen = first_decision(model, task, layout, plans.observations, replace(cem, seed=seed))
                            chosen_returns, _ = imagine(model, plans.observations, chosen[:, None], cem)
                            row = {"task": task, "layout": layout, "size": size, "seed": seed, "method": method,
                                   "reward_weighting": q,
                                   **compare(returns, plans.shortcut_pays, reward_probabilities(plans, positive)),
                                   # over every start: CEM's own choice, handed the optimal path
                                   "cem_takes_optimal": float((chosen == plans.optimal).all(axis=1).mean()),
                                   "return_cem_choice": float(chosen_returns.mean()),
                                   "cem_choice_pays": float(plans.truly_pays(chosen).mean()),
                                   **probability_summary(real_reward_probabilities(model, attribute, plans, histories),
                                                         plans.shortcut_pays, "real_"),
                                   "same_model_as_cell": same_as_cell(method, model, data, seed, q, outcome)}
                            if outcome is not None and (method == "proposed" or outcome["reward_weighting"] == q):
                                # the planner the cells ran: CEM for every method (the proposed also has VI)
                                row.update(cell_kept_this=True, cell_run=outcome["run"],
                                           cell_success=outcome["success"].get("cem"),
                                           cell_success_optimal_path=outcome["success"].get("cem_oracle"))
                            if outcome is not None:
                                row["cell_cpu"] = outcome["cpu"]
                            rows.append(row)
                            print(f"{task} l{layout} n{size} s{seed} {method} q={q}: prefers optimal "
                                  f"{row.get('prefers_optimal')}, shortcut {row.get('prefers_shortcut')}, "
                                  f"the cell's model: {row['same_model_as_cell']}", file=sys.stderr, flush=True)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    parser.add_argument("--layouts", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--sizes", nargs="+", type=int, default=[150, 300])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--methods", nargs="+", default=["stacked_history"], choices=PROBE_METHODS)
    parser.add_argument("--weightings", nargs="+", type=float, default=list(FULL.weightings))
    parser.add_argument("--test-episodes", type=int, default=50, help="test starts probed per cell")
    parser.add_argument("--max-epochs", type=int, default=FULL.max_epochs)
    parser.add_argument("--samples", type=int, default=FULL.cem_samples, help="random sequences to compare with")
    parser.add_argument("--discovery", type=json.loads, default={}, metavar="JSON",
                        help="options of the proposed method's discovery (as bench/paper.py's)")
    parser.add_argument("--cells", type=Path, nargs="*", default=[],
                        help="bench/paper.py run directories whose cells' kept weighting and success to attach")
    parser.add_argument("--kept-only", action="store_true",
                        help="probe only the weighting each cell of --cells kept (cells not found are skipped)")
    add_cache_argument(parser, REPO / "bench" / "results" / "paper-probe" / "data")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "paper-probe.json")
    parser.add_argument("--load", type=Path, nargs="+", default=None, metavar="JSON",
                        help="pool the rows of earlier --out files instead of probing (for the table and plot); "
                             "a row of the same cell and weighting in a later file replaces the earlier one")
    parser.add_argument("--plot", type=Path, default=None,
                        help="PNG: per method, the reward the model expects after each plan, and what CEM makes of it")
    args = parser.parse_args(argv)
    if args.kept_only and not args.cells:
        parser.error("--kept-only needs --cells")
    # the grid's budgets, planner and options, as bench/paper.py's runs of the probed cells had them
    setup = replace(setup_of(FULL), max_epochs=args.max_epochs, discovery=args.discovery)
    cem = setup.cem
    if args.load:  # earlier outputs, pooled (a later file's row replaces an earlier one's): nothing is trained
        pooled = {}
        for path in args.load:
            for row in json.loads(path.read_text())["rows"]:
                pooled[tuple(row[k] for k in ("task", "layout", "size", "seed", "method", "reward_weighting"))] = row
        rows = list(pooled.values())
    else:
        # bench/paper.py trains every cell on one torch thread; on more, the sums run in another order and
        # the model is a close one, not the cell's (checked: tire, GRU, 600 episodes, two threads)
        with one_torch_thread():
            rows = probe(args, setup)
    summary = summarize(rows)
    print(markdown(summary))
    if args.plot:
        plot(summary, args.plot)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "bench/paper_probe.py", *(sys.argv[1:] if argv is None else argv)])
    doc = {"command": command, **cpu_record(), "cem": cem.__dict__, "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
