"""Discovery of time-delayed causes: Algorithm 1 of Liang & Boularias (IROS 2020).

Read top to bottom, as the paper's algorithm::

    1. screening   for every variable X (each attribute's next value, and the reward):
                   choose Markov parents pa(X) among {attributes at t, action}, estimate
                   H(X | pa(X)) and open X when it exceeds epsilon            (lines 2-8)
    2. search      for an open X, for every attribute O^i: candidate balls (c, r),
                   refined by gradient descent on the relaxed H(X | pa(X), M(c, r))
                   where M(c, r)_t = "O^i visited Ball(c, r) before t"        (lines 12-23)
    3. memory      the best ball over all attributes becomes a memory unit M^(k),
                   pa(X) <- pa(X) + {M^(k)}, repeat until H < epsilon, the held-out
                   gain is too small, or max_parents is reached                (lines 24-27)

What this adds to the paper, each for a stated reason:

* Seeds that do not depend on luck. Before gradient descent, every cell of the
  attribute's discretisation is scored exactly as a one-cell latch (a few matrix
  products); the best cells seed the descent beside the paper's random centres.
  A cause visited in 1 % of episodes is then found whenever the data shows it.
* Honest estimates. Parents are chosen greedily by held-out cross-entropy, so a
  distractor that does not help prediction does not dilute the counts; and a new
  unit is kept only if its gain holds on held-out episodes (the guard against
  spurious units: a reward of pure noise yields none).
* A clean ball. The winner is re-centred on the data points it contains, with the
  radius half-way between its farthest inside and nearest outside point; the
  latch it computes on the data is unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, TypeVar

import numpy as np
import torch

from model.data import Dataset
from model.discretize import Discretizer
from model.entropy import (
    CountsEstimator,
    Estimator,
    HeldoutScore,
    ParentColumn,
    TargetModel,
    group_ids,
    make_estimator,
    plugin_conditional_entropy,
)
from model.errors import ConfigError, DatasetError, check_options
from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit, latch_trace
from model.progress import ProgressCallback, silent

REWARD = "reward"
ACTION = "action"


@dataclass(frozen=True)
class DiscoveryConfig:
    """Options of discovery; the CLI flags and the HTTP job config are these fields."""

    seed: int = 0
    """Seed of every random choice (episode split, subsamples, random centres)."""
    estimator: Literal["counts", "kde"] = "counts"
    """Conditional-entropy estimator: frequency counts or the Laplace KDE of eq. 1."""
    epsilon: float = 1e-4
    """A variable whose H(X | pa(X)) exceeds this (nats) is searched for hidden causes."""
    min_information_gain: float = 5e-5
    """A new memory unit must lower the held-out cross-entropy by at least this (nats)."""
    significance: float = 2.5
    """A held-out gain must also exceed this many standard errors (clustered by episode)."""
    parent_significance: float = 1.0
    """Standard errors a Markov parent's held-out gain must exceed (a needless parent costs
    little, a missed one leaves stochasticity unexplained, so this is laxer)."""
    max_parents: int = 6
    """At most this many memory units per variable (rounds of search)."""
    lookahead: int = 3
    """Candidates that fail validation alone are kept for this many more rounds and validated
    jointly with the next ones (causes that pay only together, like four lug nuts)."""
    bins: int | None = None
    """Equal-width bins per dimension for continuous values; None derives cells from the data."""
    reward_bins: int = 10
    """Bins for a reward with more than 20 distinct values."""
    select_parents: bool = True
    """Choose Markov parents by held-out cross-entropy (False: all attributes and the action)."""
    holdout_fraction: float = 0.3
    """Share of episodes held out to validate each new unit and to select parents."""
    guard: Literal["holdout", "crossfit", "prequential"] = "holdout"
    """How a new unit's held-out gain is measured. ``holdout``: the search sees the fit episodes, the
    gain is scored on the held-out share. ``crossfit``: the unit is searched on every episode, and the
    search is repeated on all but one of ``guard_folds`` folds of episodes and scored on that fold, so
    every episode is held out once (more power on small data, about ``1 + guard_folds`` times the search).
    ``prequential``: the unit is searched on every episode; the episodes, in a seeded order, are cut into
    ``prequential_blocks`` blocks and each block after the first is predicted from the blocks before it;
    the summed drop in log loss of the ``m`` units tried together must exceed ``evidence_nats`` plus the
    log of the number of sets of ``m`` balls the search chose from (a likelihood-ratio test with a union
    bound over the search; no standard error, so it keeps its power on a handful of rewarded episodes)."""
    smoothing: Literal["select", "average"] = "select"
    """Back-off strength of the held-out counts scores: the one with the best leave-one-out likelihood
    (``select``), or all of them averaged by it (``average``: hedges against outcomes a sparse context
    has not shown yet, such as a reward reached by a new approach)."""
    guard_folds: int = 4
    """Folds of episodes of the ``crossfit`` guard."""
    prequential_blocks: int = 10
    """Blocks of episodes of the ``prequential`` guard."""
    evidence_nats: float = 3.0
    """``prequential`` guard: log likelihood ratio the units tried must earn beyond the log-count of the
    sets of balls they were chosen from (3 nats: a chance set passes with probability about e^-3)."""
    ball_prior: Literal["uniform", "geometric"] = "uniform"
    """``prequential`` guard: how its union bound spreads over the balls the search chooses from.
    ``uniform``: each of the H balls (occupied cells times radii of 1 to the diagonal in whole cells)
    costs log H. ``geometric``: a centre uniform over the occupied cells of every attribute, and a
    radius of k whole cells with prior 2^-k, so a ball costs log(cells) + k log 2: local events, such
    as touching one nut, pay less, wide ones more; the prior still sums to one, so a chance set passes
    with the same probability."""
    swap_units: bool = False
    """``prequential`` guard: when the pending units fail given the accepted ones, also try them in place
    of each accepted unit ``u``. The swap is kept when the pending units pass the guard's test against the
    accepted set without ``u`` (paying ``log`` of the number of units they could replace) and the set they
    make predicts better, net of the balls' costs, than the accepted set. It mends an early unit that
    caught only part of an event (a ball a cell off a lug nut), which later, correct balls cannot displace."""
    refit_units: bool = False
    """``prequential`` guard: after each acceptance, search again for each accepted unit's ball given the
    other accepted units, and make the move whose set predicts best, net of the two balls' costs, if it
    predicts better than the set before; repeat (at most once per unit) until no move does. It moves a unit
    the first rounds placed a cell off its event once the other units of that event are found (a ball that
    no later candidate displaces, since the search never proposes the event's own ball while the stray one
    explains part of it)."""
    restarts: int = 12
    """Random centres (drawn from the attribute's data distribution) per attribute and round."""
    cell_seeds: int = 6
    """Best one-cell latches (exact scan) that also seed the gradient descent."""
    iterations: int = 30
    """Gradient steps on the relaxed conditional entropy."""
    learning_rate: float = 0.05
    """Adam step size, in cell units."""
    temperature: tuple[float, float] = (0.3, 0.03)
    """Sigmoid temperature of the relaxed ball membership, annealed from first to second (cell units)."""
    max_search_steps: int = 2000
    """The gradient phase runs on at most this many relevant steps (exact scoring uses all)."""
    kde_bandwidth: float = 4.0
    """Bandwidth w of the Laplace kernel (inverse cell units), estimator 'kde' only."""
    kde_max_points: int = 1500
    """Subsample size of the KDE estimator."""

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            ("estimator", self.estimator in ("counts", "kde"), "must be 'counts' or 'kde'"),
            ("epsilon", self.epsilon >= 0, "must be >= 0"),
            ("min_information_gain", self.min_information_gain >= 0, "must be >= 0"),
            ("max_parents", self.max_parents >= 0, "must be >= 0"),
            ("lookahead", self.lookahead >= 0, "must be >= 0"),
            ("significance", self.significance >= 0, "must be >= 0"),
            ("parent_significance", self.parent_significance >= 0, "must be >= 0"),
            ("holdout_fraction", 0.0 < self.holdout_fraction < 1.0, "must be in (0, 1)"),
            ("guard", self.guard in ("holdout", "crossfit", "prequential"),
             "must be 'holdout', 'crossfit' or 'prequential'"),
            ("evidence_nats", self.evidence_nats >= 0, "must be >= 0"),
            ("ball_prior", self.ball_prior in ("uniform", "geometric"), "must be 'uniform' or 'geometric'"),
            ("smoothing", self.smoothing in ("select", "average"), "must be 'select' or 'average'"),
            ("prequential_blocks", self.prequential_blocks >= 2, "must be >= 2"),
            ("swap_units", not self.swap_units or self.guard == "prequential", "needs guard 'prequential'"),
            ("refit_units", not self.refit_units or self.guard == "prequential", "needs guard 'prequential'"),
            ("guard_folds", self.guard_folds >= 2, "must be >= 2"),
            ("restarts", self.restarts >= 0, "must be >= 0"),
            ("cell_seeds", self.cell_seeds >= 0, "must be >= 0"),
            ("iterations", self.iterations >= 0, "must be >= 0"),
            ("learning_rate", self.learning_rate > 0, "must be > 0"),
            ("max_search_steps", self.max_search_steps >= 10, "must be >= 10"),
            ("reward_bins", self.reward_bins >= 2, "must be >= 2"),
            ("temperature", len(self.temperature) == 2 and min(self.temperature) > 0, "two positive numbers"),
        ]
        if self.bins is not None:
            checks.append(("bins", self.bins >= 1, "must be >= 1"))
        check_options(self, checks)
        if self.restarts + self.cell_seeds == 0:
            raise ConfigError("restarts + cell_seeds must be >= 1", field="restarts")

    def to_json(self) -> dict[str, Any]:
        doc = dataclasses.asdict(self)
        doc["temperature"] = list(self.temperature)
        return doc

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> DiscoveryConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(doc) - known
        if unknown:
            raise ConfigError(f"unknown option(s) {sorted(unknown)}", field="config")
        values = dict(doc)
        if "temperature" in values:
            temp = values["temperature"]
            if not isinstance(temp, list | tuple) or len(temp) != 2:
                raise ConfigError("must be a list of two numbers", field="temperature")
            values["temperature"] = (float(temp[0]), float(temp[1]))
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(str(exc), field="config") from None


# -- features ---------------------------------------------------------------------------------------
@dataclass
class _Features:
    """Per-step views of the dataset that the estimators read."""

    parents: dict[str, ParentColumn]
    """Candidate Markov parents at time t: every attribute and the action."""
    targets: dict[str, np.ndarray]
    """``(N,)`` codes of each variable to explain: attributes at t+1, the reward at t."""
    discretizers: dict[str, Discretizer]
    step_rows: np.ndarray
    """``(N,)`` flat observation row of o_t for every step."""


def _features(ds: Dataset, config: DiscoveryConfig) -> _Features:
    rows = ds.current_obs_rows()
    parents: dict[str, ParentColumn] = {}
    targets: dict[str, np.ndarray] = {}
    discretizers: dict[str, Discretizer] = {}
    for spec in ds.attributes:
        values = ds.observations[spec.name]
        disc = Discretizer.fit(values, config.bins)
        discretizers[spec.name] = disc
        codes = disc.codes(values)
        parents[spec.name] = ParentColumn(spec.name, codes[rows], values[rows] / disc.spacing, discrete=False)
        targets[spec.name] = codes[rows + 1]
    if ds.action_space.discrete:
        parents[ACTION] = ParentColumn(ACTION, ds.actions, ds.actions[:, None].astype(np.float64), discrete=True)
    else:
        disc = Discretizer.fit(ds.actions, config.bins)
        parents[ACTION] = ParentColumn(ACTION, disc.codes(ds.actions), ds.actions / disc.spacing, discrete=False)
    rewards = ds.rewards
    distinct = np.unique(rewards)
    if distinct.size <= 20:
        targets[REWARD] = np.searchsorted(distinct, rewards).astype(np.int64)
    else:
        targets[REWARD] = Discretizer.fit(rewards, config.reward_bins).codes(rewards)
    return _Features(parents, targets, discretizers, rows)


def _split_episodes(ds: Dataset, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Flat step indices of the fit and held-out episodes."""
    if ds.n_episodes < 2:
        raise DatasetError("discovery needs at least two episodes (one is held out)", field="trajectories")
    order = rng.permutation(ds.n_episodes)
    n_val = min(max(1, int(round(fraction * ds.n_episodes))), ds.n_episodes - 1)
    val = np.zeros(ds.n_episodes, dtype=bool)
    val[order[:n_val]] = True
    episode, _ = ds.step_index()
    steps = np.arange(ds.n_steps)
    return steps[~val[episode]], steps[val[episode]]


# -- the search for one ball --------------------------------------------------------------------------
@dataclass
class _Candidate:
    attribute: str
    center: np.ndarray
    """In cell units (observations / spacing)."""
    radius: float
    """In cell units."""
    entropy: float
    """Exact H(X | pa(X), M) on the fit episodes."""


class _History:
    """Padded past observations of one attribute for a set of steps: the latch's input."""

    def __init__(self, ds: Dataset, points: np.ndarray, steps: np.ndarray) -> None:
        episode, time = ds.step_index()
        self.episodes, local = np.unique(episode[steps], return_inverse=True)
        self.local = local.reshape(-1)
        self.time = time[steps]
        offsets = ds.obs_offsets
        t_max = int(self.time.max()) if self.time.size else 0
        dim = points.shape[1]
        padded = np.full((self.episodes.shape[0], t_max + 1, dim), 1e6, dtype=np.float32)
        for row, ep in enumerate(self.episodes):
            start = offsets[ep]
            length = min(int(ds.episode_lengths[ep]) + 1, t_max + 1)
            padded[row, :length] = points[start:start + length]
        self.padded = torch.from_numpy(padded)

    def min_distance(self, centers: torch.Tensor) -> torch.Tensor:
        """``(K, d) -> (K, S)``: min_{t' < t_s} ||o_t' - c_k||, 1e6 at t_s = 0 (M_0 = 0).

        The minimiser is found without autograd; the distance is then recomputed at it,
        which has the same value and the same (sub)gradient at a fraction of the cost.
        """
        K = centers.shape[0]
        E, T1, d = self.padded.shape
        local = torch.from_numpy(self.local)
        time = torch.from_numpy(self.time)
        with torch.no_grad():
            diff = self.padded.reshape(1, E * T1, d) - centers.detach().reshape(K, 1, d)
            squared = (diff * diff).sum(-1).reshape(K, E, T1)
            argmin = torch.cummin(squared, dim=2).indices  # (K, E, T1): argmin over 0..t
            # Exclusive: the latch at t has seen o_0 .. o_{t-1}.
            where = argmin[:, local, (time - 1).clamp(min=0)]  # (K, S)
        nearest = self.padded[local.unsqueeze(0).expand(K, -1), where]  # (K, S, d)
        distance = torch.sqrt(((nearest - centers.unsqueeze(1)) ** 2).sum(-1) + 1e-12)
        return torch.where(time.unsqueeze(0) > 0, distance, torch.full_like(distance, 1e6))

    def first_visits(self, cell_codes: np.ndarray, ds: Dataset, n_cells: int) -> np.ndarray:
        """``(E, C)`` first time each cell is visited in each of the steps' episodes (large if never)."""
        offsets = ds.obs_offsets
        first = np.full((self.episodes.shape[0], n_cells), np.iinfo(np.int64).max, dtype=np.int64)
        for row, ep in enumerate(self.episodes):
            codes = cell_codes[offsets[ep]:offsets[ep + 1]]
            times = np.arange(codes.shape[0])
            np.minimum.at(first[row], codes, times)
        return first


def _exact_bits(history: _History, centers: np.ndarray, radii: np.ndarray) -> torch.Tensor:
    chunks = []
    for start in range(0, centers.shape[0], 32):
        c = torch.from_numpy(centers[start:start + 32].astype(np.float32))
        d = history.min_distance(c)
        r = torch.from_numpy(radii[start:start + 32].astype(np.float32)).unsqueeze(1)
        chunks.append((d <= r).to(torch.float64))
    return torch.cat(chunks, dim=0)


@dataclass
class SearchTask:
    """One independent piece of the search: candidate balls over one attribute."""

    dataset: Dataset
    attribute: str
    discretizer: Discretizer
    target: TargetModel
    gradient_target: TargetModel
    fit_rows: np.ndarray
    config: DiscoveryConfig
    seed: tuple[int, ...]
    """Seed sequence of this piece's own generator (seed, variable, round, attribute)."""


def run_search_task(task: SearchTask) -> list[_Candidate]:
    """Top-level (picklable) entry point of one search piece."""
    observations = task.dataset.observations[task.attribute]
    return _search_attribute(
        task.dataset, task.attribute, observations / task.discretizer.spacing, task.discretizer.codes(observations),
        task.target, task.gradient_target, task.fit_rows, task.config, np.random.default_rng(list(task.seed)),
    )


T = TypeVar("T")
R = TypeVar("R")


class TaskMapper(Protocol):
    """Runs independent search pieces; the seam a distributed executor (Ray) plugs into.

    The pieces are the attribute searches of each round, the open variables one after the
    other in this process. A mapper with a true ``distributed`` attribute is instead handed
    the open variables, one piece each (searching its attributes itself), when there are more
    of them than attributes: then that split is the wider one.
    """

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]: ...


class SerialMapper:
    """Runs every piece in this process, in order."""

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        return [fn(item) for item in items]


def _search_attribute(
    ds: Dataset,
    attribute: str,
    points: np.ndarray,
    cell_codes: np.ndarray,
    target: TargetModel,
    gradient_target: TargetModel,
    fit_rows: np.ndarray,
    config: DiscoveryConfig,
    rng: np.random.Generator,
) -> list[_Candidate]:
    """Candidate balls over one attribute, scored exactly on ``target``'s steps."""
    history = _History(ds, points, target.steps)
    # Exact scan of one-cell latches: the seeds that do not depend on luck.
    cells, cell_index = np.unique(cell_codes, return_inverse=True)
    cell_index = cell_index.reshape(-1)
    centres_of_cells = np.zeros((cells.shape[0], points.shape[1]))
    np.add.at(centres_of_cells, cell_index, points)
    centres_of_cells /= np.bincount(cell_index, minlength=cells.shape[0])[:, None]
    seeds: list[tuple[np.ndarray, float]] = []
    if config.cell_seeds > 0:
        first = history.first_visits(cell_index, ds, cells.shape[0])
        scores = np.empty(cells.shape[0])
        for start in range(0, cells.shape[0], 256):
            visited = first[history.local, start:start + 256] < history.time[:, None]  # (S, C)
            bits = torch.from_numpy(visited.T.astype(np.float64))
            scores[start:start + 256] = target.entropy_with(bits).numpy()
        for c in np.argsort(scores, kind="stable")[: config.cell_seeds]:
            seeds.append((centres_of_cells[c], 0.5))
    # The paper's seeds: centres drawn from P(O^i) (a data point plus Laplace jitter, eq. 3),
    # radii uniform in (0, radius of the attribute's range).
    lo, hi = points[fit_rows].min(axis=0), points[fit_rows].max(axis=0)
    range_radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1.0)
    for _ in range(config.restarts):
        row = fit_rows[rng.integers(fit_rows.shape[0])]
        jitter = rng.laplace(0.0, 1.0 / config.kde_bandwidth, size=points.shape[1])
        seeds.append((points[row] + jitter, float(rng.uniform(0.05, range_radius))))
    init_centres = np.array([s[0] for s in seeds])
    init_radii = np.array([s[1] for s in seeds])
    refined_centres, refined_radii = init_centres, init_radii
    if config.iterations > 0:
        refined_centres, refined_radii = _gradient_descent(
            ds, points, gradient_target, init_centres, init_radii, config
        )
    centres = np.concatenate([init_centres, refined_centres])
    radii = np.concatenate([init_radii, refined_radii])
    exact = target.entropy_with(_exact_bits(history, centres, radii)).numpy()
    return [_Candidate(attribute, centres[k], float(radii[k]), float(exact[k])) for k in range(centres.shape[0])]


def _gradient_descent(
    ds: Dataset,
    points: np.ndarray,
    target: TargetModel,
    centres: np.ndarray,
    radii: np.ndarray,
    config: DiscoveryConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise the relaxed H(X | pa(X), O^i in Ball(c, r)) over (c, r), all candidates at once."""
    history = _History(ds, points, target.steps)
    params = torch.tensor(np.concatenate([centres, radii[:, None]], axis=1), dtype=torch.float32)
    params.requires_grad_(True)
    # Adam, written out (Kingma & Ba 2015, Algorithm 1) to keep torch.optim's import cost off this path.
    first = torch.zeros_like(params)
    second = torch.zeros_like(params)
    beta1, beta2 = 0.9, 0.999
    t0, t1 = config.temperature
    for step in range(config.iterations):
        tau = t0 * (t1 / t0) ** (step / max(config.iterations - 1, 1))
        c, r = params[:, :-1], params[:, -1]
        # Relaxed membership of the latch: sigmoid((r - min_{t'<t} ||o_t' - c||) / tau),
        # a smooth stand-in for the paper's exp(-w (min dist - r)) relaxation.
        soft = torch.sigmoid((r.unsqueeze(1) - history.min_distance(c)) / tau)
        loss = target.entropy_with(soft.to(torch.float64)).sum()
        (grad,) = torch.autograd.grad(loss, params)
        with torch.no_grad():
            first.mul_(beta1).add_(grad, alpha=1 - beta1)
            second.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            m_hat = first / (1 - beta1 ** (step + 1))
            v_hat = second / (1 - beta2 ** (step + 1))
            params.sub_(config.learning_rate * m_hat / (v_hat.sqrt() + 1e-8))
            params[:, -1].clamp_(min=0.02)
    out = params.detach().numpy().astype(np.float64)
    return out[:, :-1], out[:, -1]


def _max_margin_ball(points: np.ndarray, center: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """Re-centre a ball on the distinct points it holds, radius half-way to the nearest outsider."""
    distinct = np.unique(points, axis=0)
    inside = np.linalg.norm(distinct - center, axis=1) <= radius
    if not inside.any() or inside.all():
        return center, radius
    new_center = distinct[inside].mean(axis=0)
    d = np.linalg.norm(distinct - new_center, axis=1)
    r_in, r_out = d[inside].max(), d[~inside].min()
    if r_in >= r_out:
        return center, radius
    return new_center, float((r_in + r_out) / 2.0)


# -- Algorithm 1 ----------------------------------------------------------------------------------------
def discover(
    dataset: Dataset,
    config: DiscoveryConfig | None = None,
    progress: ProgressCallback = silent,
    mapper: TaskMapper | None = None,
) -> CausalGraph:
    """Find memory units that explain the stochastic variables of ``dataset``; returns the causal graph.

    ``mapper`` runs the independent searches: one per attribute and round, or, for a
    ``distributed`` mapper and more open variables than attributes, one per open variable.
    The default runs them in this process. Any mapper gives the same graph.
    """
    config = config or DiscoveryConfig()
    mapper = mapper or SerialMapper()
    rng = np.random.default_rng(config.seed)
    estimator: Estimator = make_estimator(config.estimator, kde_bandwidth=config.kde_bandwidth,
                                          kde_max_points=config.kde_max_points,
                                          average_smoothing=config.smoothing == "average")
    feats = _features(dataset, config)
    fit_steps, val_steps = _split_episodes(dataset, config.holdout_fraction, rng)
    variables = [a.name for a in dataset.attributes] + [REWARD]
    candidates_of_parents = [a.name for a in dataset.attributes] + [ACTION]
    progress("screening", 0.0, "estimating H(X | O_t, A_t) for every variable")

    # 1. Screening (Algorithm 1, lines 2-8).
    markov_parents: dict[str, list[str]] = {}
    entropy_markov: dict[str, float] = {}
    open_list: list[str] = []
    for index, var in enumerate(variables):
        x = feats.targets[var]
        if config.select_parents:
            parents = _select_parents(
                dataset, _structure_estimator(config), x, feats, candidates_of_parents, fit_steps, val_steps, config
            )
        else:
            parents = list(candidates_of_parents)
        markov_parents[var] = parents
        h = _whole_entropy(estimator, x, [feats.parents[p] for p in parents], config.seed)
        entropy_markov[var] = h
        if h > config.epsilon:
            open_list.append(var)
        progress("screening", 0.1 * (index + 1) / len(variables), f"H({var} | {', '.join(parents) or '-'}) = {h:.4g}")

    # 2-3. Search and memory units (lines 9-27). The open variables are searched independently,
    # each with its own generator (the first keeps the split's, as a one-variable run always did),
    # so a distributed mapper may run them at once with the serial run's results.
    units: list[MemoryUnit] = []
    memory_of: dict[str, list[str]] = {var: [] for var in variables}
    entropy_final = dict(entropy_markov)
    log: list[dict[str, Any]] = []
    context = _SearchContext(dataset, config, estimator, feats, fit_steps, val_steps, rng, mapper)
    tasks = [VariableTask(context, var, v_index, tuple(markov_parents[var]), entropy_markov[var])
             for v_index, var in enumerate(open_list)]
    if getattr(mapper, "distributed", False) and len(tasks) > len(dataset.attributes):
        # More open variables than attributes: one piece per variable spreads more than one per
        # attribute and round (the default below), which also keeps the variables balanced.
        # One level of pieces: each variable's attribute searches run inside its own piece. Nested
        # tasks would block workers on their children and make Ray start (and import) more of them.
        inner = dataclasses.replace(context, mapper=SerialMapper())
        progress("search", 0.1, f"searching {len(tasks)} variables at once: {', '.join(open_list)}")
        results = mapper.map(run_variable_task, [dataclasses.replace(t, context=inner) for t in tasks])
    else:  # in this process: one task after the other, with progress within each
        results = []
        for task in tasks:
            def report(fraction: float, message: str, v_index: int = task.v_index) -> None:
                progress("search", 0.1 + 0.85 * (v_index + fraction) / len(open_list), message)

            results.append(_explain_variable(task, report))
    for task, result in zip(tasks, results, strict=True):
        var = task.var
        markov_parents[var], entropy_markov[var] = list(result.markov), result.entropy_markov
        log += result.log
        for unit in result.units:  # ids in the order of the variables, as a serial search numbers them
            unit = dataclasses.replace(unit, id=f"M{len(units)}")
            units.append(unit)
            memory_of[var].append(unit.id)
        entropy_final[var] = result.entropy_final
    progress("done", 1.0, f"{len(units)} memory unit(s)")
    graph_vars: list[Variable] = []
    for spec in dataset.attributes:
        graph_vars.append(Variable(spec.name, "attribute", tuple(markov_parents[spec.name] + memory_of[spec.name]),
                                   dim=spec.dim))
    graph_vars.append(Variable(ACTION, "action", ()))
    graph_vars.append(Variable(REWARD, "reward", tuple(markov_parents[REWARD] + memory_of[REWARD])))
    for unit in units:
        graph_vars.append(Variable(unit.id, "memory", (unit.id, unit.attribute)))
    return CausalGraph(
        variables=graph_vars,
        memory_units=units,
        conditional_entropy={v: {"markov": entropy_markov[v], "final": entropy_final[v]} for v in variables},
        config=config.to_json(),
        seed=config.seed,
        dataset_sha256=dataset.sha256,
        diagnostics={"open": open_list, "rounds": log, "heldout_episodes": int(_count_episodes(dataset, val_steps))},
    )


@dataclass
class _SearchContext:
    dataset: Dataset
    config: DiscoveryConfig
    estimator: Estimator
    feats: _Features
    fit_steps: np.ndarray
    val_steps: np.ndarray
    rng: np.random.Generator
    mapper: TaskMapper


@dataclass
class VariableTask:
    """The search for the hidden causes of one open variable (independent of the others)."""

    context: _SearchContext
    var: str
    v_index: int
    markov: tuple[str, ...]
    entropy_markov: float
    """H(X | markov) over every step, from the screening."""


@dataclass
class VariableResult:
    markov: tuple[str, ...]
    """Markov parents, with any added given the units found."""
    entropy_markov: float
    units: list[MemoryUnit]
    """Accepted units, with ids local to this variable (renumbered by :func:`discover`)."""
    entropy_final: float
    log: list[dict[str, Any]]


def run_variable_task(task: VariableTask) -> VariableResult:
    """Top-level (picklable) entry point of one variable's search."""
    return _explain_variable(task, lambda fraction, message: None)


def _explain_variable(task: VariableTask, report: Callable[[float, str], None]) -> VariableResult:
    ctx, var, markov = task.context, task.var, list(task.markov)
    config, feats = ctx.config, ctx.feats
    rng = ctx.rng if task.v_index == 0 else np.random.default_rng([config.seed, 23, task.v_index])
    ctx = dataclasses.replace(ctx, rng=rng)
    candidates_of_parents = [a.name for a in ctx.dataset.attributes] + [ACTION]
    h_markov = task.entropy_markov

    def span(lo: float, hi: float) -> Callable[[float, str], None]:
        return lambda fraction, message: report(lo + (hi - lo) * fraction, message)

    found, h_final, rounds = _search_variable(ctx, var, task.v_index, markov, 0, span(0.0, 0.6))
    log: list[dict[str, Any]] = []
    if found and config.select_parents:
        # The Markov parents were chosen before any memory existed; with the memory in
        # hand a parent can become informative (the brush's position matters once we know
        # it is loaded). Add parents given the units, and search again if any was added.
        # None is dropped: with the units fixed the evidence for an old parent can fall
        # below the threshold (tire, 300 episodes: few steps have all four nuts latched)
        # although the reward still depends on it, and a needless parent costs little.
        fixed = [column for _, column in found]
        reselected = _select_parents(ctx.dataset, _structure_estimator(config), feats.targets[var], feats,
                                     candidates_of_parents, ctx.fit_steps, ctx.val_steps, config, fixed=fixed,
                                     start=markov)
        if set(reselected) != set(markov):
            log += [dict(entry, superseded=True) for entry in rounds]
            first_units = [unit for unit, _ in found]
            markov = reselected
            base = [feats.parents[p] for p in markov]
            h_markov = _whole_entropy(ctx.estimator, feats.targets[var], base, config.seed)
            found, h_final, rounds = _search_variable(ctx, var, task.v_index, markov, 0, span(0.6, 1.0))
            # The new parents were chosen *given* the first units. The search with them can
            # fail the guard for the same units (finer parent cells leave sparser held-out
            # counts): then keep the first units under the new parents, unless what the new
            # search accepted predicts the held-out episodes at least as well.
            research_gain, stderr = _heldout_gain(
                ctx.dataset, ctx.estimator, feats.targets[var], base + fixed, base + [c for _, c in found],
                ctx.fit_steps, ctx.val_steps, config.seed)
            keep_first = research_gain < 0
            rounds.append({"target": var, "markov_parents": list(markov), "kept_first_units": keep_first,
                           "research_heldout_gain": research_gain, "research_heldout_stderr": stderr})
            if keep_first:
                found, h_final = _restate_units(ctx, var, base, list(zip(first_units, fixed, strict=True)))
    log += rounds
    return VariableResult(tuple(markov), h_markov, [unit for unit, _ in found], h_final if found else h_markov, log)


def _restate_units(
    ctx: _SearchContext, var: str, base: list[ParentColumn], units: list[tuple[MemoryUnit, ParentColumn]],
    h_base: float | None = None,
) -> tuple[list[tuple[MemoryUnit, ParentColumn]], float]:
    """``units`` added one by one to the ``base`` parents: each with its information gain over the
    base and the units before it, and the final H(X | pa(X)). ``h_base``: H(X | base), if known."""
    x, seed = ctx.feats.targets[var], ctx.config.seed
    h = _whole_entropy(ctx.estimator, x, base, seed) if h_base is None else h_base
    columns = list(base)
    restated = []
    for unit, column in units:
        columns.append(column)
        h_after = _whole_entropy(ctx.estimator, x, columns, seed)
        restated.append((dataclasses.replace(unit, information_gain=float(h - h_after)), column))
        h = h_after
    return restated, h


def _search_variable(
    ctx: _SearchContext, var: str, v_index: int, markov: list[str], first_id: int,
    report: Callable[[float, str], None],
) -> tuple[list[tuple[MemoryUnit, ParentColumn]], float, list[dict[str, Any]]]:
    """Lines 9-27 of Algorithm 1 for one open variable: returns the accepted units with
    their latch columns, H(X | pa(X)) on all steps after them, and the log of every round."""
    dataset, config, estimator, feats = ctx.dataset, ctx.config, ctx.estimator, ctx.feats
    fit_steps, val_steps, rng = ctx.fit_steps, ctx.val_steps, ctx.rng
    x = feats.targets[var]
    base = [feats.parents[p] for p in markov]
    h_all = _whole_entropy(estimator, x, base, config.seed)
    crossfit, prequential = config.guard == "crossfit", config.guard == "prequential"
    # The cross-fitted guard scores every episode once, and the prequential one pays for the search
    # in its threshold, so the unit itself may see them all.
    search_steps = np.arange(x.shape[0]) if crossfit or prequential else fit_steps
    folds = _episode_folds(dataset, config.guard_folds, config.seed) if crossfit else []
    blocks = _episode_blocks(dataset, config.prequential_blocks, config.seed) if prequential else []
    ball_cost = _ball_cost(dataset, feats, config.ball_prior) if prequential else None
    # Per fold, the columns of the balls found without that fold, aligned with accepted + pending.
    fold_columns: list[list[ParentColumn]] = [[] for _ in folds]
    accepted: list[tuple[MemoryUnit, ParentColumn]] = []
    log: list[dict[str, Any]] = []
    # Candidates found but not yet validated. A single lug nut explains little on its own;
    # four explain everything: rejected candidates are kept for `lookahead` more rounds
    # and validated jointly with the next ones.
    pending: list[tuple[MemoryUnit, ParentColumn, dict[str, Any]]] = []
    for round_index in range(config.max_parents):
        report(round_index / max(config.max_parents, 1), f"{var}: searching for memory unit {round_index + 1}")
        accepted_columns = base + [column for _, column in accepted]
        columns = accepted_columns + [column for _, column, _ in pending]
        head = (config.seed, v_index, round_index)
        ball = _best_ball(ctx, x, columns, search_steps, rng, head, (first_id,))
        if ball is None:
            break
        # One candidate per round: ids stay unique when a swap drops an accepted unit.
        candidate = MemoryUnit(f"M{first_id + round_index}", ball.attribute, ball.center, ball.radius, var)
        column = _memory_column(dataset, candidate, feats.step_rows)
        entry: dict[str, Any] = {
            "target": var, "round": round_index, "attribute": ball.attribute,
            "center": list(candidate.center), "radius": candidate.radius,
            "fit_gain": ball.entropy_before - ball.entropy, "markov_parents": list(markov),
        }
        log.append(entry)
        pending.append((candidate, column, entry))
        # Guard against spurious units: the gain of the pending units must hold on held-out episodes.
        if crossfit:
            fold_balls: list[dict[str, Any] | None] = []
            for fold, (train, _) in enumerate(folds):
                fold_rng = np.random.default_rng([config.seed, 29, v_index, round_index, first_id, fold])
                fold_ball = _best_ball(ctx, x, base + fold_columns[fold], train, fold_rng, head, (first_id, fold + 1))
                fold_balls.append(None if fold_ball is None else {
                    "attribute": fold_ball.attribute, "center": list(fold_ball.center), "radius": fold_ball.radius})
                fold_columns[fold].append(_never_column(x.shape[0]) if fold_ball is None else _memory_column(
                    dataset, MemoryUnit(f"fold{fold}", fold_ball.attribute, fold_ball.center, fold_ball.radius, var),
                    feats.step_rows))
            fold_scores = [
                (estimator.heldout(x, base + fold_columns[fold][:len(accepted)], train, test, config.seed),
                 estimator.heldout(x, base + fold_columns[fold], train, test, config.seed))
                for fold, (train, test) in enumerate(folds)]
            heldout_gain, stderr = _pooled_gain(dataset, fold_scores)
            entry["fold_balls"] = fold_balls
            entry["fold_heldout_gains"] = [_pooled_gain(dataset, [pair])[0] for pair in fold_scores]
        elif prequential:
            # The accepted set's block scores, kept for a swap's comparison with the same set.
            accepted_scores = _prequential_scores(estimator, x, accepted_columns, blocks, config.seed)
            evidence = _prequential_evidence(estimator, x, accepted_columns, columns + [column], blocks, config.seed,
                                             before_scores=accepted_scores)
            # m units tried together: one set of m balls among those the search chose from, so the
            # union bound charges each ball log(1 / prior) and the set's order log m! back
            # (uniform prior: H^m / m! sets, the paper's search for m rounds).
            assert ball_cost is not None
            needed = (config.evidence_nats + sum(ball_cost(unit) for unit, _, _ in pending)
                      - math.lgamma(len(pending) + 1))
            entry.update(evidence_nats=evidence, evidence_needed=needed)
        else:
            heldout_gain, stderr = _heldout_gain(
                dataset, estimator, x, accepted_columns, columns + [column], fit_steps, val_steps, config.seed
            )
        if prequential:
            entry.update(jointly_with=len(pending) - 1)
            rejected = evidence <= needed
        else:
            entry.update(heldout_gain=heldout_gain, heldout_stderr=stderr, jointly_with=len(pending) - 1)
            rejected = heldout_gain < max(config.min_information_gain, config.significance * stderr)
        pending_units = [(u, c) for u, c, _ in pending]
        swapped = False
        if rejected and config.swap_units and accepted:
            assert ball_cost is not None
            swap = _best_swap(ctx, x, base, accepted, pending_units, blocks, ball_cost, needed, accepted_scores)
            entry["swap"] = swap
            if swap["kept"]:
                dropped = accepted.pop(swap["replaces"])
                log.append({"target": var, "round": round_index, "accepted": False, "markov_parents": list(markov),
                            "swapped_out": {"attribute": dropped[0].attribute, "center": list(dropped[0].center),
                                            "radius": dropped[0].radius}})
                swapped, rejected = True, False
        if rejected:
            entry["accepted"] = False
            if len(pending) > config.lookahead or ball.entropy <= 1e-12:
                break
            continue
        if swapped:  # every unit's gain restated from the base: the one dropped came before some
            accepted, h_all = _restate_units(ctx, var, base, accepted + pending_units)
        else:
            restated, h_all = _restate_units(ctx, var, accepted_columns, pending_units, h_all)
            accepted += restated
        for _, _, unit_entry in pending:
            unit_entry["accepted"] = True
        pending = []
        if config.refit_units and len(accepted) > 1:
            assert ball_cost is not None
            # The accepted balls searched again given each other (the moves are logged with the round).
            moves = _refit_units(ctx, x, base, accepted, search_steps, blocks, ball_cost,
                                 (v_index, round_index, first_id))
            entry["refits"] = moves
            if moves:
                accepted, h_all = _restate_units(ctx, var, base, accepted)
        if h_all < config.epsilon:
            break
    return accepted, h_all, log


def _best_swap(
    ctx: _SearchContext, x: np.ndarray, base: list[ParentColumn], accepted: list[tuple[MemoryUnit, ParentColumn]],
    pending: list[tuple[MemoryUnit, ParentColumn]], blocks: list[np.ndarray], ball_cost: Callable[[MemoryUnit], float],
    pending_needed: float, accepted_scores: Sequence[HeldoutScore] | None = None,
) -> dict[str, Any]:
    """``DiscoveryConfig.swap_units``: the accepted unit whose place the ``pending`` units take best.

    For each accepted ``u``, with ``rest`` the accepted set without it: the pending units must earn
    ``pending_needed`` (the guard's threshold for them, the test they would have faced had ``u`` never
    been accepted) against ``rest``, plus log of the number of units they could replace, since the best
    is picked; and ``rest + pending`` must beat the accepted set by more than the balls' costs it adds.
    ``accepted_scores``: ``_prequential_scores`` of ``base`` and the accepted units, if known."""
    config, estimator = ctx.config, ctx.estimator
    all_columns = base + [column for _, column in accepted]
    if accepted_scores is None:
        accepted_scores = _prequential_scores(estimator, x, all_columns, blocks, config.seed)
    new_columns = [column for _, column in pending]
    pending_cost = sum(ball_cost(unit) for unit, _ in pending)
    needed = pending_needed + math.log(len(accepted))
    best: dict[str, Any] = {"kept": False, "needed": needed}
    for index, (unit, _) in enumerate(accepted):
        rest = base + [column for j, (_, column) in enumerate(accepted) if j != index]
        evidence = _prequential_evidence(estimator, x, rest, rest + new_columns, blocks, config.seed)
        if evidence <= needed:
            continue
        # Net of costs against keeping u: the pending balls are paid for, u's ball is refunded.
        margin = (_prequential_evidence(estimator, x, all_columns, rest + new_columns, blocks, config.seed,
                                        before_scores=accepted_scores)
                  - pending_cost + ball_cost(unit))
        if margin > best.get("margin_nats", 0.0):
            # The ball, not its id: ids are renumbered when the graph is assembled.
            best = {"kept": True, "needed": needed, "replaces": index, "attribute": unit.attribute,
                    "center": list(unit.center), "radius": unit.radius, "evidence_nats": evidence,
                    "margin_nats": margin}
    return best


def _refit_units(
    ctx: _SearchContext, x: np.ndarray, base: list[ParentColumn], accepted: list[tuple[MemoryUnit, ParentColumn]],
    steps: np.ndarray, blocks: list[np.ndarray], ball_cost: Callable[[MemoryUnit], float],
    round_key: tuple[int, int, int],
) -> list[dict[str, Any]]:
    """``DiscoveryConfig.refit_units``: coordinate search over the ``accepted`` units, in place.

    Each unit's ball is searched again (lines 12-23 of Algorithm 1) given the base and the other
    accepted units, and scored by how much better the set with the new ball predicts than the set
    with the old one (prequential evidence, net of the change in balls' costs). The best positive
    move is made, keeping the unit's id and place, and the search repeats from the new set, at most
    once per unit; the move with the largest margin goes first, so a stray ball is moved onto its
    event before a sound one is tried in the stray's part. A move leaves the number of units as it
    is: a null dataset (no unit accepted) cannot gain one. Returns every move kept.

    ``round_key``: ``(v_index, round_index, first_id)`` of the round, which seeds each search (with
    the pass and the unit's index) apart from the round's own and its folds'."""
    config, estimator, dataset = ctx.config, ctx.estimator, ctx.dataset
    v_index, round_index, first_id = round_key
    moves: list[dict[str, Any]] = []
    for attempt in range(len(accepted)):
        columns = base + [column for _, column in accepted]
        before_scores = _prequential_scores(estimator, x, columns, blocks, config.seed)
        best: tuple[float, int, MemoryUnit, ParentColumn] | None = None
        for index, (unit, _) in enumerate(accepted):
            rest = [column for j, (_, column) in enumerate(accepted) if j != index]
            rng = np.random.default_rng([config.seed, 31, v_index, round_index, first_id, attempt, index])
            ball = _best_ball(ctx, x, base + rest, steps, rng, (config.seed, v_index, round_index),
                              (first_id, 1000 + attempt, index))
            if ball is None or (ball.attribute, ball.center, ball.radius) == (unit.attribute, unit.center, unit.radius):
                continue
            moved = dataclasses.replace(unit, attribute=ball.attribute, center=ball.center, radius=ball.radius)
            column = _memory_column(dataset, moved, ctx.feats.step_rows)
            # The new ball in the old one's place; the never-firing latch the evidence gives the side
            # before is given to this side too, so both have as many back-off levels.
            after = [*columns[:len(base) + index], column, *columns[len(base) + index + 1:], _never_column(x.shape[0])]
            margin = (_prequential_evidence(estimator, x, columns, after, blocks, config.seed,
                                            before_scores=before_scores)
                      - ball_cost(moved) + ball_cost(unit))
            if margin > (0.0 if best is None else best[0]):
                best = (margin, index, moved, column)
        if best is None:
            break
        margin, index, moved, column = best
        unit = accepted[index][0]
        moves.append({"index": index, "margin_nats": margin,
                      "from": {"attribute": unit.attribute, "center": list(unit.center), "radius": unit.radius},
                      "to": {"attribute": moved.attribute, "center": list(moved.center), "radius": moved.radius}})
        accepted[index] = (moved, column)
    return moves


@dataclass
class _Ball:
    """The best ball of one round's search, re-centred, in attribute units."""

    attribute: str
    center: tuple[float, ...]
    radius: float
    entropy_before: float
    """H(X | columns) on the searched steps."""
    entropy: float
    """H(X | columns, M(center, radius)) on the searched steps."""


def _best_ball(
    ctx: _SearchContext, x: np.ndarray, columns: list[ParentColumn], steps: np.ndarray, rng: np.random.Generator,
    seed_head: tuple[int, ...], seed_tail: tuple[int, ...],
) -> _Ball | None:
    """Lines 12-23 of Algorithm 1 on ``steps``: candidate balls over every attribute given ``columns``,
    the best by exact entropy; None when no step is left ambiguous. Attribute a's search is seeded
    with ``(*seed_head, a, *seed_tail)``."""
    dataset, config, feats = ctx.dataset, ctx.config, ctx.feats
    target = ctx.estimator.prepare(x, columns, steps, rng)
    if target.steps.size == 0:
        return None
    gradient_target = target
    if target.steps.shape[0] > config.max_search_steps:
        episode, _ = dataset.step_index()
        keep_eps = _episodes_covering(episode[target.steps], config.max_search_steps, rng)
        subset = steps[np.isin(episode[steps], keep_eps)]
        gradient_target = ctx.estimator.prepare(x, columns, subset, rng)
    # The attributes are searched independently (each with its own seeded generator),
    # so a mapper may run them in parallel with results identical to a serial run.
    tasks = [
        SearchTask(dataset, attr, feats.discretizers[attr], target, gradient_target, feats.step_rows[steps], config,
                   (*seed_head, a_index, *seed_tail))
        for a_index, attr in enumerate(dataset.attribute_names)
    ]
    found = [cand for result in ctx.mapper.map(run_search_task, tasks) for cand in result]
    best = min(found, key=lambda cand: (round(cand.entropy, 12), cand.radius))
    disc = feats.discretizers[best.attribute]
    points = dataset.observations[best.attribute] / disc.spacing
    center, radius = _max_margin_ball(points, best.center, best.radius)
    return _Ball(best.attribute, tuple(float(v) for v in center * disc.spacing), float(radius * disc.spacing),
                 float(target.entropy()), float(best.entropy))


def _whole_entropy(estimator: Estimator, x: np.ndarray, columns: list[ParentColumn], seed: int) -> float:
    """H(X | columns) over every step. A fresh generator each time gives the KDE the same
    subsample, so the entropies reported before and after a unit differ by the unit alone."""
    return estimator.prepare(x, columns, np.arange(x.shape[0]), np.random.default_rng([seed, 7])).entropy()


def _structure_estimator(config: DiscoveryConfig) -> CountsEstimator:
    """The score Markov parents are selected by, for either estimator: the counts' held-out scores
    are exact and cheap, while the KDE's come from a subsample with a wide standard error."""
    return CountsEstimator(average_smoothing=config.smoothing == "average")


def _select_parents(
    ds: Dataset, estimator: Estimator, x: np.ndarray, feats: _Features, names: list[str], fit: np.ndarray,
    val: np.ndarray, config: DiscoveryConfig, fixed: Sequence[ParentColumn] = (), start: Sequence[str] = (),
) -> list[str]:
    """Greedy forward selection of Markov parents: add the parent with the best held-out
    cross-entropy while its gain is significant. ``fixed`` parents (memory units) are given;
    the selection starts from the parents in ``start`` (kept)."""
    chosen = list(start)
    prequential = config.guard == "prequential"
    blocks = _episode_blocks(ds, config.prequential_blocks, config.seed) if prequential else []
    seen = np.arange(x.shape[0]) if prequential else fit  # the steps the parents' evidence comes from
    while True:
        current = list(fixed) + [feats.parents[p] for p in chosen]
        if plugin_conditional_entropy(x[seen], group_ids([c.codes[seen] for c in current], seen.shape[0])) <= 1e-12:
            break  # X is already a function of the chosen parents on those steps
        scores = {}
        current_scores = _prequential_scores(estimator, x, current, blocks, config.seed) if prequential else None
        for name in names:
            if name not in chosen:
                after = current + [feats.parents[name]]
                if prequential:
                    # Lax, as parent_significance: the union bound over the candidates alone.
                    evidence = _prequential_evidence(estimator, x, current, after, blocks, config.seed,
                                                     before_scores=current_scores)
                    if evidence > math.log(len(names)):
                        scores[name] = evidence
                    continue
                gain, stderr = _heldout_gain(ds, estimator, x, current, after, fit, val, config.seed)
                if gain >= max(config.min_information_gain, config.parent_significance * stderr):
                    scores[name] = gain
        if not scores:
            break
        chosen.append(max(scores, key=lambda n: (scores[n], -names.index(n))))
    return chosen  # in selection order: the held-out back-off refines in this order


def _heldout_gain(
    ds: Dataset, estimator: Estimator, x: np.ndarray, before: list[ParentColumn], after: list[ParentColumn],
    fit: np.ndarray, val: np.ndarray, seed: int,
) -> tuple[float, float]:
    """Held-out drop in cross-entropy from ``before`` to ``after`` parents, and its standard error."""
    scores = (estimator.heldout(x, before, fit, val, seed), estimator.heldout(x, after, fit, val, seed))
    return _pooled_gain(ds, [scores])


def _prequential_evidence(
    estimator: Estimator, x: np.ndarray, before: list[ParentColumn], after: list[ParentColumn],
    blocks: list[np.ndarray], seed: int, before_scores: Sequence[HeldoutScore] | None = None,
) -> float:
    """Log likelihood ratio of ``after`` over ``before`` parents, each block of steps predicted from
    the blocks before it (prequential, Dawid 1984): the sum over blocks 2.. of the drop in log loss.

    ``before`` is given a latch that never fires, so that both sides have the same back-off levels:
    a level re-smooths the one before it, and with averaged strengths that alone predicts a little
    better on every step (noisy moves: ~20 nats for a unit that explains nothing).
    ``before_scores``: ``_prequential_scores(estimator, x, before, blocks, seed)``, where several
    ``after`` sets are compared with one ``before`` (parent selection): computed once, not per candidate."""
    if before_scores is None:
        before_scores = _prequential_scores(estimator, x, before, blocks, seed)
    total = 0.0
    for k in range(1, len(blocks)):
        a = before_scores[k - 1]
        b = estimator.heldout(x, after, np.concatenate(blocks[:k]), blocks[k], seed)
        total += float((a.weights * (a.losses - b.losses)).sum())
    return total


def _prequential_scores(
    estimator: Estimator, x: np.ndarray, before: list[ParentColumn], blocks: list[np.ndarray], seed: int,
) -> list[HeldoutScore]:
    """The ``before`` side of ``_prequential_evidence``, with its never-firing latch: one held-out
    score per block 2.., fitted on the blocks before it."""
    before = [*before, _never_column(x.shape[0])]
    return [estimator.heldout(x, before, np.concatenate(blocks[:k]), blocks[k], seed) for k in range(1, len(blocks))]


def _ball_cost(ds: Dataset, feats: _Features, prior: str) -> Callable[[MemoryUnit], float]:
    """``log(1 / prior(ball))`` of the prequential guard's union bound, per ball (``DiscoveryConfig.ball_prior``)."""
    if prior == "uniform":
        log_count = math.log(_ball_count(ds, feats))
        return lambda unit: log_count
    log_cells = math.log(max(1, sum(_occupied_cells(ds, feats, spec.name) for spec in ds.attributes)))

    def geometric(unit: MemoryUnit) -> float:
        # Radius in whole cells, at least one (the re-centred ball of one cell has half a cell).
        whole_cells = max(1, math.ceil(unit.radius / feats.discretizers[unit.attribute].spacing - 1e-6))
        return log_cells + whole_cells * math.log(2.0)

    return geometric


def _occupied_cells(ds: Dataset, feats: _Features, attribute: str) -> int:
    return int(np.unique(feats.discretizers[attribute].codes(ds.observations[attribute])).shape[0])


def _ball_count(ds: Dataset, feats: _Features) -> int:
    """How many balls the search chooses from, for the union bound of the prequential guard: per
    attribute, its occupied cells as centres times the radii in whole cells up to its diagonal."""
    count = 0
    for spec in ds.attributes:
        disc = feats.discretizers[spec.name]
        occupied = _occupied_cells(ds, feats, spec.name)
        diagonal = math.sqrt(sum(c * c for c in disc.cells_per_dim))
        count += occupied * max(1, math.ceil(diagonal))
    return max(count, 1)


def _pooled_gain(ds: Dataset, scores: Sequence[tuple[HeldoutScore, HeldoutScore]]) -> tuple[float, float]:
    """Mean drop in cross-entropy from each pair's first score to its second, pooled over the pairs
    (disjoint held-out steps, as the folds of the cross-fitted guard), and its standard error with
    steps clustered by episode (steps of one episode are not independent)."""
    weights = np.concatenate([a.weights for a, _ in scores])
    diff = np.concatenate([a.losses - b.losses for a, b in scores])
    steps = np.concatenate([a.steps for a, _ in scores])
    total = weights.sum()
    gain = float((weights * diff).sum() / total)
    episode, _ = ds.step_index()
    clusters = np.unique(episode[steps], return_inverse=True)[1].reshape(-1)
    residual = np.bincount(clusters, weights=weights * (diff - gain))
    return gain, float(np.sqrt((residual**2).sum()) / total)


def _memory_column(ds: Dataset, unit: MemoryUnit, step_rows: np.ndarray) -> ParentColumn:
    trace = latch_trace(unit.inside(ds.observations[unit.attribute]), ds.obs_offsets)[step_rows].astype(np.int64)
    return ParentColumn(unit.id, trace, trace[:, None].astype(np.float64), discrete=True, memory=True)


def _never_column(n_steps: int) -> ParentColumn:
    """A latch that never fires: a fold's search that found no ambiguous step adds nothing."""
    trace = np.zeros(n_steps, dtype=np.int64)
    return ParentColumn("never", trace, trace[:, None].astype(np.float64), discrete=True, memory=True)


def _episode_folds(ds: Dataset, k: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(train, test)`` flat step indices of ``k`` folds of episodes (at most one per episode)."""
    k = min(k, ds.n_episodes)
    fold_of = np.empty(ds.n_episodes, dtype=np.int64)
    fold_of[np.random.default_rng([seed, 31]).permutation(ds.n_episodes)] = np.arange(ds.n_episodes) % k
    episode, _ = ds.step_index()
    steps = np.arange(ds.n_steps)
    return [(steps[fold_of[episode] != fold], steps[fold_of[episode] == fold]) for fold in range(k)]


def _episode_blocks(ds: Dataset, k: int, seed: int) -> list[np.ndarray]:
    """Flat step indices of ``k`` blocks of whole episodes, in a seeded order (at most one per episode)."""
    k = min(k, ds.n_episodes)
    block_of = np.empty(ds.n_episodes, dtype=np.int64)
    order = np.random.default_rng([seed, 37]).permutation(ds.n_episodes)
    block_of[order] = np.arange(ds.n_episodes) * k // ds.n_episodes
    episode, _ = ds.step_index()
    steps = np.arange(ds.n_steps)
    return [steps[block_of[episode] == block] for block in range(k)]


def _episodes_covering(step_episodes: np.ndarray, budget: int, rng: np.random.Generator) -> np.ndarray:
    """A random set of episodes holding about ``budget`` of the given steps."""
    episodes, counts = np.unique(step_episodes, return_counts=True)
    order = rng.permutation(episodes.shape[0])
    cumulative = np.cumsum(counts[order])
    n = int(np.searchsorted(cumulative, budget)) + 1
    return episodes[order[:n]]


def _count_episodes(ds: Dataset, steps: np.ndarray) -> int:
    episode, _ = ds.step_index()
    return int(np.unique(episode[steps]).shape[0])


def describe(graph: CausalGraph) -> str:
    """A short human summary of a discovered graph."""
    lines = []
    stochastic = [v for v, h in graph.conditional_entropy.items() if v in graph.diagnostics.get("open", [])]
    lines.append("stochastic under a Markov model: " + (", ".join(stochastic) if stochastic else "none"))
    for unit in graph.memory_units:
        center = ", ".join(f"{c:.3g}" for c in unit.center)
        lines.append(
            f"  {unit.id}: {unit.attribute} in Ball([{center}], r={unit.radius:.3g}) explains {unit.target} "
            f"(information gain {unit.information_gain:.4g} nats)"
        )
    if not graph.memory_units:
        lines.append("  no memory unit found")
    for var, h in graph.conditional_entropy.items():
        mark = "" if math.isclose(h["markov"], h["final"]) else "  <- explained"
        lines.append(f"  H({var} | parents): markov {h['markov']:.4g} -> final {h['final']:.4g} nats{mark}")
    return "\n".join(lines)
