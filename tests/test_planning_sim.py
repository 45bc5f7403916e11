"""The fitted DBN + value iteration in the MuJoCo tasks, on every layout (the paper's 200 test episodes).

The causal graph here is the true one, built from each layout's geometry (a memory unit
on each bucket / nut cell), so these tests measure the model and the planner alone;
``tests/test_demo.py`` runs the whole pipeline with discovered graphs.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.dbn import DBNModel, FitConfig, fit_dbn
from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit
from model.planning import ValueIterationPlanner
from simulator.collect import collect_dataset
from simulator.rollout import run_policy
from simulator.tasks import TASKS

pytestmark = pytest.mark.slow

EXPLORATION = {"painting": 200, "tire": 300}
"""Random exploration episodes per layout (the tire's reward needs four visits first, so it is rarer)."""
REQUIRED = {"painting": 0.99, "tire": 0.95}
FIT = FitConfig(seed=0, max_epochs=30)


def true_graph(task: str, layout: int) -> CausalGraph:
    """Memory units on the layout's hidden-cause cells, feeding the reward (centres from the env's geometry)."""
    info = TASKS[task]
    env = info.make(layout)
    try:
        base = env.unwrapped
        spec = info.layouts[layout].spec
        cells = [spec.bucket] if task == "painting" else list(spec.nuts)  # type: ignore[union-attr]
        centres = [tuple(float(x) for x in base.cell_center(c)) for c in cells]  # type: ignore[attr-defined]
        radius = 0.4 * float(base.pitch)  # type: ignore[attr-defined]
    finally:
        env.close()
    name = info.attribute
    units = [MemoryUnit(f"M{i}", name, c, radius, "reward") for i, c in enumerate(centres)]
    variables = [Variable(name, "attribute", (name, "action"), info.dim), Variable("action", "action", ()),
                 Variable("reward", "reward", (name, "action", *(u.id for u in units)))]
    variables += [Variable(u.id, "memory", (u.id, name)) for u in units]
    return CausalGraph(variables, units, {})


def fitted(task: str, layout: int, memory: bool = True) -> DBNModel:
    torch.set_num_threads(1)
    data = collect_dataset(task, EXPLORATION[task], layout, seed=layout)
    assert data.rewards.sum() >= 5, "too few successes in the exploration data to learn from"
    graph = true_graph(task, layout)
    if not memory:
        graph = CausalGraph([v for v in graph.variables if v.kind != "memory"], [], {})
        graph.variables = [Variable(v.id, v.kind, tuple(p for p in v.parents if not p.startswith("M")), v.dim)
                           for v in graph.variables]
    return fit_dbn(data, graph, FIT)


@pytest.mark.parametrize(("task", "layout"), [(t, k) for t in ("painting", "tire") for k in range(5)])
def test_value_iteration_solves_every_layout(task: str, layout: int) -> None:
    model = fitted(task, layout)
    policy = ValueIterationPlanner().plan(model)
    summary = run_policy(task, layout, policy, episodes=200, seed=100 + layout)
    assert summary.success_rate >= REQUIRED[task]
    # every success takes a short route (random exploration needs ~90 steps when it succeeds at all)
    assert np.mean([e.length for e in summary.episodes if e.success]) < 25


def test_the_markov_model_fails_in_the_simulator() -> None:
    """Ablation: the same data and planner without memory units rarely paint."""
    policy = ValueIterationPlanner().plan(fitted("painting", 0, memory=False))
    summary = run_policy("painting", 0, policy, episodes=40, seed=5)
    assert summary.success_rate < 0.3
