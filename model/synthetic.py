"""Synthetic gridded tasks with delayed rewards, for examples, tests and benchmarks.

A tool moves on a 3-D grid of cells (cell units, integer coordinates) with six
actions (±x, ±y, ±z); a move out of the grid leaves it in place. Exploration is a
uniformly random policy. Two tasks, as in the paper:

* ``painting``: visiting the bucket cell loads the brush (hidden). Pushing ``+x`` from
  the ``x = nx - 1`` face presses the brush on the canvas: ``+1`` and the episode ends
  when loaded, ``0`` otherwise.
* ``tire``: visiting each of four nut cells loosens that nut (hidden). Arriving at
  the hub cell once all four are loose pays ``+1`` and ends the episode.

Options add the difficulties discovery must survive: Gaussian observation
noise (continuous data), a distractor object that random-walks, a reward that is
pure noise, and a bucket placed where exploration seldom goes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from model.data import ActionSpace, AttributeSpec, Dataset
from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit

MOVES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64)
"""Action index -> cell displacement: +x, -x, +y, -y, +z, -z."""


@dataclass(frozen=True)
class GridTask:
    """Geometry of a gridded task; ``events`` are the cells whose visits matter."""

    kind: Literal["painting", "tire"] = "painting"
    shape: tuple[int, int, int] = (5, 5, 5)
    """Cells along x, y, z."""
    events: tuple[tuple[int, int, int], ...] = ((1, 3, 2),)
    """Painting: the bucket cell. Tire: the four nut cells."""
    hub: tuple[int, int, int] = (2, 2, 0)
    """Tire only: the wheel centre."""
    start: tuple[int, int, int] | None = None
    """Fixed start cell; ``None`` draws a uniform random cell per episode."""
    horizon: int = 100
    """Steps per episode (fewer when the task succeeds)."""

    @staticmethod
    def painting(bucket: tuple[int, int, int] = (1, 3, 2), shape: tuple[int, int, int] = (5, 5, 5)) -> GridTask:
        return GridTask("painting", shape, (bucket,))

    @staticmethod
    def tire(
        nuts: tuple[tuple[int, int, int], ...] = ((1, 1, 0), (1, 3, 0), (3, 1, 0), (3, 3, 0)),
        hub: tuple[int, int, int] = (2, 2, 0),
        shape: tuple[int, int, int] = (5, 5, 2),
    ) -> GridTask:
        return GridTask("tire", shape, nuts, hub)


@dataclass
class SyntheticOptions:
    noise: float = 0.0
    """Std of Gaussian noise added to every observed coordinate (cell units)."""
    distractor: bool = False
    """Add a second object, ``ball``, that random-walks independently."""
    noise_reward: float | None = None
    """If set, replace the reward by i.i.d. Bernoulli(p) noise (and never end early)."""
    rng_extra: dict[str, float] = field(default_factory=dict)


def generate(
    task: GridTask, episodes: int, seed: int = 0, options: SyntheticOptions | None = None, name: str | None = None
) -> Dataset:
    """Random-exploration episodes of ``task`` as a :class:`Dataset` (attribute ``tool``)."""
    options = options or SyntheticOptions()
    rng = np.random.default_rng(seed)
    shape = np.array(task.shape, dtype=np.int64)
    horizon = task.horizon
    L = episodes
    # Vectorised over episodes: positions (L, H+1, 3), actions (L, H), rewards (L, H).
    pos = np.zeros((L, horizon + 1, 3), dtype=np.int64)
    if task.start is None:
        pos[:, 0] = rng.integers(0, shape, size=(L, 3))
    else:
        pos[:, 0] = np.array(task.start)
    actions = rng.integers(0, 6, size=(L, horizon))
    rewards = np.zeros((L, horizon), dtype=np.float64)
    lengths = np.full(L, horizon, dtype=np.int64)
    alive = np.ones(L, dtype=bool)
    events = np.array(task.events, dtype=np.int64)  # (E, 3)
    visited = np.zeros((L, len(events)), dtype=bool)
    hub = np.array(task.hub, dtype=np.int64)
    for t in range(horizon):
        here = pos[:, t]
        visited |= (here[:, None, :] == events[None]).all(axis=2)
        target = here + MOVES[actions[:, t]]
        inside = np.asarray(((target >= 0) & (target < shape)).all(axis=1))
        nxt = np.where(inside[:, None], target, here)
        pos[:, t + 1] = nxt
        if task.kind == "painting":
            pressing = (here[:, 0] == shape[0] - 1) & (actions[:, t] == 0)
            success = pressing & visited[:, 0]
        else:
            success = (nxt == hub).all(axis=1) & visited.all(axis=1)
        if options.noise_reward is None:
            rewards[:, t] = np.where(alive & success, 1.0, 0.0)
            ended = alive & success
            lengths[ended] = t + 1
            alive &= ~success
    if options.noise_reward is not None:
        rewards = (rng.random((L, horizon)) < options.noise_reward).astype(np.float64)
    obs = pos.astype(np.float64)
    if options.noise > 0:
        obs = obs + rng.normal(0.0, options.noise, size=obs.shape)
    attributes = [AttributeSpec("tool", 3)]
    flat_obs = {"tool": np.concatenate([obs[i, : lengths[i] + 1] for i in range(L)])}
    if options.distractor:
        ball = np.zeros((L, horizon + 1, 3), dtype=np.int64)
        ball[:, 0] = rng.integers(0, shape, size=(L, 3))
        ball_moves = rng.integers(0, 6, size=(L, horizon))
        for t in range(horizon):
            target = ball[:, t] + MOVES[ball_moves[:, t]]
            inside = np.asarray(((target >= 0) & (target < shape)).all(axis=1))
            ball[:, t + 1] = np.where(inside[:, None], target, ball[:, t])
        ball_obs = ball.astype(np.float64)
        if options.noise > 0:
            ball_obs = ball_obs + rng.normal(0.0, options.noise, size=ball_obs.shape)
        attributes.append(AttributeSpec("ball", 3))
        flat_obs["ball"] = np.concatenate([ball_obs[i, : lengths[i] + 1] for i in range(L)])
    return Dataset(
        name=name or f"synthetic-{task.kind}",
        attributes=tuple(attributes),
        action_space=ActionSpace("discrete", n=6),
        observations=flat_obs,
        actions=np.concatenate([actions[i, : lengths[i]] for i in range(L)]).astype(np.int64),
        rewards=np.concatenate([rewards[i, : lengths[i]] for i in range(L)]),
        episode_lengths=lengths,
    )


def true_graph(task: GridTask, memory: bool = True, radius: float = 0.5) -> CausalGraph:
    """The ground-truth causal graph of a gridded task: one latch per event cell (radius in
    cells), all feeding the reward; ``memory=False`` gives the Markov graph of the ablation."""
    units = [MemoryUnit(f"M{i}", "tool", tuple(float(x) for x in cell), radius, "reward")
             for i, cell in enumerate(task.events)] if memory else []
    ids = tuple(u.id for u in units)
    variables = [Variable("tool", "attribute", ("tool", "action"), 3), Variable("action", "action", ()),
                 Variable("reward", "reward", ("tool", "action", *ids))]
    variables += [Variable(u.id, "memory", (u.id, "tool")) for u in units]
    return CausalGraph(variables, units, {})
