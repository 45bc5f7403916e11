"""collect_dataset: format, determinism, episode ends, errors, progress."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.data import Dataset, load_dataset, save_dataset
from model.errors import ConfigError
from simulator.collect import collect_dataset
from simulator.tasks import TASKS


@pytest.mark.parametrize("task", sorted(TASKS))
def test_dataset_format(task: str, tmp_path: Path) -> None:
    info = TASKS[task]
    ds = collect_dataset(task, episodes=4, layout=2, seed=5)
    assert ds.attribute_names == [info.attribute] and ds.attributes[0].dim == 3
    assert ds.action_space.discrete and ds.action_space.n == 6
    assert ds.n_episodes == 4
    obs = ds.observations[info.attribute]
    assert obs.shape == (ds.n_steps + 4, 3) and obs.dtype == np.float64
    # Every observation is a tip position at a cell centre of the grid.
    env = info.make(2).unwrapped
    try:
        cells = np.rint((obs - env.origin) / env.pitch)  # type: ignore[attr-defined]
        np.testing.assert_allclose(obs, env.origin + env.pitch * cells, atol=1e-3)  # type: ignore[attr-defined]
        assert np.all(cells >= 0) and np.all(cells < np.array(env.shape))  # type: ignore[attr-defined]
    finally:
        env.close()
    # Episodes end at success (reward 1 on the last step only) or after 100 steps.
    for episode in ds.episodes():
        assert np.all(episode.rewards[:-1] == 0.0)
        assert episode.length == 100 or episode.rewards[-1] == 1.0
    # It validates as a Dataset through both file formats.
    for suffix in (".json", ".npz"):
        back = load_dataset(save_dataset(ds, tmp_path / f"d{suffix}"))
        assert back.sha256 == ds.sha256
    assert Dataset.from_json(ds.to_json()).sha256 == ds.sha256


@pytest.mark.parametrize("task", sorted(TASKS))
def test_same_seed_same_dataset(task: str) -> None:
    a = collect_dataset(task, episodes=3, layout=1, seed=11)
    b = collect_dataset(task, episodes=3, layout=1, seed=11)
    c = collect_dataset(task, episodes=3, layout=1, seed=12)
    assert a.sha256 == b.sha256
    assert c.sha256 != a.sha256


def test_random_exploration_has_the_documented_statistics() -> None:
    """Actions uniform over six; starts spread over the grid."""
    ds = collect_dataset("painting", episodes=12, layout=0, seed=0)
    counts = np.bincount(ds.actions, minlength=6)
    assert counts.min() > 0.1 * ds.n_steps  # 1/6 expected; a broken sampler would show
    starts = ds.observations["brush"][ds.obs_offsets[:-1]]
    assert len({tuple(np.round(s, 3)) for s in starts}) >= 8


def test_scripted_policy_data_succeeds_every_episode() -> None:
    ds = collect_dataset("tire", episodes=3, layout=4, seed=0, policy="scripted")
    assert ds.rewards.sum() == 3.0 and ds.episode_lengths.max() < 30


def test_progress_is_reported() -> None:
    calls: list[tuple[str, float, str]] = []
    collect_dataset("tire", episodes=3, layout=0, seed=0, progress=lambda *a: calls.append(a))
    assert [c[0] for c in calls] == ["simulate"] * 3
    assert [c[1] for c in calls] == pytest.approx([1 / 3, 2 / 3, 1.0])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"task": "juggling"},
        {"layout": 5},
        {"layout": -1},
        {"episodes": 0},
        {"episodes": 2.5},
        {"seed": -3},
        {"policy": "greedy"},
    ],
)
def test_bad_arguments_raise_config_error(kwargs: dict) -> None:
    args = {"task": "painting", "episodes": 1, "layout": 0, "seed": 0, **kwargs}
    with pytest.raises(ConfigError):
        collect_dataset(**args)
