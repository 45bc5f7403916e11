"""Streaming (model.streaming): chunked NPZ reading and writing, count statistics equal to the in-memory ones,
and discovery over the stream (search on a sample, check and measure on every step)."""

from __future__ import annotations

import numpy as np
import pytest

import model.streaming as streaming
from model.data import Dataset
from model.discovery import ACTION, REWARD, DiscoveryConfig, _features, discover
from model.discretize import Discretizer
from model.entropy import CountsEstimator, group_ids, plugin_conditional_entropy
from model.errors import ConfigError, DatasetError
from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit, latch_trace
from model.streaming import (
    CountTable,
    NpzChunks,
    NpzWriter,
    StreamCoding,
    StreamOptions,
    _backoff_losses,
    discover_npz,
    screen_npz,
)
from model.synthetic import GridTask, SyntheticOptions, generate


@pytest.fixture(scope="module")
def painting():
    return generate(GridTask.painting(), 150, seed=1, options=SyntheticOptions(distractor=True))


def _npz(tmp_path, dataset):
    path = tmp_path / "data.npz"
    path.write_bytes(dataset.to_npz_bytes())
    return path


def test_chunks_are_the_episodes_in_order(tmp_path, painting):
    chunks = NpzChunks(_npz(tmp_path, painting), chunk_steps=1000)
    ranges = chunks.episode_ranges()
    assert len(ranges) >= 10 and ranges[0][0] == 0 and ranges[-1][1] == painting.n_episodes
    pieces = list(chunks)
    assert len(pieces) == len(ranges)
    assert max(p.n_steps for p in pieces[:-1]) < 1000 + int(painting.episode_lengths.max())
    for name in painting.attribute_names:
        assert np.array_equal(np.concatenate([p.observations[name] for p in pieces]), painting.observations[name])
    assert np.array_equal(np.concatenate([p.actions for p in pieces]), painting.actions)
    assert np.array_equal(np.concatenate([p.rewards for p in pieces]), painting.rewards)


def test_chunked_screening_equals_in_memory(tmp_path, painting):
    path = _npz(tmp_path, painting)
    config = DiscoveryConfig(seed=0)
    feats = _features(painting, config)
    coding = StreamCoding.fit(NpzChunks(path, 700), config)
    for name in painting.attribute_names:
        fitted = Discretizer.fit(painting.observations[name])
        assert coding.discretizers[name].spacing == fitted.spacing
        assert all(np.array_equal(a, b) for a, b in zip(coding.discretizers[name].edges, fitted.edges, strict=True))
    every = painting.attribute_names + [ACTION]
    chunked = screen_npz(path, config, chunk_steps=700)
    whole = screen_npz(path, config, chunk_steps=10**9)
    rng = np.random.default_rng(0)
    for var in painting.attribute_names + [REWARD]:
        expected = CountsEstimator().prepare(feats.targets[var], [feats.parents[p] for p in every],
                                             np.arange(painting.n_steps), rng).entropy()
        assert chunked[var].parents == tuple(every) and chunked[var].n_steps == painting.n_steps
        assert chunked[var].entropy == pytest.approx(expected, rel=1e-12)
        assert chunked[var].entropy == pytest.approx(whole[var].entropy, rel=1e-12)
    assert chunked[REWARD].open and chunked[REWARD].entropy > 0  # stochastic: not a trivial 0 == 0


def test_screening_with_the_parents_discovery_chose(tmp_path, painting):
    config = DiscoveryConfig(seed=0, iterations=0, restarts=1, cell_seeds=1, max_parents=1)  # screening matters
    graph = discover(painting, config)
    units = {u.id for u in graph.memory_units}
    parents = {v.id: [p for p in v.parents if p not in units] for v in graph.variables if v.kind != "memory"}
    result = screen_npz(_npz(tmp_path, painting), config, parents=parents, chunk_steps=500)
    for var, h in graph.conditional_entropy.items():
        assert result[var].entropy == pytest.approx(h["markov"], rel=1e-12, abs=1e-15)
        assert result[var].open == (var in graph.diagnostics["open"])
    assert result[REWARD].open  # the reward needs a memory unit: screening must say so


def test_noisy_values_need_fixed_bins(tmp_path):
    noisy = generate(GridTask.painting(), 40, seed=2, options=SyntheticOptions(noise=0.2))
    path = _npz(tmp_path, noisy)
    with pytest.raises(ConfigError, match="bins"):
        screen_npz(path, DiscoveryConfig(), chunk_steps=500)
    config = DiscoveryConfig(bins=7)
    feats = _features(noisy, config)
    every = [feats.parents[p] for p in noisy.attribute_names + [ACTION]]
    expected = CountsEstimator().prepare(feats.targets["tool"], every, np.arange(noisy.n_steps),
                                         np.random.default_rng(0)).entropy()
    assert screen_npz(path, config, chunk_steps=500)["tool"].entropy == pytest.approx(expected, rel=1e-12)


def test_count_tables_add_up():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 3, 1000), rng.integers(0, 4, 1000)
    whole = CountTable(1)
    whole.add(x, [y])
    left, right = CountTable(1), CountTable(1)
    left.add(x[:300], [y[:300]])
    right.add(x[300:], [y[300:]])
    merged = left.merge(right)
    assert merged.n == 1000 and np.array_equal(merged.keys, whole.keys) and np.array_equal(merged.counts, whole.counts)
    # brute force: H(X | Y) = sum_y p(y) H(X | Y = y)
    h = 0.0
    for v in range(4):
        sel = x[y == v]
        p = np.bincount(sel, minlength=3) / sel.size
        h -= sel.size / 1000 * (p[p > 0] * np.log(p[p > 0])).sum()
    assert merged.entropy() == pytest.approx(h, rel=1e-12)


# -- writing -----------------------------------------------------------------------------------------------
def test_writer_appends_chunks_into_one_dataset(tmp_path, painting):
    path = tmp_path / "written.npz"
    halves = [painting.subset(range(0, 70)), painting.subset(range(70, painting.n_episodes))]
    with NpzWriter(path, painting.attributes, painting.action_space, name="painting") as writer:
        for half in halves:
            writer.add(half)
    assert not list(tmp_path.glob(".*.raw"))  # the temporary parts are gone
    back = Dataset.from_npz(path)
    assert back.sha256 == painting.sha256 and back.name == "painting"
    assert NpzChunks(path).sha256() == painting.sha256 == NpzChunks(_npz(tmp_path, painting)).sha256()


def test_writer_refuses_a_foreign_chunk_and_leaves_nothing(tmp_path, painting):
    other = generate(GridTask.tire(), 3, seed=0)
    path = tmp_path / "bad.npz"
    with pytest.raises(DatasetError, match="attributes"), NpzWriter(path, painting.attributes,
                                                                     painting.action_space) as writer:
        writer.add(painting.subset([0, 1]))
        writer.add(other)
    assert not path.exists() and not list(tmp_path.glob(".*.raw"))


# -- discovery over the stream ------------------------------------------------------------------------------
def _reference_entropy(ds, graph, var, units):
    """H(var | its parents) over every step, brute force in memory with the graph's cells."""
    feats = _features(ds, DiscoveryConfig())
    rows = ds.current_obs_rows()
    by_id = {u.id: u for u in graph.memory_units}
    columns = []
    for p in graph.variable(var).parents:
        if p in by_id:
            if p in units:
                columns.append(latch_trace(by_id[p].inside(ds.observations[by_id[p].attribute]), ds.obs_offsets)[rows])
        else:
            columns.append(feats.parents[p].codes)
    return plugin_conditional_entropy(feats.targets[var], group_ids(columns, ds.n_steps))


def test_stream_discovery_equals_in_memory_when_the_sample_is_everything(tmp_path, painting):
    config = DiscoveryConfig(seed=0)
    path = _npz(tmp_path, painting)
    in_memory = discover(painting, config)
    streamed = discover_npz(path, config, StreamOptions(chunk_steps=900, sample_steps=10**7))
    assert [u.id for u in in_memory.memory_units] == [u.id for u in streamed.memory_units] == ["M0"]
    for a, b in zip(in_memory.memory_units, streamed.memory_units, strict=True):
        assert (a.attribute, a.center, a.radius, a.target) == (b.attribute, b.center, b.radius, b.target)
        assert b.information_gain == pytest.approx(a.information_gain, rel=1e-9)
    for var, h in in_memory.conditional_entropy.items():
        assert streamed.conditional_entropy[var]["markov"] == pytest.approx(h["markov"], rel=1e-9, abs=1e-12)
        assert streamed.conditional_entropy[var]["final"] == pytest.approx(h["final"], rel=1e-9, abs=1e-12)
    assert [v.to_json() for v in streamed.variables] == [v.to_json() for v in in_memory.variables]
    assert streamed.dataset_sha256 == painting.sha256
    check = streamed.diagnostics["stream"]["checks"][REWARD]
    assert check["kept"] and check["heldout_gain"] > 3 * check["heldout_stderr"] > 0


def test_stream_search_runs_on_a_bounded_sample(tmp_path, monkeypatch):
    data = generate(GridTask.painting(), 600, seed=3)
    seen = []

    def recording_discover(ds, *args, **kwargs):
        seen.append(ds.n_steps)
        return discover(ds, *args, **kwargs)

    monkeypatch.setattr(streaming, "discover", recording_discover)
    options = StreamOptions(chunk_steps=2000, sample_steps=25_000)
    graph = discover_npz(_npz(tmp_path, data), DiscoveryConfig(seed=1), options)
    assert len(seen) == 1 and 25_000 <= seen[0] <= 25_000 + int(data.episode_lengths.max())
    stream = graph.diagnostics["stream"]
    assert stream["n_steps"] == data.n_steps and stream["sample_steps"] == seen[0]
    assert [(u.attribute, u.center) for u in graph.memory_units] == [("tool", (1.0, 3.0, 2.0))]
    # Whole-data entropies are those of every step, not of the sample.
    for var in (REWARD, "tool"):
        h = graph.conditional_entropy[var]
        assert h["markov"] == pytest.approx(_reference_entropy(data, graph, var, set()), rel=1e-9, abs=1e-12)
        assert h["final"] == pytest.approx(_reference_entropy(data, graph, var, {"M0"}), rel=1e-9, abs=1e-12)
    assert graph.conditional_entropy[REWARD]["markov"] > 1e-3 and graph.conditional_entropy[REWARD]["final"] < 1e-9
    # The held-out episodes of the check lie outside the sample.
    assert stream["heldout_episodes"] == round(0.3 * data.n_episodes)
    again = discover_npz(_npz(tmp_path, data), DiscoveryConfig(seed=1), options)
    assert again.to_json() == graph.to_json()  # seeded: the same graph


def test_a_unit_that_fails_on_the_full_data_is_dropped(tmp_path, monkeypatch, painting):
    """A unit the sample suggested but the whole stream does not support goes (here: a ball the
    reward does not depend on, handed over by a stand-in search)."""
    def spurious_discover(ds, config, *args, **kwargs):
        unit = MemoryUnit("M0", "ball", tuple(float(v) for v in ds.observations["ball"][0]), 0.5, REWARD)
        variables = [Variable(a.name, "attribute", ("action",), dim=a.dim) for a in ds.attributes]
        variables += [Variable(ACTION, "action", ()), Variable(REWARD, "reward", ("tool", ACTION, "M0")),
                      Variable("M0", "memory", ("M0", "ball"))]
        return CausalGraph(variables, [unit], {}, config.to_json(), config.seed, ds.sha256, {"open": [REWARD]})

    monkeypatch.setattr(streaming, "discover", spurious_discover)
    graph = discover_npz(_npz(tmp_path, painting), DiscoveryConfig(seed=0), StreamOptions(chunk_steps=1000))
    check = graph.diagnostics["stream"]["checks"][REWARD]
    assert check["units"] == ["M0"] and not check["kept"]
    assert graph.memory_units == [] and graph.variable(REWARD).parents == ("tool", ACTION)
    assert all(v.kind != "memory" for v in graph.variables)
    h = graph.conditional_entropy[REWARD]
    assert h["final"] == h["markov"] > 0


def test_backoff_losses_by_hand():
    # Fit data: parent y in {0, 1}, x in {0, 1}; one memory bit m.
    y, m, x = np.array([0, 0, 0, 1, 1]), np.array([0, 1, 1, 0, 0]), np.array([0, 1, 1, 0, 1])
    tables = [CountTable(1), CountTable(2)]
    tables[0].add(x, [y])
    tables[1].add(x, [y, m])
    query_x, query_y, query_m = np.array([1, 0]), np.array([0, 1]), np.array([1, 0])
    losses = _backoff_losses(query_x, [query_y, query_m], tables, n_markov=1)
    marginal = {0: (2 + 1) / (5 + 2 + 1), 1: (3 + 1) / (5 + 2 + 1)}
    p0 = [(2 + marginal[1]) / (3 + 1), (1 + marginal[0]) / (2 + 1)]  # n(y=0, x=1) = 2 of n(y=0) = 3; n(1, 0) = 1 of 2
    p1 = [(2 + p0[0]) / (2 + 1), (1 + p0[1]) / (2 + 1)]  # n(y=0, m=1, x=1) = 2 of 2; n(y=1, m=0, x=0) = 1 of 2
    assert np.allclose(losses, -np.log([p0, p1]))


def test_stream_options_are_checked(tmp_path, painting):
    with pytest.raises(ConfigError, match="must be"):
        StreamOptions(sample_steps=10)
    with pytest.raises(ConfigError, match="estimator"):
        discover_npz(_npz(tmp_path, painting), DiscoveryConfig(estimator="kde"))


def test_noisy_data_takes_its_cells_from_the_sample(tmp_path):
    noisy = generate(GridTask.painting(), 300, seed=2, options=SyntheticOptions(noise=0.05))
    graph = discover_npz(_npz(tmp_path, noisy), DiscoveryConfig(seed=0), StreamOptions(chunk_steps=3000,
                                                                                       sample_steps=20_000))
    assert graph.diagnostics["stream"]["cells"] == "sample"
    assert [u.attribute for u in graph.memory_units] == ["tool"]
    assert np.allclose(graph.memory_units[0].center, (1, 3, 2), atol=0.2)
