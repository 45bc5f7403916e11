"""Streaming screening (model.streaming): chunked NPZ reading and count statistics equal the in-memory results."""

from __future__ import annotations

import numpy as np
import pytest

from model.discovery import ACTION, REWARD, DiscoveryConfig, _features, discover
from model.discretize import Discretizer
from model.entropy import CountsEstimator
from model.errors import ConfigError
from model.streaming import CountTable, NpzChunks, StreamCoding, screen_npz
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
