"""Run a :class:`~model.planning.Policy` in a synthetic grid task (numpy; no simulator).

The rules are those of :func:`model.synthetic.generate` (a test replays generated
episodes through :func:`run_grid_policy` and checks both agree): the tool moves one
cell per action and stays put at the walls; ``painting`` pays ``+1`` and ends when
``+x`` is pushed from the ``x = nx - 1`` face after the bucket cell was visited;
``tire`` pays ``+1`` and ends on arriving at the hub after all four nut cells were
visited. The policy sees ``{"tool": (3,) float array}`` (plus ``"ball"`` with the
distractor option), with Gaussian noise when ``options.noise`` is set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.planning import Policy
from model.synthetic import MOVES, GridTask, SyntheticOptions


@dataclass(frozen=True)
class GridRolloutSummary:
    """Outcome of running a policy for some episodes."""

    episodes: int
    success: list[bool]
    """Per episode: whether it received the task's ``+1`` (which ends it)."""
    lengths: list[int]
    """Steps per episode."""
    actions: list[list[int]]
    """The actions taken, per episode."""

    @property
    def successes(self) -> int:
        return sum(self.success)

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths)) if self.lengths else 0.0


def run_grid_policy(task: GridTask, policy: Policy, episodes: int, seed: int = 0,
                    options: SyntheticOptions | None = None) -> GridRolloutSummary:
    """Run ``policy`` for ``episodes`` episodes of ``task``; start cells are drawn from ``seed``."""
    options = options or SyntheticOptions()
    rng = np.random.default_rng(seed)
    shape = np.array(task.shape, dtype=np.int64)
    events = np.array(task.events, dtype=np.int64)
    hub = np.array(task.hub, dtype=np.int64)
    outcomes: list[bool] = []
    lengths: list[int] = []
    all_actions: list[list[int]] = []
    for _ in range(episodes):
        pos = rng.integers(0, shape, size=3) if task.start is None else np.array(task.start, dtype=np.int64)
        ball = rng.integers(0, shape, size=3)
        visited = np.zeros(len(events), dtype=bool)
        policy.reset()
        taken: list[int] = []
        success = False
        for _t in range(task.horizon):
            observation = {"tool": pos.astype(np.float64) + _noise(rng, options)}
            if options.distractor:
                observation["ball"] = ball.astype(np.float64) + _noise(rng, options)
            action = int(policy.act(observation))
            if not 0 <= action < len(MOVES):
                raise ValueError(f"the policy chose action {action}, outside [0, {len(MOVES)})")
            taken.append(action)
            visited |= (pos[None, :] == events).all(axis=1)
            target = pos + MOVES[action]
            nxt = target if ((target >= 0) & (target < shape)).all() else pos
            if task.kind == "painting":
                success = bool(pos[0] == shape[0] - 1 and action == 0 and visited[0])
            else:
                success = bool((nxt == hub).all() and visited.all())
            pos = nxt
            if options.distractor:
                step = ball + MOVES[rng.integers(0, len(MOVES))]
                ball = step if ((step >= 0) & (step < shape)).all() else ball
            if success:
                break
        outcomes.append(success)
        lengths.append(len(taken))
        all_actions.append(taken)
    return GridRolloutSummary(episodes, outcomes, lengths, all_actions)


def _noise(rng: np.random.Generator, options: SyntheticOptions) -> np.ndarray:
    return rng.normal(0.0, options.noise, size=3) if options.noise > 0 else np.zeros(3)
