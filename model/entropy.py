"""Conditional-entropy estimators: frequency counts and the paper's Laplace KDE.

Both estimate ``H(X | Y_1..Y_m)`` (paper, eq. 2) for a categorical target ``X``
(an attribute's next cell, or the reward value) from samples, and both offer the
same three operations that discovery needs:

* ``entropy()`` — the estimate for the current parents;
* ``entropy_with(bits)`` — the estimate after adding one more binary parent, for
  ``K`` candidate parents at once; ``bits`` is a ``(K, S)`` tensor in ``[0, 1]``, so
  soft (relaxed) memberships give a differentiable objective (paper, section
  "Searching for causes of uncertainty") and hard ones the exact estimate;
* ``heldout`` — fit on some episodes, score on others: the honest
  number that guards against spurious parents.

Counts: ``H = -(1/N) sum_{y,x} n(y, x) log(n(y, x) / n(y))``. Only "ambiguous"
parent configurations (those seen with more than one value of ``X``) contribute,
so ``entropy_with`` works on those steps alone — exactly.

KDE: eq. 1 with a Laplace kernel ``exp(-w ||y - y_j||)`` over the continuous
parents (discrete parents — the action, memory bits — enter as indicator kernels)
and ``X`` categorical. It is a leave-one-out estimate
``H = -sum_i v_i log p(x_i | y_i) / sum_i v_i`` on a stratified subsample with
inverse-inclusion weights ``v_i``, since the kernel sums are quadratic in samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from model.errors import ConfigError

DTYPE = torch.float64
SMOOTHING_GRID = (0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0)
"""Candidate back-off strengths for held-out scoring (chosen per parent by leave-one-out)."""


@dataclass(frozen=True)
class ParentColumn:
    """One parent variable, read at the step's time ``t``."""

    name: str
    codes: np.ndarray
    """``(N,)`` int64 discretised value (counts estimator)."""
    values: np.ndarray
    """``(N, d)`` float64 value scaled to cell units (KDE)."""
    discrete: bool
    """Discrete parents (action, memory) use an indicator kernel in the KDE."""
    memory: bool = False
    """A memory unit's latch (rather than an observed variable)."""


@dataclass(frozen=True)
class HeldoutScore:
    """Per-step log loss ``-log p(x | parents)`` on held-out steps (weighted when subsampled)."""

    steps: np.ndarray
    losses: np.ndarray
    weights: np.ndarray

    @property
    def cross_entropy(self) -> float:
        return float((self.weights * self.losses).sum() / self.weights.sum())


def group_ids(columns: list[np.ndarray], n: int) -> np.ndarray:
    """Dense ``(n,)`` id of the joint configuration of several ``(n,)`` code columns."""
    if not columns:
        return np.zeros(n, dtype=np.int64)
    key = np.zeros(n, dtype=np.int64)
    cardinality = 1
    for column in columns:
        values = np.asarray(column, dtype=np.int64)
        low, high = (int(values.min()), int(values.max())) if n else (0, 0)
        size = high - low + 1
        if cardinality * size >= 2**62:  # re-densify before the key would overflow
            key = np.unique(key, return_inverse=True)[1].reshape(-1).astype(np.int64)
            cardinality = int(key.max()) + 1 if n else 1
        key = key * size + (values - low)
        cardinality *= size
    return _densify(key, cardinality)


def _densify(key: np.ndarray, cardinality: int) -> np.ndarray:
    """Map keys in ``[0, cardinality)`` to ``0..G-1`` in increasing key order."""
    if cardinality <= 4 * key.shape[0] + 1_000_000:  # linear time: a lookup table beats sorting
        present = np.zeros(cardinality, dtype=np.int64)
        present[key] = 1
        return (np.cumsum(present) - 1)[key]
    return np.unique(key, return_inverse=True)[1].reshape(-1).astype(np.int64)


def plugin_conditional_entropy(x: np.ndarray, groups: np.ndarray) -> float:
    """Plug-in ``H(X | G)`` in nats from ``(N,)`` codes (eq. 2 with frequency estimates)."""
    x = np.asarray(x, dtype=np.int64)
    groups = np.asarray(groups, dtype=np.int64)
    n = x.shape[0]
    if n == 0:
        return 0.0
    joint = group_ids([groups, x], n)
    n_joint = np.bincount(joint).astype(np.float64)
    # Each joint cell belongs to one group: look up n(y) for it.
    first = np.zeros(n_joint.shape[0], dtype=np.int64)
    first[joint] = groups
    n_group = np.bincount(groups).astype(np.float64)[first]
    return float(-(n_joint * np.log(n_joint / n_group)).sum() / n)


def soft_split_entropy(
    joint: torch.Tensor, group_of_joint: torch.Tensor, n_joint: torch.Tensor, bits: torch.Tensor, normaliser: float
) -> torch.Tensor:
    """``H(X | G, B)`` for ``K`` candidate binary parents ``B`` with soft values.

    joint: ``(S,)`` index of the step's (group, x) cell; group_of_joint: ``(J,)``;
    n_joint: ``(J,)`` counts of each cell; bits: ``(K, S)`` in [0, 1]. Returns ``(K,)``.
    Soft counts ``n(y, b=1, x) = sum_s [cell_s = (y, x)] bits_s`` make the
    estimate differentiable in the bits (the relaxation of section IV-B).
    """
    K = bits.shape[0]
    J = n_joint.shape[0]
    G = int(group_of_joint.max().item()) + 1 if J else 0
    n1 = torch.zeros(K, J, dtype=bits.dtype).index_add_(1, joint, bits)
    n0 = n_joint.to(bits.dtype).unsqueeze(0) - n1
    g1 = torch.zeros(K, G, dtype=bits.dtype).index_add_(1, group_of_joint, n1)[:, group_of_joint]
    g0 = torch.zeros(K, G, dtype=bits.dtype).index_add_(1, group_of_joint, n0)[:, group_of_joint]
    h = -(torch.xlogy(n1, n1) - torch.xlogy(n1, g1) + torch.xlogy(n0, n0) - torch.xlogy(n0, g0)).sum(dim=1)
    return h / normaliser


class TargetModel(Protocol):
    """An estimator prepared for one target over one set of episodes."""

    steps: np.ndarray
    """``(S,)`` flat step indices that ``entropy_with`` needs bits for."""

    def entropy(self) -> float: ...

    def entropy_with(self, bits: torch.Tensor) -> torch.Tensor: ...


class Estimator(Protocol):
    """A way to estimate conditional entropies (the swappable seam of discovery)."""

    @property
    def name(self) -> str: ...

    def prepare(
        self, x: np.ndarray, parents: list[ParentColumn], steps: np.ndarray, rng: np.random.Generator
    ) -> TargetModel:
        """Prepare ``H(X | parents)`` over the given flat ``steps``."""
        ...

    def heldout(
        self, x: np.ndarray, parents: list[ParentColumn], fit_steps: np.ndarray, eval_steps: np.ndarray, seed: int
    ) -> HeldoutScore:
        """``-log p(x | parents)`` on ``eval_steps`` of a model fitted on ``fit_steps``.

        Calls with the same steps and seed score the same held-out steps, whatever the
        memory parents, so that two parent sets can be compared step by step.
        """
        ...


# -- counts -------------------------------------------------------------------------------------
class CountsTarget:
    def __init__(self, x: np.ndarray, groups: np.ndarray, steps: np.ndarray) -> None:
        self._n = int(steps.shape[0])
        self._h = plugin_conditional_entropy(x, groups)
        # Keep only steps of ambiguous groups: a group seen with one x value stays at
        # zero entropy whatever bit is added, so the other steps cannot matter.
        distinct = np.zeros(int(groups.max()) + 1 if groups.size else 0, dtype=np.int64)
        pairs = np.unique(np.stack([groups, x], axis=1), axis=0)
        np.add.at(distinct, pairs[:, 0], 1)
        keep = distinct[groups] > 1
        self.steps = steps[keep]
        joint = group_ids([groups[keep], x[keep]], int(keep.sum()))
        group_of_joint = np.zeros(int(joint.max()) + 1 if joint.size else 0, dtype=np.int64)
        group_of_joint[joint] = group_ids([groups[keep]], int(keep.sum()))
        self._joint = torch.from_numpy(joint)
        self._group_of_joint = torch.from_numpy(group_of_joint)
        self._n_joint = torch.from_numpy(np.bincount(joint, minlength=group_of_joint.shape[0]).astype(np.float64))

    def entropy(self) -> float:
        return self._h

    def entropy_with(self, bits: torch.Tensor) -> torch.Tensor:
        if self.steps.size == 0:
            return torch.zeros(bits.shape[0], dtype=bits.dtype) + 0.0 * bits.sum(dim=1)
        return soft_split_entropy(self._joint, self._group_of_joint, self._n_joint, bits, float(self._n))


@dataclass(frozen=True)
class CountsEstimator:
    """Frequency counts over discretised values (exact counts for gridded data)."""

    name: str = "counts"
    average_smoothing: bool = False
    """Held-out scoring: average each back-off level over the strengths of ``SMOOTHING_GRID``, weighted
    by their leave-one-out likelihood, instead of using the single best one. The best one is often the
    smallest (sparse contexts look deterministic), and then an outcome that a context has not shown yet
    costs about ``log(n / a)`` nats; the average hedges, which matters for rare rewards."""

    def prepare(
        self, x: np.ndarray, parents: list[ParentColumn], steps: np.ndarray, rng: np.random.Generator
    ) -> CountsTarget:
        groups = group_ids([p.codes[steps] for p in parents], steps.shape[0])
        return CountsTarget(np.asarray(x)[steps], groups, steps)

    def heldout(
        self, x: np.ndarray, parents: list[ParentColumn], fit_steps: np.ndarray, eval_steps: np.ndarray, seed: int
    ) -> HeldoutScore:
        both = np.concatenate([fit_steps, eval_steps])
        values = np.unique(np.asarray(x)[both], return_inverse=True)[1].reshape(-1)
        n_fit = fit_steps.shape[0]
        x_fit, x_eval = values[:n_fit], values[n_fit:]
        n_values = int(values.max()) + 1
        # Hierarchical back-off: each observed parent refines the estimate of the parents before it,
        #   p_k(x | y_1..y_k) = (n(y_1..y_k, x) + a_k p_{k-1}(x | y_1..y_{k-1})) / (n(y_1..y_k) + a_k),
        # from a smoothed marginal; memory units next to each other in the list refine it in a single
        # level. The strength a_k is chosen by leave-one-out likelihood on the fit episodes
        # (empirical Bayes), so rare outcomes in sparse cells are not overconfidently ruled out; a
        # parent that only fits noise loses held-out likelihood. One level for the units: where the
        # fit steps of a context are deterministic, leave-one-out picks the smallest a_k and each
        # level multiplies 1 - p by about a_k / n; a level per unit made four correct lug-nut units
        # cost a rewarded step of a new approach e^-46 against e^-26 without them (MuJoCo tire).
        counts_x = np.bincount(x_fit, minlength=n_values).astype(np.float64)
        p_eval = ((counts_x + 0.5) / (n_fit + 0.5 * n_values))[x_eval]
        p_fit = ((counts_x - 1.0 + 0.5) / (n_fit - 1.0 + 0.5 * n_values))[x_fit]  # leave-one-out
        for level in _backoff_levels(parents):
            groups = group_ids([c.codes[both] for c in level], both.shape[0])
            g_fit, g_eval = groups[:n_fit], groups[n_fit:]
            n_groups = int(groups.max()) + 1
            n_joint = np.bincount(g_fit * n_values + x_fit, minlength=n_groups * n_values).astype(np.float64)
            n_group = np.bincount(g_fit, minlength=n_groups).astype(np.float64)
            joint_fit = n_joint[g_fit * n_values + x_fit] - 1.0
            group_fit = n_group[g_fit] - 1.0
            lls = [float(np.log((joint_fit + a * p_fit) / (group_fit + a)).sum()) for a in SMOOTHING_GRID]
            joint_eval, group_eval = n_joint[g_eval * n_values + x_eval], n_group[g_eval]
            if self.average_smoothing:  # posterior weights of the strengths, flat prior on the grid
                weights = np.exp(np.asarray(lls) - max(lls))
                weights /= weights.sum()
                pairs = list(zip(weights, SMOOTHING_GRID, strict=True))
                p_fit, p_eval = (sum(w * (joint_fit + a * p_fit) / (group_fit + a) for w, a in pairs),
                                 sum(w * (joint_eval + a * p_eval) / (group_eval + a) for w, a in pairs))
            else:
                best_a = SMOOTHING_GRID[int(np.argmax(lls))]  # the first of equals, as a strict > scan
                p_fit = (joint_fit + best_a * p_fit) / (group_fit + best_a)
                p_eval = (joint_eval + best_a * p_eval) / (group_eval + best_a)
        return HeldoutScore(eval_steps, -np.log(p_eval), np.ones(eval_steps.shape[0]))


def _backoff_levels(parents: list[ParentColumn]) -> list[list[ParentColumn]]:
    """The parent sets of the held-out back-off, coarse to fine: one more parent per level, in the
    given order, except that consecutive memory units enter together, as one level."""
    levels: list[list[ParentColumn]] = []
    for k, column in enumerate(parents):
        if column.memory and k > 0 and parents[k - 1].memory:
            levels[-1] = parents[: k + 1]
        else:
            levels.append(parents[: k + 1])
    return levels


# -- KDE ----------------------------------------------------------------------------------------
def stratified_sample(
    x: np.ndarray, contested: np.ndarray, steps: np.ndarray, budget: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Sample at most ``budget`` of ``steps``, stratified by (x value, contested).

    Returns the sampled steps and their inverse-inclusion weights, so that weighted
    sums over the sample are unbiased for sums over all steps.
    """
    if steps.shape[0] <= budget:
        return steps, np.ones(steps.shape[0])
    strata = group_ids([x[steps], contested[steps].astype(np.int64)], steps.shape[0])
    sizes = np.bincount(strata)
    # Equal share per stratum first (rare strata are kept whole), the rest proportional.
    order = np.argsort(sizes)
    quota = np.zeros_like(sizes)
    remaining = budget
    for rank, s in enumerate(order):
        share = remaining // (len(order) - rank)
        quota[s] = min(sizes[s], share)
        remaining -= quota[s]
    chosen, weights = [], []
    for s in range(sizes.shape[0]):
        members = steps[strata == s]
        pick = rng.choice(members.shape[0], size=int(quota[s]), replace=False)
        chosen.append(members[np.sort(pick)])
        weights.append(np.full(int(quota[s]), sizes[s] / max(quota[s], 1)))
    return np.concatenate(chosen), np.concatenate(weights)


def laplace_kernel(
    parents: list[ParentColumn], rows_a: np.ndarray, rows_b: np.ndarray, bandwidth: float
) -> torch.Tensor:
    """``(A, B)`` product kernel: Laplace ``exp(-w ||y_a - y_b||)`` on continuous parents (eq. 1),
    indicator on discrete ones."""
    kernel = torch.ones(rows_a.shape[0], rows_b.shape[0], dtype=DTYPE)
    distance = torch.zeros_like(kernel)
    for p in parents:
        if p.discrete:
            kernel = kernel * torch.from_numpy(p.codes[rows_a][:, None] == p.codes[rows_b][None, :]).to(DTYPE)
        else:
            a = torch.from_numpy(p.values[rows_a])
            b = torch.from_numpy(p.values[rows_b])
            distance = distance + torch.cdist(a, b)
    return kernel * torch.exp(-bandwidth * distance)


class KDETarget:
    def __init__(
        self, x: np.ndarray, parents: list[ParentColumn], steps: np.ndarray, weights: np.ndarray,
        bandwidth: float, smoothing: float,
    ) -> None:
        self.steps = steps
        values = np.unique(x[steps], return_inverse=True)[1].reshape(-1)
        self._onehot = torch.nn.functional.one_hot(torch.from_numpy(values), int(values.max()) + 1).to(DTYPE)
        self._weights = torch.from_numpy(weights).to(DTYPE)
        kernel = laplace_kernel(parents, steps, steps, bandwidth)
        kernel.fill_diagonal_(0.0)  # leave-one-out
        self._kernel = kernel * self._weights.unsqueeze(0)
        same = torch.from_numpy(values[:, None] == values[None, :]).to(DTYPE)
        self._same_kernel = self._kernel * same  # K_ij [x_j = x_i]
        # Sums over j with pi_j = 1 for every j: the m = 0 sums are these minus the m = 1 sums.
        self._den_all = self._kernel.sum(dim=1)  # (S,)
        self._num_all = self._same_kernel.sum(dim=1)  # (S,)
        marginal = (self._weights.unsqueeze(1) * self._onehot).sum(0)
        self._prior = (marginal / marginal.sum())[values]
        self._smoothing = smoothing
        self._h = float(self.entropy_with(torch.ones(1, steps.shape[0], dtype=DTYPE))[0])

    def entropy(self) -> float:
        return self._h

    def entropy_with(self, bits: torch.Tensor) -> torch.Tensor:
        bits = bits.to(DTYPE)  # (K, S) soft memberships pi_kj of m = 1
        # den[k, i] = sum_j K_ij pi_kj ; num[k, i] = sum_j K_ij pi_kj [x_j = x_i]  (m = 1)
        den_on = bits @ self._kernel.T
        num_on = bits @ self._same_kernel.T
        # m = 0 weighs j by 1 - pi_kj: the all-ones sums minus the m = 1 sums, which halves the
        # (K, S) x (S, S) products (float64: the difference loses nothing that matters here).
        den_off = self._den_all - den_on
        num_off = self._num_all - num_on
        total = torch.zeros(bits.shape[0], dtype=DTYPE)
        for state, num, den in ((bits, num_on, den_on), (1.0 - bits, num_off, den_off)):
            p = (num + self._smoothing * self._prior) / (den + self._smoothing)
            total = total - (state * torch.log(p) * self._weights).sum(dim=1)
        return total / self._weights.sum()


@dataclass(frozen=True)
class KDEEstimator:
    """The paper's kernel density estimate (eq. 1) with a Laplace kernel of bandwidth ``w``."""

    bandwidth: float = 4.0
    """``w`` of eq. 1, in inverse cell units (continuous parents are scaled by their cell spacing)."""
    max_points: int = 1500
    """Size of the stratified subsample the quadratic kernel sums run on."""
    smoothing: float = 0.05
    """Pseudo-count of the prior in every conditional estimate (avoids log 0)."""
    name: str = "kde"

    def __post_init__(self) -> None:
        if self.bandwidth <= 0:
            raise ConfigError("must be > 0", field="kde_bandwidth")
        if self.max_points < 10:
            raise ConfigError("must be >= 10", field="kde_max_points")

    def _contested(self, x: np.ndarray, parents: list[ParentColumn], steps: np.ndarray) -> np.ndarray:
        # Steps whose discretised parents were seen with several x values: where the
        # estimate is uncertain, and so where the sample should concentrate.
        contested = np.zeros(x.shape[0], dtype=bool)
        groups = group_ids([p.codes[steps] for p in parents], steps.shape[0])
        pairs = np.unique(np.stack([groups, x[steps]], axis=1), axis=0)
        distinct = np.bincount(pairs[:, 0], minlength=int(groups.max()) + 1)
        contested[steps] = distinct[groups] > 1
        return contested

    def prepare(
        self, x: np.ndarray, parents: list[ParentColumn], steps: np.ndarray, rng: np.random.Generator
    ) -> KDETarget:
        x = np.asarray(x)
        # Strata from the observed parents only: with the same generator state, adding a memory
        # unit keeps the same subsample, so entropies before and after it are comparable.
        observed = [p for p in parents if not p.memory]
        sample, weights = stratified_sample(x, self._contested(x, observed, steps), steps, self.max_points, rng)
        return KDETarget(x, parents, sample, weights, self.bandwidth, self.smoothing)

    def heldout(
        self, x: np.ndarray, parents: list[ParentColumn], fit_steps: np.ndarray, eval_steps: np.ndarray, seed: int
    ) -> HeldoutScore:
        x = np.asarray(x)
        rng = np.random.default_rng(seed)
        # Strata from the observed parents only, so adding a memory unit keeps the same sample.
        observed = [p for p in parents if not p.memory]
        contested = self._contested(x, observed, np.concatenate([fit_steps, eval_steps]))
        fit, fit_w = stratified_sample(x, contested, fit_steps, self.max_points, rng)
        ev, ev_w = stratified_sample(x, contested, eval_steps, self.max_points, rng)
        values, inverse = np.unique(x[np.concatenate([fit, ev])], return_inverse=True)
        inverse = inverse.reshape(-1)
        onehot = torch.nn.functional.one_hot(torch.from_numpy(inverse), values.shape[0]).to(DTYPE)
        fit_hot, ev_hot = onehot[: fit.shape[0]], onehot[fit.shape[0]:]
        w_fit = torch.from_numpy(fit_w).to(DTYPE)
        prior = (w_fit.unsqueeze(1) * fit_hot).sum(0) + 0.5
        prior = prior / prior.sum()
        kernel = laplace_kernel(parents, ev, fit, self.bandwidth) * w_fit.unsqueeze(0)
        num = ((kernel @ fit_hot) * ev_hot).sum(1)
        den = kernel.sum(1)
        p = (num + self.smoothing * (ev_hot @ prior)) / (den + self.smoothing)
        return HeldoutScore(ev, -torch.log(p).numpy(), ev_w)


def make_estimator(
    name: str, *, kde_bandwidth: float = 4.0, kde_max_points: int = 1500, average_smoothing: bool = False
) -> Estimator:
    if name == "counts":
        return CountsEstimator(average_smoothing=average_smoothing)
    if name == "kde":
        return KDEEstimator(bandwidth=kde_bandwidth, max_points=kde_max_points)
    raise ConfigError(f"unknown estimator {name!r} (counts or kde)", field="estimator")
