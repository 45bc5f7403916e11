"""Planning on the synthetic grid tasks (numpy rollouts): value iteration, CEM, the world-model protocol."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from model.data import Episode
from model.dbn import DBNModel, FitConfig, fit_dbn
from model.errors import ConfigError
from model.planning import (
    CEMConfig,
    CEMPlanner,
    Policy,
    StepPrediction,
    TabularModel,
    ValueIterationConfig,
    ValueIterationPlanner,
    imagined_returns,
    imagined_rollout,
    value_iteration,
)
from model.planning_grid import AttributeGrid, CellLookup
from model.planning_synthetic import run_grid_policy
from model.synthetic import MOVES, GridTask, generate, true_graph

FAST = FitConfig(seed=0, max_epochs=30)


class RandomPolicy:
    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> int:
        return int(self.rng.integers(6))


@pytest.fixture(scope="module")
def painting_models() -> tuple[GridTask, DBNModel, DBNModel]:
    torch.set_num_threads(1)
    task = GridTask.painting()
    data = generate(task, 300, seed=0)
    return task, fit_dbn(data, true_graph(task), FAST), fit_dbn(data, true_graph(task, memory=False), FAST)


@pytest.fixture(scope="module")
def small_painting() -> tuple[GridTask, DBNModel]:
    torch.set_num_threads(1)
    task = GridTask.painting(shape=(3, 3, 3), bucket=(0, 2, 1))
    return task, fit_dbn(generate(task, 200, seed=0), true_graph(task), FAST)


# -- value iteration ---------------------------------------------------------------------------------
def test_value_iteration_paints_in_every_episode(painting_models) -> None:
    task, model, _ = painting_models
    policy = ValueIterationPlanner().plan(model)
    assert isinstance(policy, Policy)
    assert policy.mdp.n_states == 125 * 2
    result = run_grid_policy(task, policy, 200, seed=7)
    assert result.success_rate >= 0.99
    assert result.mean_length < 15  # a shortest route: bucket, then the canvas (random exploration: ~90)


def test_markov_model_plans_much_worse(painting_models) -> None:
    """The paper's ablation: without the memory unit the planner cannot know when pressing pays."""
    task, model, markov = painting_models
    with_memory = run_grid_policy(task, ValueIterationPlanner().plan(model), 100, seed=8).success_rate
    without = run_grid_policy(task, ValueIterationPlanner().plan(markov), 100, seed=8).success_rate
    assert without < 0.3
    assert with_memory - without > 0.6


def test_value_iteration_removes_the_tire() -> None:
    task = GridTask.tire()
    model = fit_dbn(generate(task, 300, seed=0), true_graph(task), FAST)
    policy = ValueIterationPlanner().plan(model)
    assert policy.mdp.n_states == 50 * 16
    result = run_grid_policy(task, policy, 200, seed=7)
    assert result.success_rate >= 0.95


def test_policy_tracks_its_memory_online(painting_models) -> None:
    task, model, _ = painting_models
    policy = ValueIterationPlanner().plan(model)
    policy.reset()
    assert policy.memory == {"M0": 0}
    bucket = np.array(task.events[0], dtype=np.float64)
    first = policy.act({"tool": bucket + [0.0, 0.0, 1.0]})
    assert first == 5 and policy.memory == {"M0": 0}  # -z, down into the bucket
    policy.act({"tool": bucket + 0.02})  # noisy observation, still inside the ball
    assert policy.memory == {"M0": 1}
    assert policy.act({"tool": np.array([4.0, 1.0, 1.0])}) == 0  # loaded, on the canvas face: press
    policy.reset()
    assert policy.memory == {"M0": 0}
    assert policy.act({"tool": np.array([4.0, 1.0, 1.0])}) != 0  # not loaded: pressing would not pay


def test_value_iteration_equals_brute_force_on_a_small_mdp() -> None:
    """Finite-horizon VI vs exhaustive search over action sequences (deterministic moves, stochastic ends)."""
    rng = np.random.default_rng(0)
    n_states, n_actions, horizon, discount = 5, 2, 8, 0.9
    mdp = TabularModel(
        attributes=["x"],
        lookup=CellLookup([AttributeGrid((0.0,), (1.0,))], np.arange(n_states).reshape(-1, 1)),
        memory_values=np.zeros((1, 0), dtype=np.int8),
        next_state=rng.integers(0, n_states, size=(n_states, n_actions)),
        reward=rng.random((n_states, n_actions)),
        p_end=rng.random((n_states, n_actions)) * 0.5,
    )
    q, sweeps = value_iteration(mdp, ValueIterationConfig(discount=discount, horizon=horizon, tolerance=0.0))
    assert sweeps == horizon

    def sequence_value(s: int, seq: tuple[int, ...]) -> float:
        total, alive = 0.0, 1.0
        for t, a in enumerate(seq):
            total += alive * discount ** t * mdp.reward[s, a]
            alive *= 1.0 - mdp.p_end[s, a]
            s = int(mdp.next_state[s, a])
        return total

    for s in range(n_states):
        best = max(sequence_value(s, seq) for seq in itertools.product(range(n_actions), repeat=horizon))
        assert q[s].max() == pytest.approx(best, rel=1e-12)


def test_options_are_checked(painting_models) -> None:
    _, model, _ = painting_models
    with pytest.raises(ConfigError, match="max_states"):
        ValueIterationPlanner(ValueIterationConfig(max_states=100)).plan(model)
    with pytest.raises(ConfigError, match="elites"):
        CEMConfig(samples=4, elites=5)


def test_without_terminal_rewards_the_policy_keeps_collecting(small_painting) -> None:
    """``terminal_on_reward=False``: a press is worth repeating, so the value of a loaded press exceeds 1."""
    _, model = small_painting
    ends = ValueIterationPlanner(ValueIterationConfig(terminal_on_reward=True)).plan(model)
    goes_on = ValueIterationPlanner(ValueIterationConfig(terminal_on_reward=False, discount=0.5)).plan(model)
    assert ends.q.max() == pytest.approx(1.0, abs=0.02)
    assert goes_on.q.max() == pytest.approx(2.0, abs=0.05)  # 1 + 0.5 + 0.25 + ... pressing forever


# -- CEM and the world-model protocol ----------------------------------------------------------------
@dataclass
class _GridState:
    pos: np.ndarray
    """(n, 3) current cells."""
    visited: np.ndarray
    """(n, E) event cells visited before now."""


class ExactGridWorldModel:
    """The true dynamics of a painting grid task behind the WorldModel protocol (a stand-in for a baseline)."""

    n_actions = 6

    def __init__(self, task: GridTask) -> None:
        self.task = task
        self.events = np.array(task.events)
        self.shape = np.array(task.shape)

    def reset(self, observation: Mapping[str, np.ndarray], copies: int = 1) -> _GridState:
        pos = np.repeat(np.rint(observation["tool"]).astype(np.int64).reshape(1, 3), copies, axis=0)
        return _GridState(pos, np.zeros((copies, len(self.events)), dtype=bool))

    def tile(self, state: _GridState, copies: int) -> _GridState:
        return _GridState(np.repeat(state.pos, copies, axis=0), np.repeat(state.visited, copies, axis=0))

    def predict_step(self, state: _GridState, actions: np.ndarray) -> StepPrediction:
        seen = state.visited | (state.pos[:, None, :] == self.events[None]).all(axis=2)
        target = state.pos + MOVES[actions]
        inside = ((target >= 0) & (target < self.shape)).all(axis=1)
        nxt = np.where(inside[:, None], target, state.pos)
        paid = (state.pos[:, 0] == self.shape[0] - 1) & (actions == 0) & seen[:, 0]
        probs = np.stack([1.0 - paid, paid.astype(float)], axis=1)
        return StepPrediction(np.array([0.0, 1.0]), probs, {"tool": nxt.astype(np.float64)})

    def advance(self, state: _GridState, actions: np.ndarray,
                next_observations: Mapping[str, np.ndarray]) -> _GridState:
        seen = state.visited | (state.pos[:, None, :] == self.events[None]).all(axis=2)
        return _GridState(np.rint(next_observations["tool"]).astype(np.int64).reshape(-1, 3), seen)


CEM = CEMConfig(horizon=8, samples=128, elites=16, iterations=3, seed=0)


class _CoinModel:
    """Action 0 pays 1 with probability 0.5, action 1 with 0.2, others never; no state."""

    n_actions = 3

    def predict_step(self, state: None, actions: np.ndarray) -> StepPrediction:
        p = np.array([0.5, 0.2, 0.0])[actions]
        return StepPrediction(np.array([0.0, 1.0]), np.stack([1 - p, p], axis=1), {"tool": np.zeros((len(p), 3))})

    def advance(self, state: None, actions: np.ndarray, next_observations: Mapping[str, np.ndarray]) -> None:
        return None


@pytest.mark.parametrize("terminal", [True, False])
def test_imagined_rollout_by_hand(terminal: bool) -> None:
    sequences = np.array([[0, 0], [2, 1], [1, 0]])
    returns, positive = imagined_rollout(_CoinModel(), None, sequences, 0.9, terminal)  # type: ignore[arg-type]
    np.testing.assert_allclose(positive, [[0.5, 0.5], [0.0, 0.2], [0.2, 0.5]])
    # step 1 counts only if step 0 did not pay and end the episode (terminal)
    survive = np.array([0.5, 1.0, 0.8]) if terminal else np.ones(3)
    np.testing.assert_allclose(returns, positive[:, 0] + 0.9 * survive * positive[:, 1])
    np.testing.assert_array_equal(imagined_returns(_CoinModel(), None, sequences, 0.9, terminal),  # type: ignore[arg-type]
                                  returns)


@pytest.mark.parametrize("which", ["dbn", "exact"])
def test_cem_plans_with_any_world_model(which: str, small_painting) -> None:
    task, model = small_painting
    world = model if which == "dbn" else ExactGridWorldModel(task)
    cem = run_grid_policy(task, CEMPlanner(CEM).plan(world), 20, seed=3)
    optimal = run_grid_policy(task, ValueIterationPlanner().plan(model), 20, seed=3)
    random = run_grid_policy(task, RandomPolicy(0), 20, seed=3)
    assert optimal.success_rate == 1.0
    assert cem.success_rate >= 0.9
    assert cem.mean_length <= 2.0 * optimal.mean_length
    assert cem.mean_length < 0.5 * random.mean_length


def test_cem_is_seeded(small_painting) -> None:
    task, model = small_painting
    config = CEMConfig(horizon=4, samples=16, elites=4, iterations=2, seed=1)
    short = replace(task, horizon=10)
    a = run_grid_policy(short, CEMPlanner(config).plan(model), 3, seed=0)
    b = run_grid_policy(short, CEMPlanner(config).plan(model), 3, seed=0)
    c = run_grid_policy(short, CEMPlanner(replace(config, seed=2)).plan(model), 3, seed=0)
    assert a.actions == b.actions
    assert a.actions != c.actions


# -- the numpy rollout is the generator's task -----------------------------------------------------
class Replay:
    """Replays one episode's actions, checking each observation against the recorded one."""

    def __init__(self, episode: Episode) -> None:
        self.episode = episode
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def act(self, observation: dict[str, np.ndarray]) -> int:
        np.testing.assert_array_equal(observation["tool"], self.episode.observations["tool"][self.t])
        self.t += 1
        return int(self.episode.actions[self.t - 1])


@pytest.mark.parametrize("task", [GridTask.painting(), GridTask.tire()], ids=["painting", "tire"])
def test_grid_rollout_replays_generated_episodes(task: GridTask) -> None:
    """Replaying the actions of generated episodes from their start gives the same rewards and lengths."""
    data = generate(task, 200, seed=2)
    assert data.rewards.sum() > 0
    for i in range(data.n_episodes):
        ep = data.episode(i)
        start = tuple(int(v) for v in ep.observations["tool"][0])
        fixed = GridTask(task.kind, task.shape, task.events, task.hub, start, task.horizon)
        result = run_grid_policy(fixed, Replay(ep), 1, seed=0)
        assert result.lengths == [ep.length]
        assert result.successes == int(ep.rewards.sum())
