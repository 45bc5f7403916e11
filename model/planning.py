"""Planning with a learned model: policies, planners and the world-model protocol.

* :class:`Policy` -- what a simulator or a rollout runs: ``reset()`` at the start of an
  episode, then ``act(observation) -> action index`` once per step.
* :class:`Planner` -- ``plan(model) -> Policy``.
* :class:`ValueIterationPlanner` -- the paper's planner ("the learned model was then
  used by the value iteration algorithm to return a policy"): tabular value
  iteration over the cells the data reveals x the memory units' joint values,
  with transitions and rewards from a fitted :class:`~model.dbn.DBNModel`.
* :class:`CEMPlanner` -- model-predictive control by the cross-entropy method over
  imagined rollouts; it needs only a :class:`WorldModel`, so recurrent or attention
  baselines plug into it as well as the DBN.

Value iteration, with ``s = (cell, m)``, ``a`` an action and ``p_end`` the chance the
step ends the episode (a positive reward, when ``terminal_on_reward``)::

    Q(s, a) = E[r | s, a] + discount * (1 - p_end(s, a)) * V(s'(s, a)),   V(s) = max_a Q(s, a)

where ``s'`` is the predicted next-observation mean snapped to the nearest known
cell and ``m' = m OR (cell in ball)`` per memory unit (the latch).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from model.errors import ConfigError, ModelError, check_options
from model.planning_grid import CellLookup
from model.progress import ProgressCallback, silent

if TYPE_CHECKING:
    from model.dbn import DBNModel


# -- protocols -------------------------------------------------------------------------------------
@runtime_checkable
class Policy(Protocol):
    """Chooses discrete actions from observations ``{attribute: (dim,) array}``."""

    def reset(self) -> None:
        """Forget the episode so far (call before the first ``act`` of each episode)."""

    def act(self, observation: dict[str, np.ndarray]) -> int:
        """The action to take at this observation."""
        ...


class Planner(Protocol):
    def plan(self, model: DBNModel) -> Policy:
        """A policy for the task the model describes."""
        ...


@dataclass(frozen=True)
class StepPrediction:
    """What a world model predicts for one step of ``n`` rollouts."""

    reward_support: np.ndarray
    """``(K,)`` reward values (empty when the reward is continuous)."""
    reward_probs: np.ndarray
    """``(n, K)`` probability of each reward value."""
    next_observations: dict[str, np.ndarray]
    """Per attribute ``(n, dim)``: the predicted next observation (mean or most likely)."""
    reward_mean: np.ndarray | None = None
    """``(n,)`` expected reward for a continuous reward (else computed from the support)."""
    reward_positive: np.ndarray | None = None
    """``(n,)`` probability of a positive reward for a continuous reward (else from the support)."""

    def expected_reward(self) -> np.ndarray:
        if self.reward_mean is not None:
            return np.asarray(self.reward_mean, dtype=np.float64)
        return np.asarray(self.reward_probs, dtype=np.float64) @ np.asarray(self.reward_support, dtype=np.float64)

    def positive_probability(self) -> np.ndarray:
        """Probability that the step pays a positive reward (and so, in these tasks, ends the episode)."""
        if self.reward_positive is not None:
            return np.asarray(self.reward_positive, dtype=np.float64)
        positive = np.asarray(self.reward_support, dtype=np.float64) > 0
        return np.asarray(self.reward_probs, dtype=np.float64)[:, positive].sum(axis=1)


class WorldModel(Protocol):
    """A predictive model a sampling planner can roll out (the DBN, or an LSTM/GRU/Transformer baseline).

    A *state* is the model's opaque summary of ``n`` rollouts' histories (the DBN: the
    current observation and the latch values; a recurrent model: its hidden state
    and the current observation). Arrays are batched over rollouts.
    """

    @property
    def n_actions(self) -> int: ...

    def reset(self, observation: Mapping[str, np.ndarray], copies: int = 1) -> Any:
        """State of ``copies`` rollouts that start an episode at ``observation`` (``{attr: (dim,)}``)."""
        ...

    def tile(self, state: Any, copies: int) -> Any:
        """Every rollout of ``state`` repeated ``copies`` times, rollout-major (``i * copies + j``)."""
        ...

    def predict_step(self, state: Any, actions: np.ndarray) -> StepPrediction:
        """Given each rollout's history and a candidate action ``actions[i]``: reward distribution and next
        observation."""
        ...

    def advance(self, state: Any, actions: np.ndarray, next_observations: Mapping[str, np.ndarray]) -> Any:
        """The state after taking ``actions`` and seeing ``next_observations`` (real or imagined)."""
        ...


# -- value iteration -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ValueIterationConfig:
    """Options of :class:`ValueIterationPlanner`."""

    discount: float = 0.95
    """Discount factor per step."""
    horizon: int = 200
    """Most value-iteration sweeps (the planning horizon); stops earlier once values settle."""
    tolerance: float = 1e-6
    """Stop sweeping when no value changes by more than this."""
    terminal_on_reward: bool = True
    """A positive reward ends the episode (as success does in the painting and tire tasks)."""
    max_states: int = 200_000
    """Refuse state spaces (cells x memory values) larger than this; use :class:`CEMPlanner` instead."""
    batch_size: int = 65_536
    """State-action pairs per model call while building the tables."""


@dataclass
class TabularModel:
    """The finite MDP value iteration solves: ``S = cells x memory values``, state ``s = cell * M + m``."""

    attributes: list[str]
    """Attributes that make up a cell (those the reward and the memory units depend on)."""
    lookup: CellLookup
    """The known cells of those attributes."""
    memory_values: np.ndarray
    """``(n_memory_states, K)`` int8: every joint value of the memory units."""
    next_state: np.ndarray
    """``(S, A)`` int64 successor state."""
    reward: np.ndarray
    """``(S, A)`` expected reward."""
    p_end: np.ndarray
    """``(S, A)`` probability the step ends the episode."""

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])


def relevant_attributes(model: DBNModel) -> list[str]:
    """Attributes the reward depends on, directly, through memory units or through their own dynamics."""
    graph = model.graph
    kinds = {v.id: v.kind for v in graph.variables}
    watched = {u.id: u.attribute for u in graph.memory_units}
    needed: set[str] = set()
    frontier = list(graph.parents("reward"))
    while frontier:
        var = frontier.pop()
        if var in needed:
            continue
        needed.add(var)
        if kinds.get(var) == "attribute":
            frontier.extend(graph.parents(var))
        elif kinds.get(var) == "memory":
            frontier.append(watched[var])
    order = [a.name for a in model.attributes]
    names = [a for a in order if a in needed]
    return names or order[:1]


def build_tabular_model(model: DBNModel, config: ValueIterationConfig,
                        progress: ProgressCallback = silent) -> TabularModel:
    """Enumerate ``cells x memory values x actions`` and query the fitted model for each."""
    names = relevant_attributes(model)
    grids = [model.grid.attributes[n] for n in names]
    lookup = CellLookup(grids, model.grid.project(names))
    k = len(model.memory_units)
    if k > 20:
        raise ConfigError(f"{k} memory units make 2^{k} memory states; use CEMPlanner", field="planner")
    mem = np.array(list(itertools.product([0, 1], repeat=k)), dtype=np.int8).reshape(2 ** k, k)
    n_cells, n_mem, n_act = len(lookup), mem.shape[0], model.n_actions
    n_states = n_cells * n_mem
    if n_states > config.max_states:
        raise ConfigError(f"{n_cells} cells x {n_mem} memory values = {n_states} states exceed max_states "
                          f"{config.max_states}; use CEMPlanner", field="max_states")
    # Cell-centre coordinates per attribute, and the latch update of each (cell, memory value).
    centres = lookup.centres
    spans, offset = [], 0
    for g in grids:
        spans.append((offset, offset + g.dim))
        offset += g.dim
    cell_obs = {n: centres[:, s:e] for n, (s, e) in zip(names, spans, strict=True)}
    fill = {a.name: model.attribute_mean(a.name) for a in model.attributes}
    inside = np.zeros((n_cells, k), dtype=bool)
    for j, unit in enumerate(model.memory_units):
        if unit.attribute in cell_obs:
            inside[:, j] = unit.inside(cell_obs[unit.attribute])
    weights = (2 ** np.arange(k - 1, -1, -1)).astype(np.int64)
    # States s = cell * n_mem + m; pairs (s, a) in row-major order.
    s_cell = np.repeat(np.arange(n_cells), n_mem)
    s_mem = np.tile(np.arange(n_mem), n_cells)
    next_state = np.zeros((n_states, n_act), dtype=np.int64)
    reward = np.zeros((n_states, n_act))
    p_end = np.zeros((n_states, n_act))
    pairs = n_states * n_act
    for start in range(0, pairs, config.batch_size):
        idx = np.arange(start, min(pairs, start + config.batch_size))
        s, a = idx // n_act, idx % n_act
        cells, mvals = s_cell[s], mem[s_mem[s]]
        obs = {n: (cell_obs[n][cells] if n in cell_obs else np.broadcast_to(fill[n], (idx.size, fill[n].size)))
               for n in fill}
        pred = model.predict_steps(obs, a, mvals)
        nxt_cell = lookup.lookup([pred.next_observations[n] for n in names])
        nxt_mem = (mvals.astype(bool) | inside[cells]).astype(np.int64) @ weights if k else np.zeros(idx.size, int)
        next_state[s, a] = nxt_cell * n_mem + nxt_mem
        reward[s, a] = pred.expected_reward()
        p_end[s, a] = pred.positive_probability() if config.terminal_on_reward else 0.0
        progress("plan", 0.5 * min(1.0, (start + idx.size) / pairs), f"queried {start + idx.size}/{pairs} pairs")
    return TabularModel(names, lookup, mem, next_state, reward, p_end)


def value_iteration(mdp: TabularModel, config: ValueIterationConfig,
                    progress: ProgressCallback = silent) -> tuple[np.ndarray, int]:
    """``(Q (S, A), sweeps run)`` by synchronous Bellman backups."""
    v = np.zeros(mdp.n_states)
    q = mdp.reward.copy()
    sweeps = 0
    while sweeps < config.horizon:
        sweeps += 1
        q = mdp.reward + config.discount * (1.0 - mdp.p_end) * v[mdp.next_state]
        new_v = q.max(axis=1)
        change = float(np.abs(new_v - v).max())
        v = new_v
        if change <= config.tolerance:
            break
    progress("plan", 1.0, f"value iteration: {sweeps} sweeps over {mdp.n_states} states")
    return q, sweeps


class TabularPolicy:
    """Greedy in ``Q``; tracks the memory units online by the latch and snaps observations to known cells."""

    def __init__(self, model: DBNModel, mdp: TabularModel, q: np.ndarray) -> None:
        self.mdp = mdp
        self.q = q
        self.units = list(model.memory_units)
        self._weights = (2 ** np.arange(len(self.units) - 1, -1, -1)).astype(np.int64)
        self._memory = np.zeros(len(self.units), dtype=bool)

    def reset(self) -> None:
        self._memory = np.zeros(len(self.units), dtype=bool)

    def state(self, observation: Mapping[str, np.ndarray]) -> int:
        """Tabular state of this observation under the current memory values."""
        cell = int(self.mdp.lookup.lookup([np.asarray(observation[n], dtype=np.float64).reshape(1, -1)
                                           for n in self.mdp.attributes])[0])
        m = int(self._memory.astype(np.int64) @ self._weights) if self.units else 0
        return cell * self.mdp.memory_values.shape[0] + m

    @property
    def memory(self) -> dict[str, int]:
        """Current latch values ``M_t`` by unit id."""
        return {u.id: int(v) for u, v in zip(self.units, self._memory, strict=True)}

    def act(self, observation: dict[str, np.ndarray]) -> int:
        action = int(np.argmax(self.q[self.state(observation)]))
        # M_{t+1} = M_t or o_t in ball: the latch sees the observation we act at.
        for k, unit in enumerate(self.units):
            self._memory[k] = bool(unit.step(self._memory[k], np.asarray(observation[unit.attribute])))
        return action


@dataclass
class ValueIterationPlanner:
    """Tabular value iteration over known cells x memory values (needs a :class:`~model.dbn.DBNModel`)."""

    config: ValueIterationConfig = field(default_factory=ValueIterationConfig)
    progress: ProgressCallback = silent

    def plan(self, model: DBNModel) -> TabularPolicy:
        if not model.action_space.discrete:
            raise ModelError("value iteration needs a discrete action space")
        mdp = build_tabular_model(model, self.config, self.progress)
        q, _ = value_iteration(mdp, self.config, self.progress)
        return TabularPolicy(model, mdp, q)


# -- cross-entropy method over imagined rollouts ---------------------------------------------------
@dataclass(frozen=True)
class CEMConfig:
    """Options of :class:`CEMPlanner`."""

    horizon: int = 15
    """Steps per imagined rollout."""
    samples: int = 256
    """Action sequences sampled per iteration."""
    elites: int = 25
    """Best sequences that refit the sampling distribution."""
    iterations: int = 4
    """CEM refinements per decision."""
    discount: float = 0.95
    """Discount factor per imagined step."""
    smoothing: float = 0.1
    """Mixing weight of the uniform distribution kept in every refit (keeps exploring)."""
    terminal_on_reward: bool = True
    """A positive reward ends an imagined rollout."""
    seed: int = 0
    """Seeds the sequence sampling (one generator per planned policy)."""

    def __post_init__(self) -> None:
        checks = [
            ("horizon", self.horizon >= 1),
            ("samples", self.samples >= 1),
            ("elites", 1 <= self.elites <= self.samples),
            ("iterations", self.iterations >= 1),
            ("discount", 0 <= self.discount <= 1),
            ("smoothing", 0 <= self.smoothing <= 1),
        ]
        check_options(self, checks)


def imagined_returns(model: WorldModel, state: Any, sequences: np.ndarray, discount: float,
                     terminal_on_reward: bool) -> np.ndarray:
    """Discounted expected return of each ``(n, H)`` action sequence from a state of ``n`` rollouts."""
    return imagined_rollout(model, state, sequences, discount, terminal_on_reward)[0]


def imagined_rollout(model: WorldModel, state: Any, sequences: np.ndarray, discount: float,
                     terminal_on_reward: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`imagined_returns` ``(n,)`` and the probability of a positive reward at each imagined step
    ``(n, H)`` (given the imagined history, before the chance that an earlier step ended the episode)."""
    n, horizon = sequences.shape
    alive = np.ones(n)
    total = np.zeros(n)
    positive = np.zeros((n, horizon))
    for t in range(horizon):
        pred = model.predict_step(state, sequences[:, t])
        total += alive * discount ** t * pred.expected_reward()
        positive[:, t] = pred.positive_probability()
        if terminal_on_reward:
            alive = alive * (1.0 - positive[:, t])
        state = model.advance(state, sequences[:, t], pred.next_observations)
    return total, positive


class CEMPolicy:
    """Model-predictive control: replan a CEM action sequence at every step, execute its first action."""

    def __init__(self, model: WorldModel, config: CEMConfig) -> None:
        self.model = model
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self._state: Any = None
        self._last_action: int | None = None
        self._plan: np.ndarray | None = None

    def reset(self) -> None:
        self._state, self._last_action, self._plan = None, None, None

    def extra_candidates(self, observation: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Sequences put among the candidates of every iteration of this decision (rows 2, 3, ...).

        None here; :class:`model.baselines.GuidedCEMPolicy` adds an oracle's optimal path.
        """
        return []

    def act(self, observation: dict[str, np.ndarray]) -> int:
        cfg, model = self.config, self.model
        if self._state is None or self._last_action is None:
            self._state = model.reset(observation)
        else:
            nxt = {k: np.asarray(v, dtype=np.float64).reshape(1, -1) for k, v in observation.items()}
            self._state = model.advance(self._state, np.array([self._last_action]), nxt)
        extra = self.extra_candidates(observation)[: max(0, cfg.samples - 2)]
        n_act = model.n_actions
        probs = np.full((cfg.horizon, n_act), 1.0 / n_act)
        best_seq, best_ret = None, -np.inf
        for _ in range(cfg.iterations):
            seqs = np.stack([self.rng.choice(n_act, size=cfg.samples, p=p) for p in probs], axis=1)
            if self._plan is not None:  # warm start: last step's plan, shifted by one
                seqs[0] = np.concatenate([self._plan[1:], self._plan[-1:]])
            if best_seq is not None:
                seqs[1 % cfg.samples] = best_seq
            for j, sequence in enumerate(extra):
                seqs[2 + j] = sequence
            returns = imagined_returns(model, model.tile(self._state, cfg.samples), seqs, cfg.discount,
                                       cfg.terminal_on_reward)
            order = np.argsort(-returns, kind="stable")
            if returns[order[0]] > best_ret:
                best_ret, best_seq = float(returns[order[0]]), seqs[order[0]].copy()
            elite = seqs[order[: cfg.elites]]
            counts = np.stack([np.bincount(elite[:, t], minlength=n_act) for t in range(cfg.horizon)])
            probs = (1 - cfg.smoothing) * counts / cfg.elites + cfg.smoothing / n_act
        assert best_seq is not None
        self._plan = best_seq
        self._last_action = int(best_seq[0])
        return self._last_action


@dataclass
class CEMPlanner:
    """Cross-entropy-method MPC over imagined rollouts of any :class:`WorldModel`."""

    config: CEMConfig = field(default_factory=CEMConfig)

    def plan(self, model: WorldModel) -> CEMPolicy:
        return CEMPolicy(model, self.config)
