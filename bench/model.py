"""Benchmark the learned model: fit time, prediction latency, planning time (not a test).

    .venv/bin/python bench/model.py            # the figures in docs/MODEL.md
    .venv/bin/python bench/model.py --quick    # a smaller run

On the synthetic gridded tasks (``model.synthetic``, true graphs), one torch thread:

* fit: ``fit_dbn`` on ``episodes`` random-exploration episodes;
* predict one step: ``DBNModel.predict`` on a one-step episode (the latency of one query);
* predict batch: ``DBNModel.predict`` on 100 episodes x 100 steps;
* world-model step: ``DBNModel.predict_step`` for 256 rollouts (what CEM calls);
* plan: ``ValueIterationPlanner.plan`` (tables + value iteration), and one ``CEMPolicy.act``;
* success: the value-iteration policy on 200 numpy episodes.

Prints a table and writes JSON to bench/results/model.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from model.dbn import FitConfig, fit_dbn  # noqa: E402
from model.graph import CausalGraph, Variable  # noqa: E402
from model.memory import MemoryUnit  # noqa: E402
from model.planning import CEMConfig, CEMPlanner, ValueIterationPlanner  # noqa: E402
from model.planning_synthetic import run_grid_policy  # noqa: E402
from model.synthetic import GridTask, generate  # noqa: E402


def true_graph(task: GridTask) -> CausalGraph:
    units = [MemoryUnit(f"M{i}", "tool", tuple(float(x) for x in c), 0.5, "reward") for i, c in enumerate(task.events)]
    variables = [Variable("tool", "attribute", ("tool", "action"), 3), Variable("action", "action", ()),
                 Variable("reward", "reward", ("tool", "action", *(u.id for u in units)))]
    variables += [Variable(u.id, "memory", (u.id, "tool")) for u in units]
    return CausalGraph(variables, units, {})


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    """Smallest wall-clock time of ``repeats`` calls, in seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_task(name: str, task: GridTask, episodes: int, epochs: int, repeats: int) -> dict[str, Any]:
    data = generate(task, episodes, seed=0)
    config = FitConfig(seed=0, max_epochs=epochs)
    start = time.perf_counter()
    model = fit_dbn(data, true_graph(task), config)
    fit_s = time.perf_counter() - start
    test = generate(task, 200, seed=1)
    evaluation = model.evaluate(test)
    one = [{"observations": {"tool": test.episode(0).observations["tool"][:1]}, "actions": test.episode(0).actions[:1]}]
    rng = np.random.default_rng(0)
    batch = [{"observations": {"tool": rng.integers(0, 5, size=(101, 3)).astype(float)},
              "actions": rng.integers(0, 6, size=100)} for _ in range(100)]
    state = model.reset({"tool": np.array([2.0, 2.0, 2.0])}, copies=256)
    actions = rng.integers(0, 6, size=256)
    start = time.perf_counter()
    policy = ValueIterationPlanner().plan(model)
    plan_s = time.perf_counter() - start
    cem = CEMPlanner(CEMConfig()).plan(model)
    cem.reset()
    rollout = run_grid_policy(task, policy, 200, seed=7)
    return {
        "task": name,
        "episodes": episodes,
        "steps": data.n_steps,
        "fit_epochs": model.fit_report.epochs if model.fit_report else None,
        "fit_s": fit_s,
        "fit_ms_per_epoch": 1e3 * fit_s / max(1, model.fit_report.epochs if model.fit_report else 1),
        "predict_one_step_ms": 1e3 * best_of(lambda: model.predict(one), repeats),
        "predict_100x100_ms": 1e3 * best_of(lambda: model.predict(batch), max(1, repeats // 5)),
        "world_model_step_256_ms": 1e3 * best_of(lambda: model.predict_step(state, actions), repeats),
        "value_iteration_plan_ms": 1e3 * plan_s,
        "value_iteration_states": policy.mdp.n_states,
        "value_iteration_act_us": 1e6 * best_of(lambda: policy.act({"tool": np.array([1.0, 2.0, 3.0])}), repeats),
        "cem_act_ms": 1e3 * best_of(lambda: cem.act({"tool": np.array([1.0, 2.0, 3.0])}), max(1, repeats // 10)),
        "reward1_recall": evaluation.reward["1.0"].recall,
        "reward1_precision": evaluation.reward["1.0"].precision,
        "value_iteration_success": rollout.success_rate,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes, epochs and repeats")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "model.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    episodes, epochs, repeats = (100, 10, 5) if args.quick else (300, 30, 50)
    rows = [bench_task("painting", GridTask.painting(), episodes, epochs, repeats),
            bench_task("tire", GridTask.tire(), episodes, epochs, repeats)]
    columns = [("task", "{}"), ("steps", "{}"), ("fit_s", "{:.1f}"), ("fit_ms_per_epoch", "{:.0f}"),
               ("predict_one_step_ms", "{:.2f}"), ("predict_100x100_ms", "{:.1f}"),
               ("world_model_step_256_ms", "{:.2f}"), ("value_iteration_plan_ms", "{:.1f}"),
               ("value_iteration_act_us", "{:.0f}"), ("cem_act_ms", "{:.0f}"), ("reward1_recall", "{:.3f}"),
               ("reward1_precision", "{:.3f}"), ("value_iteration_success", "{:.3f}")]
    print(" | ".join(name for name, _ in columns))
    for row in rows:
        print(" | ".join("n/a" if row[name] is None else fmt.format(row[name]) for name, fmt in columns))
    doc = {
        "command": "python bench/model.py" + (" --quick" if args.quick else ""),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": 1,
                    "torch": torch.__version__, "python": platform.python_version()},
        "results": rows,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
