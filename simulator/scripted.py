"""Scripted optimal policies: shortest paths through the true geometry of each layout.

The policy reads its cell from the observed tip position, keeps track of the hidden
state its own visits have caused (it knows where the bucket and nuts are), and takes
the first action of a shortest action sequence to success, found by breadth-first
search over ``(cell, hidden state)`` with the layout's cell-level ``transition``::

    painting: (cell, loaded)            goal: press the canvas while loaded
    tire:     (cell, 4 loose bits)      goal: arrive at the hub with all four loose

It is a test oracle and a demonstration, not a learner.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

import numpy as np

from simulator.base import Cell
from simulator.painting import PaintingLayout
from simulator.tasks import get_task
from simulator.tire import TireLayout

State = tuple[Cell, tuple[bool, ...]]


def successor(spec: PaintingLayout | TireLayout, shape: Cell, state: State, action: int) -> tuple[State, bool]:
    """The next ``(cell, hidden)`` and whether the step completes the task."""
    cell, hidden = state
    nxt, blocker = spec.transition(cell, action, shape)
    if isinstance(spec, PaintingLayout):
        (loaded,) = hidden
        done = blocker == "canvas" and loaded
        return (nxt, (loaded or nxt == spec.bucket,)), done
    loose = tuple(h or nxt == nut for h, nut in zip(hidden, spec.nuts, strict=True))
    return (nxt, loose), nxt == spec.hub and all(loose)


def shortest_plan(spec: PaintingLayout | TireLayout, shape: Cell, state: State, n_actions: int = 6) -> list[int]:
    """A shortest action sequence from ``state`` to success (breadth-first search)."""
    parent: dict[State, tuple[State, int] | None] = {state: None}
    queue = deque([state])
    while queue:
        current = queue.popleft()
        for action in range(n_actions):
            nxt, done = successor(spec, shape, current, action)
            if done:
                plan = [action]
                node = current
                while parent[node] is not None:
                    node, a = parent[node]  # type: ignore[misc]
                    plan.append(a)
                return plan[::-1]
            if nxt not in parent:
                parent[nxt] = (current, action)
                queue.append(nxt)
    raise ValueError(f"no way to succeed from {state}")


class ScriptedPolicy:
    """Optimal policy for one task and layout (uses the true geometry)."""

    def __init__(self, task: str, layout: int) -> None:
        info = get_task(task)
        self.attribute = info.attribute
        self.spec = info.layouts[info.check_layout(layout)].spec
        env = info.make(layout).unwrapped
        try:
            self.origin = np.array(env.origin)  # type: ignore[attr-defined]
            self.pitch = float(env.pitch)  # type: ignore[attr-defined]
            self.shape: Cell = tuple(env.shape)  # type: ignore[attr-defined]
        finally:
            env.close()
        self.hidden: tuple[bool, ...] = ()
        self._next: dict[State, int] = {}
        """Memo: the first action of a shortest plan from a state (the geometry never changes)."""
        self.reset()

    def reset(self) -> None:
        self.hidden = (False,) if isinstance(self.spec, PaintingLayout) else (False,) * len(self.spec.nuts)

    def cell_of(self, position: np.ndarray) -> Cell:
        """The grid cell nearest to a tip position."""
        index = np.rint((np.asarray(position, dtype=np.float64) - self.origin) / self.pitch).astype(np.int64)
        return (int(index[0]), int(index[1]), int(index[2]))

    def observe(self, observation: Mapping[str, np.ndarray]) -> State:
        """Track the true hidden state through ``observation``; returns the state ``(cell, hidden)``."""
        cell = self.cell_of(observation[self.attribute])
        if isinstance(self.spec, PaintingLayout):
            self.hidden = (self.hidden[0] or cell == self.spec.bucket,)
        else:
            self.hidden = tuple(h or cell == nut for h, nut in zip(self.hidden, self.spec.nuts, strict=True))
        return (cell, self.hidden)

    def act(self, observation: Mapping[str, np.ndarray]) -> int:
        start = self.observe(observation)
        if start not in self._next:
            # Every suffix of a shortest plan is a shortest plan: remember the whole path.
            state = start
            for action in shortest_plan(self.spec, self.shape, start):
                self._next[state] = action
                state, _ = successor(self.spec, self.shape, state, action)
        return self._next[start]
