"""The DBN: latch factors, agreement of the two Pyro programs, predictions, save/load, determinism."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from pyro import poutine

from model.data import ActionSpace, AttributeSpec, Dataset, Episode
from model.dbn import DBNModel, FitConfig, fit_dbn, split_episodes
from model.errors import ConfigError, DatasetError, GraphError, ModelError
from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit, latch_trace, memory_values
from model.metrics import recall_precision
from model.planning_grid import CellLookup, learn_axis_grid
from model.synthetic import GridTask, SyntheticOptions, generate, true_graph

FAST = FitConfig(seed=0, max_epochs=30)


@pytest.fixture(scope="module")
def painting() -> tuple[GridTask, Dataset, Dataset]:
    task = GridTask.painting()
    return task, generate(task, 300, seed=0), generate(task, 200, seed=1)


@pytest.fixture(scope="module")
def fitted(painting) -> DBNModel:
    task, train, _ = painting
    torch.set_num_threads(1)
    return fit_dbn(train, true_graph(task), FAST)


# -- the latch factor --------------------------------------------------------------------------------
def test_latch_sites_of_the_pyro_model_follow_model_memory(fitted: DBNModel) -> None:
    """Condition the unrolled DBN on a path; its latch sites must be model.memory's values, boundary included."""
    unit = MemoryUnit("M0", "tool", (1.0, 3.0, 2.0), 1.0, "reward")  # neighbours lie exactly on the sphere
    graph = true_graph(GridTask.painting())
    graph.memory_units = [unit]
    model = DBNModel(graph, fitted._layout, fitted._net, fitted.config, fitted.grid)
    path = np.array([[4, 4, 4], [3, 4, 4], [3, 3, 4], [2, 3, 4], [2, 3, 3], [2, 3, 2],
                     [3, 3, 2], [3, 2, 2], [4, 2, 2]], dtype=np.float64)  # (2,3,2) is at distance 1
    actions = torch.tensor([1, 3, 1, 5, 5, 0, 3, 0])
    data = {f"tool_{t}": torch.from_numpy(path[t]) for t in range(1, len(path))}
    trace = poutine.trace(poutine.condition(model.sequence_model, data=data)).get_trace(
        {"tool": torch.from_numpy(path[0])}, actions)
    sampled = [int(trace.nodes[f"M0_{t}"]["value"]) for t in range(len(path))]
    expected = latch_trace(unit.inside(path), np.array([0, len(path)])).tolist()
    assert expected == [0, 0, 0, 0, 0, 0, 1, 1, 1]  # the test path does cross the ball once, at t = 5
    assert sampled == expected


def test_imagined_latches_follow_model_memory(fitted: DBNModel) -> None:
    """Predictive samples: every sampled latch trace equals model.memory applied to the sampled path."""
    unit = fitted.memory_units[0]
    start = {"tool": np.array([1.0, 1.0, 2.0])}
    actions = [2, 2, 0, 0, 0, 0, 1, 4]  # up y into the bucket (1, 3, 2), then along x
    imagined = fitted.imagine(start, actions, n_samples=8, seed=3)
    path = imagined.observations["tool"]
    assert path.shape == (8, len(actions) + 1, 3)
    for i in range(8):
        expected = latch_trace(unit.inside(path[i]), np.array([0, path.shape[1]]))
        np.testing.assert_array_equal(imagined.memory["M0"][i], expected)
    assert imagined.memory["M0"][:, -1].all()  # each sample did load the brush
    assert not imagined.memory["M0"][:, :3].any()


def test_unrolled_model_and_flat_model_agree_on_the_log_likelihood(fitted: DBNModel, painting) -> None:
    """The pyro.markov program conditioned on an episode has the flat factors' log joint."""
    _, _, test = painting
    lengths = test.episode_lengths
    index = int(np.argmax(lengths < lengths.max()))  # a successful episode: the reward-1 step is included
    episode = test.episode(index)
    data = {f"tool_{t}": torch.from_numpy(episode.observations["tool"][t]) for t in range(1, episode.length + 1)}
    support = fitted.reward_support
    assert support is not None
    data |= {f"reward_{t}": torch.tensor(support.index(float(r))) for t, r in enumerate(episode.rewards)}
    with torch.no_grad():
        trace = poutine.trace(poutine.condition(fitted.sequence_model, data=data)).get_trace(
            {"tool": torch.from_numpy(episode.observations["tool"][0])}, torch.from_numpy(episode.actions))
    flat = fitted.log_likelihood(test.subset([index]))
    assert episode.rewards.max() == 1.0
    assert float(trace.log_prob_sum()) == pytest.approx(float(flat.sum()), rel=1e-4, abs=1e-3)


# -- predictions ---------------------------------------------------------------------------------------
def test_reward_one_is_predicted_with_recall_and_precision_above_099(fitted: DBNModel, painting) -> None:
    _, _, test = painting
    report = fitted.evaluate(test)
    assert report.reward["1.0"].n_true >= 20
    assert report.reward["1.0"].recall >= 0.99
    assert report.reward["1.0"].precision >= 0.99
    assert report.reward["0.0"].recall >= 0.99 and report.reward["0.0"].precision >= 0.99
    assert math.isfinite(report.log_likelihood_per_step)
    json.dumps(report.to_json())


def test_markov_model_cannot_predict_the_delayed_reward(painting) -> None:
    """The paper's ablation: without the memory unit, reward 1 is unpredictable from o_t, a_t."""
    task, train, test = painting
    markov = fit_dbn(train, true_graph(task, memory=False), FAST)
    report = markov.evaluate(test)
    assert report.reward["1.0"].recall is not None and report.reward["1.0"].recall < 0.3
    assert report.log_likelihood_by_variable["reward"] < -0.002  # vs ~0 with the memory unit


def test_predict_tracks_memory_and_matches_evaluate(fitted: DBNModel, painting) -> None:
    _, _, test = painting
    episodes = [test.episode(i) for i in range(5)]
    full = fitted.predict(episodes)
    short = fitted.predict([{"observations": {"tool": e.observations["tool"][:-1]}, "actions": e.actions}
                            for e in episodes])
    sub = test.subset(range(5))
    rows = sub.current_obs_rows()
    mem = memory_values(fitted.memory_units, sub.observations, sub.obs_offsets)[rows, 0]
    offsets = sub.step_offsets
    for i, (a, b) in enumerate(zip(full, short, strict=True)):
        assert a.memory == b.memory
        assert a.memory["M0"] == mem[offsets[i]:offsets[i + 1]].tolist()
        np.testing.assert_array_equal(a.reward_probs, b.reward_probs)
        assert a.reward_probs.shape == (episodes[i].length, 2)
        assert a.next_mean["tool"].shape == (episodes[i].length, 3)
        np.testing.assert_allclose(a.reward_probs.sum(axis=1), 1.0, rtol=1e-5)
        # the deterministic grid moves are predicted to within a tenth of a cell
        assert np.abs(a.next_mean["tool"] - episodes[i].observations["tool"][1:]).max() < 0.1
        json.dumps(a.to_json())


def test_predict_rejects_malformed_episodes(fitted: DBNModel) -> None:
    with pytest.raises(DatasetError, match="observations.tool"):
        fitted.predict([{"observations": {"tool": np.zeros((3, 2))}, "actions": [0, 1]}])
    with pytest.raises(DatasetError, match="actions"):
        fitted.predict([{"observations": {"tool": np.zeros((3, 3))}, "actions": [0, 9]}])
    with pytest.raises(DatasetError, match="missing attribute"):
        fitted.predict([{"observations": {}, "actions": [0]}])


def test_reset_batch_starts_each_rollout_at_its_own_observation(fitted: DBNModel, painting) -> None:
    _, _, test = painting
    firsts = [test.episode(i).observations for i in range(3)]
    batch = fitted.reset_batch({a: np.stack([f[a][0] for f in firsts]) for a in fitted._obs_names()})
    singles = [fitted.reset({a: f[a][0] for a in fitted._obs_names()}) for f in firsts]
    for name in fitted._obs_names():
        assert np.array_equal(batch.observations[name], np.concatenate([s.observations[name] for s in singles]))
    assert batch.memory.shape == (3, len(fitted.memory_units)) and not batch.memory.any()
    actions = np.array([0, 1, 2])
    together = fitted.predict_step(batch, actions).reward_probs
    apart = np.concatenate([fitted.predict_step(s, actions[i:i + 1]).reward_probs for i, s in enumerate(singles)])
    assert np.allclose(together, apart)


def test_imagine_is_seeded(fitted: DBNModel) -> None:
    start = {"tool": np.array([2.0, 2.0, 2.0])}
    a = fitted.imagine(start, [0, 2, 4, 1], n_samples=4, seed=5)
    b = fitted.imagine(start, [0, 2, 4, 1], n_samples=4, seed=5)
    c = fitted.imagine(start, [0, 2, 4, 1], n_samples=4, seed=6)
    np.testing.assert_array_equal(a.observations["tool"], b.observations["tool"])
    assert not np.array_equal(a.observations["tool"], c.observations["tool"])
    np.testing.assert_allclose(a.observations["tool"][:, -1], [[2.0, 3.0, 3.0]] * 4, atol=0.2)
    json.dumps(a.to_json())


# -- save / load -----------------------------------------------------------------------------------
def test_save_load_round_trip_gives_identical_predictions(fitted: DBNModel, painting, tmp_path: Path) -> None:
    _, _, test = painting
    fitted.save(tmp_path / "m")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["graph.json", "metadata.json", "weights.safetensors"]
    loaded = DBNModel.load(tmp_path / "m")
    episodes = [test.episode(i) for i in range(10)]
    for a, b in zip(fitted.predict(episodes), loaded.predict(episodes), strict=True):
        assert a.to_json() == b.to_json()
    assert fitted.evaluate(test).to_json() == loaded.evaluate(test).to_json()
    start = {"tool": np.array([0.0, 0.0, 0.0])}
    assert fitted.imagine(start, [0, 0], 3, seed=1).to_json() == loaded.imagine(start, [0, 0], 3, seed=1).to_json()
    assert loaded.graph.to_json() == fitted.graph.to_json()
    np.testing.assert_array_equal(loaded.grid.cells, fitted.grid.cells)
    meta = json.loads((tmp_path / "m" / "metadata.json").read_text())
    assert meta["version"] == 1 and meta["config"] == FAST.to_json()


def test_load_refuses_bad_directories(fitted: DBNModel, tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="cannot read"):
        DBNModel.load(tmp_path / "nothing")
    target = fitted.save(tmp_path / "m")
    meta_path = target / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps(meta | {"version": 99}))
    with pytest.raises(ModelError, match="version 99"):
        DBNModel.load(target)
    meta_path.write_text(json.dumps(meta | {"format": "pickle"}))
    with pytest.raises(ModelError, match="does not hold"):
        DBNModel.load(target)
    meta_path.write_text(json.dumps(meta))
    (target / "weights.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(ModelError, match="weights"):
        DBNModel.load(target)


# -- fitting ---------------------------------------------------------------------------------------
def test_fit_is_deterministic_given_the_seed() -> None:
    task = GridTask.painting(shape=(3, 3, 3), bucket=(0, 2, 1))
    data = generate(task, 40, seed=4)
    config = FitConfig(seed=1, max_epochs=3, hidden=16)
    a, b = fit_dbn(data, true_graph(task), config), fit_dbn(data, true_graph(task), config)
    c = fit_dbn(data, true_graph(task), FitConfig(seed=2, max_epochs=3, hidden=16))
    episodes = [data.episode(0)]
    assert a.predict(episodes)[0].to_json() == b.predict(episodes)[0].to_json()
    assert a.predict(episodes)[0].to_json() != c.predict(episodes)[0].to_json()
    assert a.fit_report is not None and a.fit_report.train_loss == b.fit_report.train_loss  # type: ignore[union-attr]


def test_fit_reports_progress_and_uses_an_episode_split() -> None:
    task = GridTask.painting(shape=(3, 3, 3), bucket=(0, 2, 1))
    data = generate(task, 20, seed=0)
    calls: list[tuple[str, float]] = []
    model = fit_dbn(data, true_graph(task), FitConfig(max_epochs=2, hidden=8, validation_fraction=0.25),
                    lambda stage, fraction, message: calls.append((stage, fraction)))
    assert {s for s, _ in calls} == {"fit"} and calls[-1][1] == 1.0
    assert all(0 <= f <= 1 for _, f in calls)
    assert model.fit_report is not None
    assert (model.fit_report.train_episodes, model.fit_report.validation_episodes) == (15, 5)
    train, held = split_episodes(20, 0.25, 0)
    assert set(train).isdisjoint(held) and len(train) + len(held) == 20


def _rare_reward_data(n_episodes: int, seed: int) -> Dataset:
    """A walk on 0..5; reward 1 for action 0 at cell 2, except in the fit's held-out episodes, where it
    comes for action 2 at cell 4 instead: a pair never rewarded in the training episodes."""
    _, held = split_episodes(n_episodes, 0.2, seed)
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n_episodes):
        actions = rng.integers(0, 3, size=30)
        x = np.zeros((31, 1))
        for t, a in enumerate(actions):
            x[t + 1, 0] = np.clip(x[t, 0] + (a - 1), 0, 5)
        goal = (4.0, 2) if e in held else (2.0, 0)
        rewards = ((x[:-1, 0] == goal[0]) & (actions == goal[1]) & (rng.random(30) < 0.3)).astype(float)
        episodes.append(Episode({"x": x}, actions, rewards))
    return Dataset.from_episodes("rare", [AttributeSpec("x", 1)], ActionSpace("discrete", n=3), episodes)


def test_reward_factor_can_be_trained_to_the_epoch_cap() -> None:
    data = _rare_reward_data(40, seed=0)
    graph = CausalGraph([Variable("x", "attribute", ("x", "action"), 1), Variable("action", "action", ()),
                         Variable("reward", "reward", ("x", "action"))], [], {})
    base = {"max_epochs": 60, "hidden": 16, "patience": 5, "batch_size": 64, "seed": 0}
    stopped = fit_dbn(data, graph, FitConfig(**base))
    capped = fit_dbn(data, graph, FitConfig(**base, reward_early_stopping=False))
    assert stopped.fit_report is not None and capped.fit_report is not None
    # the held-out rewards sit where training never saw one, so the default stops the reward early ...
    assert stopped.fit_report.best_epochs["reward"] < 60
    assert capped.fit_report.epochs == 60 and capped.fit_report.best_epochs["reward"] == 60
    # ... and keeps a net that has not learned the training rewards; the capped one has
    def p_reward(model: DBNModel) -> float:
        step = model.predict_step(model.reset({"x": np.array([2.0])}), np.array([0]))
        return float(step.positive_probability()[0])
    assert p_reward(capped) > 0.2 > p_reward(stopped)
    assert FitConfig.from_json({"reward_early_stopping": False}).reward_early_stopping is False


def test_continuous_rewards_get_a_normal_factor() -> None:
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(40):
        x = rng.normal(size=(21, 1))
        actions = rng.integers(0, 2, size=20)
        rewards = 2.0 * x[:-1, 0] + (actions == 1) + rng.normal(0, 0.05, size=20)
        episodes.append(Episode({"x": x}, actions, rewards))
    data = Dataset.from_episodes("cont", [AttributeSpec("x", 1)], ActionSpace("discrete", n=2), episodes)
    graph = CausalGraph([Variable("x", "attribute", ("x",), 1), Variable("action", "action", ()),
                         Variable("reward", "reward", ("x", "action"))], [], {})
    model = fit_dbn(data, graph, FitConfig(max_epochs=60, hidden=16))
    assert model.reward_support is None
    pred = model.predict([data.episode(0)])[0]
    assert pred.reward_scale is not None and pred.reward_probs.shape == (20, 0)
    truth = 2.0 * data.episode(0).observations["x"][:-1, 0] + (data.episode(0).actions == 1)
    assert np.abs(pred.reward_mean - truth).mean() < 0.3 * truth.std()
    report = model.evaluate(data)
    assert report.reward == {} and math.isfinite(report.log_likelihood_per_step)
    step = model.predict_step(model.reset({"x": np.array([1.0])}, copies=2), np.array([0, 1]))
    assert step.expected_reward()[1] > step.expected_reward()[0]
    assert np.all(step.positive_probability() > 0.5)


def test_graph_must_fit_the_data(painting) -> None:
    task, train, _ = painting
    graph = true_graph(task)
    graph.variables[2] = Variable("reward", "reward", ("tool", "ghost"))
    with pytest.raises(GraphError, match="ghost"):
        fit_dbn(train, graph, FAST)
    bad_unit = true_graph(task)
    bad_unit.memory_units = [MemoryUnit("M0", "tool", (1.0, 2.0), 0.5, "reward")]
    with pytest.raises(GraphError, match="centre"):
        fit_dbn(train, bad_unit, FAST)
    with pytest.raises(ConfigError, match="batch_size"):
        FitConfig(batch_size=0)
    with pytest.raises(ConfigError, match="unknown"):
        FitConfig.from_json({"seeds": 1})


def test_unseen_reward_values_are_refused(fitted: DBNModel, painting) -> None:
    _, _, test = painting
    odd = test.subset([0])
    odd.rewards[0] = 0.5
    with pytest.raises(ModelError, match="never seen"):
        fitted.evaluate(odd)


# -- helpers shared with planning --------------------------------------------------------------------
def test_grid_is_learned_from_noisy_data() -> None:
    rng = np.random.default_rng(0)
    cells = rng.integers(0, 5, size=2000)
    values = 0.3 + 0.25 * cells + rng.normal(0, 0.01, size=2000)
    moves = 0.25 * rng.integers(-1, 2, size=2000) + rng.normal(0, 0.014, size=2000)
    origin, pitch = learn_axis_grid(values, moves)
    assert pitch == pytest.approx(0.25, rel=0.02)
    assert (origin - 0.3) / pitch == pytest.approx(round((origin - 0.3) / pitch), abs=0.05)
    assert learn_axis_grid(np.full(10, 2.0), np.zeros(10)) == (2.0, 0.0)


def test_cell_lookup_snaps_to_the_nearest_known_cell(painting) -> None:
    _, train, _ = painting
    from model.planning_grid import StateGrid

    grid = StateGrid.from_dataset(train)
    lookup = CellLookup([grid.attributes["tool"]], grid.project(["tool"]))
    assert len(lookup) == 125
    rows = lookup.lookup([np.array([[1.1, 2.9, 0.2], [9.0, 9.0, 9.0]])])
    np.testing.assert_array_equal(lookup.cells[rows], [[1, 3, 0], [4, 4, 4]])


def test_recall_precision_counts_like_brute_force() -> None:
    rng = np.random.default_rng(0)
    true = rng.integers(0, 3, size=200).astype(float)
    pred = np.where(rng.random(200) < 0.7, true, rng.integers(0, 3, size=200)).astype(float)
    metrics = recall_precision(true, pred, values=[0.0, 1.0, 2.0, 7.0])
    for v in (0.0, 1.0, 2.0):
        hits = sum(1 for t, p in zip(true, pred, strict=True) if t == v and p == v)
        assert metrics[v].recall == hits / sum(1 for t in true if t == v)
        assert metrics[v].precision == hits / sum(1 for p in pred if p == v)
    assert metrics[7.0].recall is None and metrics[7.0].precision is None
    with pytest.raises(ValueError):
        recall_precision([1.0], [1.0, 0.0])


def test_noisy_observations_still_predict_reward(painting) -> None:
    """Continuous (noisy) data: the latch on a ball of radius 0.5 still explains the reward."""
    task, _, _ = painting
    options = SyntheticOptions(noise=0.05)
    train, test = generate(task, 300, seed=10, options=options), generate(task, 150, seed=11, options=options)
    report = fit_dbn(train, true_graph(task), FAST).evaluate(test)
    assert report.reward["1.0"].recall >= 0.9 and report.reward["1.0"].precision >= 0.9
