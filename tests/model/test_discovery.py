"""Discovery (Algorithm 1) on synthetic tasks with known hidden causes."""

from __future__ import annotations

import json
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from model.discovery import DiscoveryConfig, describe, discover
from model.errors import ConfigError, DatasetError
from model.graph import CausalGraph
from model.synthetic import GridTask, SyntheticOptions, generate

KDE = {"estimator": "kde"}
CROSSFIT = {"guard": "crossfit"}
PREQUENTIAL = {"guard": "prequential", "smoothing": "average"}
GEOMETRIC = {**PREQUENTIAL, "ball_prior": "geometric"}
SWAP = {**PREQUENTIAL, "swap_units": True}
REFIT = {**SWAP, "refit_units": True}


def units_near(graph: CausalGraph, cells, tolerance: float = 0.5) -> list[int]:
    """For each expected cell, how many units are centred within ``tolerance`` of it."""
    return [
        sum(np.linalg.norm(np.array(u.center) - np.array(cell)) <= tolerance for u in graph.memory_units)
        for cell in cells
    ]


@pytest.mark.parametrize("config", [{}, KDE, CROSSFIT, PREQUENTIAL], ids=["counts", "kde", "crossfit", "prequential"])
def test_gridded_painting_finds_the_bucket(config) -> None:
    task = GridTask.painting(bucket=(1, 3, 2))
    graph = discover(generate(task, 300, seed=1), DiscoveryConfig(seed=0, **config))
    assert len(graph.memory_units) == 1
    unit = graph.memory_units[0]
    assert unit.attribute == "tool" and unit.target == "reward"
    assert np.linalg.norm(np.array(unit.center) - np.array(task.events[0])) <= 0.5
    assert 0 < unit.radius < 1.0  # holds the bucket cell and no neighbour
    assert unit.id in graph.parents("reward")
    h = graph.conditional_entropy["reward"]
    assert h["final"] < h["markov"]
    assert unit.information_gain == pytest.approx(h["markov"] - h["final"])


def test_gridded_painting_counts_explains_the_reward_fully() -> None:
    graph = discover(generate(GridTask.painting(), 300, seed=1), DiscoveryConfig(seed=0))
    assert graph.conditional_entropy["reward"]["final"] == pytest.approx(0.0, abs=1e-12)
    assert set(graph.parents("reward")) == {"tool", "action", "M0"}
    assert graph.conditional_entropy["tool"]["markov"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("config", [{}, CROSSFIT, PREQUENTIAL, GEOMETRIC, SWAP, REFIT],
                         ids=["holdout", "crossfit", "prequential", "prequential-geometric", "prequential-swap",
                              "prequential-refit"])
def test_gridded_tire_finds_one_unit_per_nut(config) -> None:
    task = GridTask.tire()
    graph = discover(generate(task, 1000, seed=1), DiscoveryConfig(seed=0, **config))
    assert len(graph.memory_units) == 4
    assert units_near(graph, task.events) == [1, 1, 1, 1]
    assert all(u.target == "reward" for u in graph.memory_units)
    assert graph.conditional_entropy["reward"]["final"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("config", [{}, KDE], ids=["counts", "kde"])
def test_continuous_noisy_painting(config) -> None:
    task = GridTask.painting(bucket=(3, 1, 2))
    data = generate(task, 400, seed=2, options=SyntheticOptions(noise=0.1))
    graph = discover(data, DiscoveryConfig(seed=0, **config))
    assert units_near(graph, task.events) == [1]
    assert len(graph.memory_units) == 1


@pytest.mark.parametrize("config", [{}, KDE, CROSSFIT, {**KDE, **CROSSFIT}, PREQUENTIAL, GEOMETRIC],
                         ids=["counts", "kde", "crossfit", "kde-crossfit", "prequential", "prequential-geometric"])
def test_pure_noise_reward_gives_no_unit(config) -> None:
    data = generate(GridTask.painting(), 300, seed=4, options=SyntheticOptions(noise_reward=0.05))
    graph = discover(data, DiscoveryConfig(seed=0, **config))
    assert "reward" in graph.diagnostics["open"]  # it is stochastic ...
    assert graph.memory_units == []  # ... but nothing in the past explains it


@pytest.mark.parametrize("config", [{}, CROSSFIT, PREQUENTIAL, GEOMETRIC],
                         ids=["holdout", "crossfit", "prequential", "prequential-geometric"])
def test_distractor_neither_creates_units_nor_hides_the_cause(config) -> None:
    task = GridTask.painting(bucket=(1, 1, 3))
    data = generate(task, 400, seed=5, options=SyntheticOptions(distractor=True))
    graph = discover(data, DiscoveryConfig(seed=0, **config))
    assert [u.attribute for u in graph.memory_units] == ["tool"]
    assert units_near(graph, task.events) == [1]
    assert "ball" not in graph.parents("reward")
    assert "ball" not in graph.parents("tool")


def test_a_seldom_visited_cause_is_found() -> None:
    """The bucket sits at the far end of a corridor that random walks seldom reach."""
    from model.memory import MemoryUnit, memory_values

    task = GridTask("painting", (15, 2, 2), ((13, 1, 1),), start=(0, 0, 0))
    data = generate(task, 3000, seed=3)
    truth = MemoryUnit("truth", "tool", (13.0, 1.0, 1.0), 0.5, "reward")
    latch = memory_values([truth], data.observations, data.obs_offsets)[:, 0]
    visited = latch[data.obs_offsets[1:] - 1].mean()
    assert visited < 0.05  # the premise: few episodes ever get there
    graph = discover(data, DiscoveryConfig(seed=0))
    assert units_near(graph, task.events) == [1]
    # The paper's sampling rule alone (centres drawn from the data) misses it here.
    paper_only = discover(data, DiscoveryConfig(seed=0, cell_seeds=0))
    assert units_near(paper_only, task.events) == [0]


def test_the_cross_fitted_guard_finds_the_cause_where_one_held_out_share_is_too_small() -> None:
    """60 episodes: the held-out share (18 episodes) often holds too few rewarded steps for the
    bucket's gain to clear the guard; scored on every episode once, it clears it every time."""
    task = GridTask.painting(bucket=(1, 3, 2))
    found = {"holdout": 0, "crossfit": 0}
    for seed in range(10):
        data = generate(task, 60, seed=500 + seed)
        for guard in found:
            graph = discover(data, DiscoveryConfig(seed=seed, guard=guard))  # type: ignore[arg-type]
            found[guard] += units_near(graph, task.events) == [1] and len(graph.memory_units) == 1
    assert found["crossfit"] == 10
    assert found["holdout"] < 10


def test_cross_fitted_folds_hold_every_episode_out_once() -> None:
    from model.discovery import _episode_folds

    data = generate(GridTask.painting(), 11, seed=0)
    episode, _ = data.step_index()
    folds = _episode_folds(data, 4, seed=3)
    assert len(folds) == 4
    tested = np.concatenate([test for _, test in folds])
    assert np.array_equal(np.sort(tested), np.arange(data.n_steps))  # each step held out exactly once
    for train, test in folds:
        assert not set(episode[train]) & set(episode[test])  # folds split episodes, not steps
        assert np.array_equal(np.sort(np.concatenate([train, test])), np.arange(data.n_steps))
    assert sorted(len(set(episode[test])) for _, test in folds) == [2, 3, 3, 3]
    assert len(_episode_folds(generate(GridTask.painting(), 3, seed=0), 4, seed=3)) == 3  # at most one per episode


def test_the_prequential_guard_finds_the_cause_from_fewer_episodes_than_the_held_out_split() -> None:
    """60 episodes, as the cross-fit test: the 30 % split misses the bucket in most of the ten datasets;
    the prequential guard scores 90 % of the episodes, each predicted from the ones before it."""
    task = GridTask.painting(bucket=(1, 3, 2))
    found = {"holdout": 0, "prequential": 0}
    for seed in range(10):
        data = generate(task, 60, seed=500 + seed)
        for guard in found:
            config = DiscoveryConfig(seed=seed, **(PREQUENTIAL if guard == "prequential" else {}))
            graph = discover(data, config)
            found[guard] += units_near(graph, task.events) == [1] and len(graph.memory_units) == 1
    assert found["prequential"] == 10
    assert found["holdout"] < 10


@pytest.mark.parametrize("config", [PREQUENTIAL, GEOMETRIC], ids=["uniform", "geometric"])
def test_noisy_moves_give_the_prequential_guard_no_unit(config) -> None:
    """The tool's next cell is noisy and nothing in the past explains it. Without the never-firing
    latch on the side before the unit, the unit's extra back-off level alone earned 24 nats here."""
    data = generate(GridTask.painting(), 100, seed=1004,
                    options=SyntheticOptions(noise=0.1, noise_reward=0.05))
    graph = discover(data, DiscoveryConfig(seed=4, **config))
    assert "tool" in graph.diagnostics["open"]
    assert graph.memory_units == []


def test_prequential_blocks_partition_the_episodes() -> None:
    from model.discovery import _episode_blocks

    data = generate(GridTask.painting(), 23, seed=0)
    episode, _ = data.step_index()
    blocks = _episode_blocks(data, 10, seed=3)
    assert len(blocks) == 10
    assert np.array_equal(np.sort(np.concatenate(blocks)), np.arange(data.n_steps))
    per_block = [set(episode[b]) for b in blocks]
    assert all(not a & b for i, a in enumerate(per_block) for b in per_block[i + 1:])  # whole episodes
    assert sorted(len(e) for e in per_block) == [2] * 7 + [3] * 3
    assert len(_episode_blocks(generate(GridTask.painting(), 3, seed=0), 10, seed=3)) == 3


def test_the_prequential_evidence_is_the_sum_of_block_by_block_held_out_gains() -> None:
    """Brute force: predict block k from blocks 0..k-1, add up the drop in log loss (the side before
    the unit carries a latch that never fires, which leaves its predictions as they are here)."""
    from model.discovery import (
        _episode_blocks,
        _features,
        _memory_column,
        _never_column,
        _prequential_evidence,
        _prequential_scores,
    )
    from model.entropy import CountsEstimator
    from model.memory import MemoryUnit

    task = GridTask.painting(bucket=(1, 3, 2))
    data = generate(task, 60, seed=2)
    config = DiscoveryConfig(seed=1)
    feats = _features(data, config)
    x = feats.targets["reward"]
    base = [feats.parents["tool"], feats.parents["action"]]
    unit = _memory_column(data, MemoryUnit("M0", "tool", (1.0, 3.0, 2.0), 0.5, "reward"), feats.step_rows)
    blocks = _episode_blocks(data, 5, seed=1)
    estimator = CountsEstimator(average_smoothing=True)
    expected = 0.0
    for k in range(1, 5):
        past = np.concatenate(blocks[:k])
        before = estimator.heldout(x, [*base, _never_column(x.shape[0])], past, blocks[k], 1).losses
        after = estimator.heldout(x, [*base, unit], past, blocks[k], 1).losses
        expected += float((before - after).sum())
    evidence = _prequential_evidence(estimator, x, base, [*base, unit], blocks, 1)
    assert evidence == pytest.approx(expected, rel=1e-12)
    assert evidence > 10  # the bucket: many nats on 60 episodes
    never = _prequential_evidence(estimator, x, base, [*base, _never_column(x.shape[0])], blocks, 1)
    assert never == pytest.approx(0.0, abs=1e-9)  # a latch that carries nothing earns nothing
    # Parent selection scores the side before once for every candidate: the same evidence, to the bit.
    shared = _prequential_scores(estimator, x, base, blocks, 1)
    assert _prequential_evidence(estimator, x, base, [*base, unit], blocks, 1, before_scores=shared) == evidence


def _hand_built_tire(**options: Any) -> SimpleNamespace:
    """A synthetic tire dataset (300 episodes) with the reward's search context, its Markov parents,
    the prequential blocks and the uniform ball cost, and hand-built units: one on each nut, and a
    stray ball one cell above nut 3 (it latches on most visits to nut 3, which pass through it)."""
    from model.discovery import SerialMapper, _ball_cost, _episode_blocks, _features, _memory_column, _SearchContext
    from model.entropy import CountsEstimator
    from model.memory import MemoryUnit

    task = GridTask.tire()
    data = generate(task, 300, seed=3)
    config = DiscoveryConfig(seed=3, **PREQUENTIAL, **options)
    feats = _features(data, config)
    ctx = _SearchContext(data, config, CountsEstimator(average_smoothing=True), feats, np.arange(0), np.arange(0),
                         np.random.default_rng(0), SerialMapper())

    def unit(cell: tuple[int, ...], name: str) -> tuple[MemoryUnit, object]:
        u = MemoryUnit(name, "tool", tuple(float(c) for c in cell), 0.5, "reward")
        return u, _memory_column(data, u, feats.step_rows)

    return SimpleNamespace(
        task=task, config=config, ctx=ctx, x=feats.targets["reward"],
        base=[feats.parents["tool"], feats.parents["action"]],
        blocks=_episode_blocks(data, config.prequential_blocks, config.seed), cost=_ball_cost(data, feats, "uniform"),
        nuts=[unit(cell, f"nut{i}") for i, cell in enumerate(task.events)],
        stray=unit((task.events[3][0], task.events[3][1], 1), "stray"))


def test_pending_nuts_take_the_place_of_a_unit_a_cell_off_a_nut_but_a_stray_ball_never_displaces_a_nut() -> None:
    """``swap_units``: accepted = nut 0 and a ball one cell above nut 3, pending = nuts 1-3: the three
    nuts replace the stray ball. With the four nuts accepted, a pending stray ball replaces none of them."""
    import math

    from model.discovery import _best_swap

    t = _hand_built_tire(swap_units=True)
    ctx, x, base, blocks, cost, nuts, stray = t.ctx, t.x, t.base, t.blocks, t.cost, t.nuts, t.stray

    def guard_needed(units: list) -> float:  # the guard's threshold for units tried together
        return t.config.evidence_nats + sum(cost(u) for u, _ in units) - math.lgamma(len(units) + 1)

    swap = _best_swap(ctx, x, base, [nuts[0], stray], nuts[1:], blocks, cost, guard_needed(nuts[1:]))
    assert swap["kept"] and swap["replaces"] == 1 and swap["center"] == list(stray[0].center)
    assert swap["evidence_nats"] > swap["needed"] and swap["margin_nats"] > 0
    assert swap["needed"] == pytest.approx(guard_needed(nuts[1:]) + math.log(2))
    assert not _best_swap(ctx, x, base, nuts, [stray], blocks, cost, guard_needed([stray]))["kept"]


def test_a_refit_moves_a_unit_a_cell_off_a_nut_onto_it_and_leaves_the_four_nuts_alone() -> None:
    """``refit_units``: accepted = nuts 0-2 and a ball one cell above nut 3; searched again given the
    three nuts, the stray ball's place goes to nut 3 itself, and the nuts stay where they are. With
    the four nuts accepted no refit is kept."""
    from model.discovery import _refit_units

    t = _hand_built_tire(refit_units=True)
    ctx, x, base, blocks, cost, nuts, stray = t.ctx, t.x, t.base, t.blocks, t.cost, t.nuts, t.stray
    steps = np.arange(x.shape[0])
    accepted = [*nuts[:3], stray]
    moves = _refit_units(ctx, x, base, accepted, steps, blocks, cost, (0, 0, 0))
    assert [m["index"] for m in moves] == [3] and moves[0]["margin_nats"] > 0
    assert moves[0]["from"]["center"] == list(stray[0].center)
    # The stray's id and place, nut 3's ball; the nuts' balls untouched.
    assert [u.id for u, _ in accepted] == ["nut0", "nut1", "nut2", "stray"]
    assert accepted[3][0].center == tuple(float(c) for c in t.task.events[3]) and accepted[3][0].attribute == "tool"
    assert all(accepted[i][0] is nuts[i][0] for i in range(3))
    again = [*nuts[:3], stray]  # the same units, seeds and data: the same moves
    assert _refit_units(ctx, x, base, again, steps, blocks, cost, (0, 0, 0)) == moves
    four = list(nuts)
    assert _refit_units(ctx, x, base, four, steps, blocks, cost, (0, 0, 0)) == []
    assert all(four[i][0] is nuts[i][0] for i in range(4))


def test_the_ball_count_is_centres_times_radii_per_attribute() -> None:
    from model.discovery import _ball_count, _features

    data = generate(GridTask.painting(), 50, seed=0)  # the tool on a 5 x 5 x 5 grid
    feats = _features(data, DiscoveryConfig())
    cells = np.unique(feats.discretizers["tool"].codes(data.observations["tool"])).shape[0]
    assert cells <= 125
    assert _ball_count(data, feats) == cells * 9  # ceil(sqrt(3 * 25)) radii


def test_the_geometric_ball_prior_charges_the_cells_and_the_radius_and_sums_to_one() -> None:
    import math

    from model.discovery import _ball_cost, _ball_count, _features
    from model.memory import MemoryUnit

    data = generate(GridTask.painting(), 50, seed=0)
    feats = _features(data, DiscoveryConfig())
    spacing = feats.discretizers["tool"].spacing
    cells = np.unique(feats.discretizers["tool"].codes(data.observations["tool"])).shape[0]
    geometric, uniform = _ball_cost(data, feats, "geometric"), _ball_cost(data, feats, "uniform")

    def ball(radius_cells: float) -> MemoryUnit:
        return MemoryUnit("M0", "tool", (1.0, 1.0, 1.0), radius_cells * spacing, "reward")

    for radius_cells, whole in ((0.5, 1), (1.0, 1), (1.5, 2), (2.6, 3)):
        assert geometric(ball(radius_cells)) == pytest.approx(math.log(cells) + whole * math.log(2))
    assert uniform(ball(0.5)) == uniform(ball(2.6)) == pytest.approx(math.log(_ball_count(data, feats)))
    # A one-cell ball is cheaper than under the uniform count (9 radii here), a wide one dearer.
    assert geometric(ball(0.5)) < uniform(ball(0.5)) < geometric(ball(5.0))
    # The union bound stays a bound: the prior over centres and radii sums to at most one.
    mass = sum(math.exp(-geometric(ball(k))) for k in range(1, 60)) * cells
    assert mass == pytest.approx(1.0) and mass <= 1.0


def test_the_pooled_gain_of_one_split_is_the_held_out_gain() -> None:
    """The cross-fitted guard's statistic over folds is the held-out guard's over one split: a
    brute-force per-episode computation of both the mean and its clustered standard error."""
    from model.discovery import _features, _heldout_gain, _pooled_gain, _split_episodes
    from model.entropy import CountsEstimator

    data = generate(GridTask.painting(), 40, seed=2)
    config = DiscoveryConfig()
    feats = _features(data, config)
    fit, val = _split_episodes(data, 0.3, np.random.default_rng(0))
    x, before = feats.targets["reward"], [feats.parents["action"]]
    after = before + [feats.parents["tool"]]
    estimator = CountsEstimator()
    a, b = estimator.heldout(x, before, fit, val, 0), estimator.heldout(x, after, fit, val, 0)
    gain, stderr = _heldout_gain(data, estimator, x, before, after, fit, val, 0)
    assert (gain, stderr) == _pooled_gain(data, [(a, b)])
    # Split the held-out steps in two "folds": pooling them gives the same numbers.
    half = a.steps.shape[0] // 2
    from model.entropy import HeldoutScore

    def part(score: HeldoutScore, sl: slice) -> HeldoutScore:
        return HeldoutScore(score.steps[sl], score.losses[sl], score.weights[sl])

    pooled = _pooled_gain(data, [(part(a, slice(None, half)), part(b, slice(None, half))),
                                 (part(a, slice(half, None)), part(b, slice(half, None)))])
    assert pooled == pytest.approx((gain, stderr), rel=1e-12)
    episode, _ = data.step_index()
    diff = a.losses - b.losses
    per_episode = {e: diff[episode[a.steps] == e] for e in np.unique(episode[a.steps])}
    mean = sum(d.sum() for d in per_episode.values()) / diff.shape[0]
    se = np.sqrt(sum(((d - mean).sum()) ** 2 for d in per_episode.values())) / diff.shape[0]
    assert gain == pytest.approx(mean, rel=1e-12) and stderr == pytest.approx(se, rel=1e-12)


@pytest.mark.parametrize("config", [{}, CROSSFIT, PREQUENTIAL, SWAP, REFIT],
                         ids=["holdout", "crossfit", "prequential", "prequential-swap", "prequential-refit"])
def test_same_data_config_and_seed_give_the_same_graph(config) -> None:
    data = generate(GridTask.painting(), 200, seed=7, options=SyntheticOptions(noise=0.05))
    config = DiscoveryConfig(seed=3, **config)
    a, b = discover(data, config).to_json(), discover(data, config).to_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert a["dataset_sha256"] == data.sha256 and a["seed"] == 3
    assert DiscoveryConfig.from_json(a["config"]) == config


def test_progress_is_reported_in_order() -> None:
    seen: list[tuple[str, float, str]] = []
    discover(generate(GridTask.painting(), 150, seed=1), DiscoveryConfig(seed=0),
             lambda stage, fraction, message: seen.append((stage, fraction, message)))
    fractions = [f for _, f, _ in seen]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    assert {s for s, _, _ in seen} >= {"screening", "search", "done"}


def test_graph_document_shape_and_summary() -> None:
    graph = discover(generate(GridTask.painting(), 300, seed=1), DiscoveryConfig(seed=0))
    doc = graph.to_json()
    kinds = {v["id"]: v["kind"] for v in doc["variables"]}
    assert kinds == {"tool": "attribute", "action": "action", "reward": "reward", "M0": "memory"}
    assert next(v for v in doc["variables"] if v["id"] == "tool")["dim"] == 3
    assert set(doc["memory_units"][0]) == {"id", "attribute", "center", "radius", "target", "information_gain"}
    assert set(doc["conditional_entropy"]["reward"]) == {"markov", "final"}
    assert CausalGraph.from_json(json.loads(json.dumps(doc))).to_json() == doc
    text = describe(graph)
    assert "M0" in text and "reward" in text
    dot = graph.to_dot()
    assert '"M0" -> "reward"' in dot and '"tool" -> "M0"' in dot


@pytest.mark.parametrize(
    ("options", "field"),
    [({"estimator": "magic"}, "estimator"), ({"holdout_fraction": 1.0}, "holdout_fraction"),
     ({"bins": 0}, "bins"), ({"restarts": 0, "cell_seeds": 0}, "restarts"), ({"guard": "both"}, "guard"),
     ({"guard_folds": 1}, "guard_folds"), ({"prequential_blocks": 1}, "prequential_blocks"),
     ({"evidence_nats": -1.0}, "evidence_nats"), ({"smoothing": "best"}, "smoothing"),
     ({"ball_prior": "flat"}, "ball_prior"), ({"swap_units": True}, "swap_units"),
     ({"refit_units": True}, "refit_units")],
)
def test_bad_config_is_rejected(options, field) -> None:
    with pytest.raises(ConfigError) as info:
        DiscoveryConfig(**options)
    assert info.value.field == field


def test_config_from_json_rejects_unknown_options() -> None:
    with pytest.raises(ConfigError, match="unknown"):
        DiscoveryConfig.from_json({"seed": 1, "epsilonn": 0.1})


def test_single_episode_is_an_error() -> None:
    with pytest.raises(DatasetError, match="two episodes"):
        discover(generate(GridTask.painting(), 1, seed=0))


class _PicklingMapper:
    """A stand-in for a distributed mapper: every piece crosses a process boundary (pickle) both ways."""

    distributed = True

    def __init__(self) -> None:
        self.calls: list[tuple[str, int]] = []

    def map(self, fn, items):
        import pickle

        self.calls.append((fn.__name__, len(items)))
        return [pickle.loads(pickle.dumps(fn(pickle.loads(pickle.dumps(item))))) for item in items]


@pytest.mark.parametrize("config", [{}, CROSSFIT, PREQUENTIAL], ids=["holdout", "crossfit", "prequential"])
def test_a_distributed_mapper_searches_the_variables_at_once_with_the_serial_result(config):
    # One attribute, two open variables (noisy moves and the delayed reward): one piece per variable.
    data = generate(GridTask.painting(), 300, seed=4, options=SyntheticOptions(noise=0.1))
    config = DiscoveryConfig(seed=0, **config)
    serial = discover(data, config)
    assert serial.diagnostics["open"] == ["tool", "reward"] and serial.memory_units
    mapper = _PicklingMapper()
    spread = discover(data, config, mapper=mapper)
    assert mapper.calls == [("run_variable_task", 2)]  # each variable searches its attribute itself
    assert json.dumps(spread.to_json(), sort_keys=True) == json.dumps(serial.to_json(), sort_keys=True)
    assert [u.id for u in spread.memory_units] == [f"M{i}" for i in range(len(spread.memory_units))]
    # As many attributes as open variables: the pieces stay the attribute searches of each round.
    two = generate(GridTask.painting(), 200, seed=4, options=SyntheticOptions(distractor=True))
    mapper = _PicklingMapper()
    assert discover(two, config, mapper=mapper).to_json() == discover(two, config).to_json()
    assert mapper.calls and {name for name, _ in mapper.calls} == {"run_search_task"}


def test_reselection_given_units_keeps_the_parents_it_starts_from() -> None:
    # "Parents given memory" only adds parents: with units fixed, the evidence for an old parent can
    # fall below the threshold although the variable depends on it (docs/DISCOVERY.md). Here the
    # start parent is the distractor, which carries nothing on the reward, so only `start` keeps it.
    from model.discovery import _features, _select_parents, _split_episodes
    from model.entropy import CountsEstimator

    config = DiscoveryConfig(seed=0)
    data = generate(GridTask.painting(), 120, seed=3, options=SyntheticOptions(distractor=True))
    feats = _features(data, config)
    fit, val = _split_episodes(data, config.holdout_fraction, np.random.default_rng(0))
    names = ["tool", "ball", "action"]
    reward = feats.targets["reward"]
    chosen = _select_parents(data, CountsEstimator(), reward, feats, names, fit, val, config)
    assert "ball" not in chosen
    kept = _select_parents(data, CountsEstimator(), reward, feats, names, fit, val, config, start=["ball"])
    assert kept[0] == "ball"
