"""Helpers shared by the simulator tests: cell-graph paths and env construction."""

from __future__ import annotations

from collections import deque

import gymnasium as gym

from simulator.base import Cell
from simulator.tasks import TASKS

CASES = [(task, layout) for task in sorted(TASKS) for layout in range(len(TASKS[task].layouts))]
"""Every (task, layout) pair, for parametrisation."""


def make_env(task: str, layout: int = 0, render_mode: str | None = None) -> gym.Env:
    return TASKS[task].make(layout, render_mode=render_mode)


def cell_path(task: str, layout: int, start: Cell, goal: Cell, avoid: frozenset[Cell] = frozenset()) -> list[int]:
    """Shortest actions from ``start`` to ``goal`` through the layout's cell graph, never entering ``avoid``."""
    spec, shape = TASKS[task].layouts[layout].spec, grid_shape(task)
    parent: dict[Cell, tuple[Cell, int] | None] = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            actions = []
            while parent[cell] is not None:
                cell, action = parent[cell]  # type: ignore[misc]
                actions.append(action)
            return actions[::-1]
        for action in range(6):
            nxt, _ = spec.transition(cell, action, shape)
            if nxt not in parent and nxt not in avoid:
                parent[nxt] = (cell, action)
                queue.append(nxt)
    raise AssertionError(f"no path from {start} to {goal}")


def grid_shape(task: str) -> Cell:
    env = make_env(task)
    try:
        return env.unwrapped.shape  # type: ignore[attr-defined, no-any-return]
    finally:
        env.close()
