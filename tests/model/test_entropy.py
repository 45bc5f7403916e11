"""Entropy estimators against brute-force references on tiny inputs."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
import torch

from model.entropy import (
    SMOOTHING_GRID,
    CountsEstimator,
    KDEEstimator,
    ParentColumn,
    group_ids,
    plugin_conditional_entropy,
    soft_split_entropy,
)


def brute_conditional_entropy(x, *parents) -> float:
    """H(X | Y) by enumerating every configuration, straight from eq. 2."""
    n = len(x)
    keys = list(zip(*parents, strict=True)) if parents else [()] * n
    joint = Counter(zip(keys, x, strict=True))
    marginal = Counter(keys)
    return -sum(c / n * math.log(c / marginal[k]) for (k, _), c in joint.items())


def column(name: str, codes, discrete: bool = True, values=None) -> ParentColumn:
    codes = np.asarray(codes, dtype=np.int64)
    vals = np.asarray(values if values is not None else codes[:, None], dtype=np.float64)
    return ParentColumn(name, codes, vals.reshape(len(codes), -1), discrete=discrete)


@pytest.mark.parametrize("seed", range(5))
def test_plugin_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 3, 40)
    y1, y2 = rng.integers(0, 2, 40), rng.integers(0, 4, 40)
    groups = group_ids([y1, y2], 40)
    assert plugin_conditional_entropy(x, groups) == pytest.approx(brute_conditional_entropy(x, y1, y2))
    assert plugin_conditional_entropy(x, np.zeros(40, dtype=np.int64)) == pytest.approx(brute_conditional_entropy(x))


def test_group_ids_is_a_bijection_of_configurations() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.integers(-3, 3, 200), rng.integers(0, 10**12, 200)
    ids = group_ids([a, b], 200)
    pairs = {}
    for i, key in enumerate(zip(a, b, strict=True)):
        assert pairs.setdefault(key, ids[i]) == ids[i]
    assert len(set(pairs.values())) == len(pairs)


@pytest.mark.parametrize("seed", range(4))
def test_counts_target_exact_with_hard_bits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 60
    x, y = rng.integers(0, 2, n), rng.integers(0, 3, n)
    bits = rng.integers(0, 2, (5, n))
    target = CountsEstimator().prepare(x, [column("y", y)], np.arange(n), rng)
    assert target.entropy() == pytest.approx(brute_conditional_entropy(x, y))
    # entropy_with only needs the steps of ambiguous groups; the others cannot change it.
    h = target.entropy_with(torch.tensor(bits[:, target.steps], dtype=torch.float64)).numpy()
    for k in range(5):
        assert h[k] == pytest.approx(brute_conditional_entropy(x, y, bits[k]))


def test_relaxed_counts_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    n = 30
    x, y = rng.integers(0, 2, n), rng.integers(0, 2, n)
    target = CountsEstimator().prepare(x, [column("y", y)], np.arange(n), rng)
    soft = torch.rand(3, target.steps.shape[0], dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    soft = (0.1 + 0.8 * soft).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda b: target.entropy_with(b), (soft,))


def test_relaxed_ball_objective_gradient_matches_finite_differences() -> None:
    """d H / d(c, r) through the latch relaxation, the quantity gradient descent follows."""
    from model.discovery import _History
    from model.synthetic import GridTask, SyntheticOptions, generate

    ds = generate(GridTask.painting(), 30, seed=2, options=SyntheticOptions(noise=0.3))
    x = (ds.rewards > 0).astype(np.int64)
    rows = ds.current_obs_rows()
    press = ds.actions.copy()
    target = CountsEstimator().prepare(x, [column("a", press)], np.arange(ds.n_steps), np.random.default_rng(0))
    history = _History(ds, ds.observations["tool"], target.steps)
    history.padded = history.padded.to(torch.float64)
    del rows

    def objective(params: torch.Tensor) -> torch.Tensor:
        c, r = params[:, :3], params[:, 3]
        soft = torch.sigmoid((r.unsqueeze(1) - history.min_distance(c)) / 0.7)
        return target.entropy_with(soft)

    params = torch.tensor([[1.3, 2.7, 2.2, 1.1], [3.1, 0.4, 1.6, 2.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(objective, (params,), eps=1e-6, atol=1e-5)


def test_soft_split_reduces_to_plugin_for_hard_bits() -> None:
    rng = np.random.default_rng(4)
    x, g, b = rng.integers(0, 3, 50), rng.integers(0, 4, 50), rng.integers(0, 2, 50)
    joint = group_ids([g, x], 50)
    goj = np.zeros(joint.max() + 1, dtype=np.int64)
    goj[joint] = g
    counts = torch.from_numpy(np.bincount(joint).astype(float))
    bits = torch.tensor(b[None], dtype=torch.float64)
    h = soft_split_entropy(torch.from_numpy(joint), torch.from_numpy(goj), counts, bits, 50.0)
    assert float(h[0]) == pytest.approx(brute_conditional_entropy(x, g, b))


def brute_kde_entropy(x, y_cont, y_disc, soft, w, smoothing) -> float:
    """Leave-one-out Nadaraya-Watson estimate with a Laplace kernel, by double loop. ``soft[i]``: step
    i's membership of the latch state m = 1 (0 or 1 for a hard latch; in between for the relaxed
    estimate that gradient descent differentiates): state m weighs neighbour j by its membership of m,
    and step i's loss under m counts with its own membership of m."""
    n = len(x)
    prior = Counter(x)
    total = 0.0
    for i in range(n):
        for member in (soft, 1.0 - soft):
            num = den = 0.0
            for j in range(n):
                if j == i or y_disc[i] != y_disc[j]:
                    continue
                k = math.exp(-w * float(np.linalg.norm(y_cont[i] - y_cont[j]))) * member[j]
                den += k
                num += k * (x[i] == x[j])
            total -= member[i] * math.log((num + smoothing * prior[x[i]] / n) / (den + smoothing))
    return total / n


def test_kde_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    n = 25
    x = rng.integers(0, 2, n)
    y = rng.normal(size=(n, 2))
    a = rng.integers(0, 2, n)
    bits = rng.integers(0, 2, n)
    est = KDEEstimator(bandwidth=1.5, max_points=1000, smoothing=0.1)
    parents = [ParentColumn("y", np.zeros(n, dtype=np.int64), y, discrete=False), column("a", a)]
    target = est.prepare(x, parents, np.arange(n), rng)
    assert target.entropy() == pytest.approx(brute_kde_entropy(x, y, a, np.zeros(n), 1.5, 0.1))
    h = target.entropy_with(torch.tensor(bits[target.steps][None], dtype=torch.float64))
    assert float(h[0]) == pytest.approx(brute_kde_entropy(x, y, a, bits, 1.5, 0.1))


def test_relaxed_kde_matches_brute_force_on_soft_memberships() -> None:
    rng = np.random.default_rng(6)
    n = 20
    x = rng.integers(0, 3, n)
    y = rng.normal(size=(n, 2))
    est = KDEEstimator(bandwidth=1.0, max_points=1000, smoothing=0.1)
    target = est.prepare(x, [ParentColumn("y", np.zeros(n, dtype=np.int64), y, discrete=False)], np.arange(n), rng)
    assert target.steps.tolist() == list(range(n))  # no subsample: every step, in order
    soft = rng.uniform(size=(3, n))  # three candidates' memberships, the last rounded to a hard latch
    soft[2] = np.round(soft[2])
    h = target.entropy_with(torch.tensor(soft, dtype=torch.float64))
    expected = [brute_kde_entropy(x, y, np.zeros(n), s, 1.0, 0.1) for s in soft]
    assert h.tolist() == pytest.approx(expected, rel=1e-9)


def test_kde_subsample_is_weighted_and_bounded() -> None:
    rng = np.random.default_rng(0)
    n = 3000
    x = (rng.random(n) < 0.02).astype(np.int64)
    parents = [column("a", rng.integers(0, 3, n))]
    est = KDEEstimator(max_points=400)
    target = est.prepare(x, parents, np.arange(n), rng)
    assert target.steps.shape[0] <= 400
    assert x[target.steps].sum() == x.sum()  # the rare outcome is kept whole
    exact = brute_conditional_entropy(x, parents[0].codes)
    assert target.entropy() == pytest.approx(exact, abs=0.03)


@pytest.mark.parametrize("estimator", [CountsEstimator(), CountsEstimator(average_smoothing=True),
                                       KDEEstimator(max_points=500)], ids=["counts", "counts-average", "kde"])
def test_heldout_prefers_the_true_parent(estimator) -> None:
    rng = np.random.default_rng(3)
    n = 2000
    y, noise = rng.integers(0, 3, n), rng.integers(0, 3, n)
    x = np.where(rng.random(n) < 0.9, y, rng.integers(0, 3, n))
    fit, val = np.arange(0, 1400), np.arange(1400, n)
    true = estimator.heldout(x, [column("y", y)], fit, val, 0).cross_entropy
    wrong = estimator.heldout(x, [column("z", noise)], fit, val, 0).cross_entropy
    none = estimator.heldout(x, [], fit, val, 0).cross_entropy
    assert true < none - 0.3
    assert wrong > none - 0.01


def brute_backoff(x_fit, y_fit, x_eval, y_eval, average: bool) -> np.ndarray:
    """One parent's back-off, straight from its definition: the smoothed marginal, each strength's
    leave-one-out likelihood on the fit steps, the best strength or the likelihood-weighted average."""
    values = sorted(set(x_fit) | set(x_eval))
    k, n = len(values), len(x_fit)

    def marginal(v, drop: bool) -> float:
        count = sum(1 for u in x_fit if u == v) - (1 if drop else 0)
        return (count + 0.5) / (n - (1 if drop else 0) + 0.5 * k)

    def predict(a: float, x_i, y_i, prior: float, drop: bool) -> float:
        same = [u for u, y in zip(x_fit, y_fit, strict=True) if y == y_i]
        hits = sum(1 for u in same if u == x_i) - (1 if drop else 0)
        return (hits + a * prior) / (len(same) - (1 if drop else 0) + a)

    lls = [sum(math.log(predict(a, xi, yi, marginal(xi, True), True)) for xi, yi in zip(x_fit, y_fit, strict=True))
           for a in SMOOTHING_GRID]
    if average:
        top = max(lls)
        weights = [math.exp(ll - top) for ll in lls]
        weights = [w / sum(weights) for w in weights]
    else:
        weights = [1.0 if i == int(np.argmax(lls)) else 0.0 for i in range(len(lls))]
    return np.array([-math.log(sum(w * predict(a, xi, yi, marginal(xi, False), False)
                                   for w, a in zip(weights, SMOOTHING_GRID, strict=True)))
                     for xi, yi in zip(x_eval, y_eval, strict=True)])


@pytest.mark.parametrize("average", [False, True], ids=["select", "average"])
def test_heldout_backoff_matches_brute_force(average: bool) -> None:
    rng = np.random.default_rng(11)
    n = 60
    y = rng.integers(0, 3, n)
    x = np.where(rng.random(n) < 0.8, y % 2, rng.integers(0, 3, n))
    fit, val = np.arange(0, 40), np.arange(40, n)
    score = CountsEstimator(average_smoothing=average).heldout(x, [column("y", y)], fit, val, 0)
    expected = brute_backoff(list(x[fit]), list(y[fit]), list(x[val]), list(y[val]), average)
    assert np.allclose(score.losses, expected, rtol=1e-10)


def test_averaged_strengths_hedge_against_an_outcome_a_context_has_not_shown() -> None:
    """A rare reward: the fit steps show it in context 0 only; a held-out reward in context 1 costs
    about log(n / a_min) nats with the selected strength and far less with the averaged ones."""
    fit_x = np.array([1, 1] + [0] * 98 + [0] * 400)
    fit_y = np.array([0] * 100 + [1] * 400)
    x = np.concatenate([fit_x, [1, 0, 0]])
    y = np.concatenate([fit_y, [1, 1, 0]])
    fit, val = np.arange(500), np.arange(500, 503)
    select = CountsEstimator().heldout(x, [column("y", y)], fit, val, 0).losses
    average = CountsEstimator(average_smoothing=True).heldout(x, [column("y", y)], fit, val, 0).losses
    assert select[0] > 9.0  # the surprise, with the smallest strength selected
    assert average[0] < select[0] - 3.0
    assert average[1] < 0.05 and select[1] < 0.05  # the outcomes seen stay cheap either way
