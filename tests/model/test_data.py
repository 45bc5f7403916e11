"""Datasets: the two interchange formats and their validation."""

from __future__ import annotations

import copy
import io
import json

import numpy as np
import pytest

from model.data import ActionSpace, AttributeSpec, Dataset, load_dataset, save_dataset
from model.errors import DatasetError
from model.synthetic import GridTask, generate


def small_doc() -> dict:
    return {
        "name": "tiny",
        "attributes": [{"name": "brush", "dim": 3}],
        "action_space": {"kind": "discrete", "n": 6},
        "trajectories": [
            {"observations": {"brush": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]}, "actions": [0, 2], "rewards": [0, 1]},
            {"observations": {"brush": [[2, 2, 2], [2, 2, 1]]}, "actions": [5], "rewards": [0.5]},
        ],
    }


def test_json_round_trip_keeps_everything() -> None:
    ds = Dataset.from_json(small_doc())
    assert ds.n_episodes == 2 and ds.n_steps == 3
    assert ds.episode_lengths.tolist() == [2, 1]
    assert ds.to_json() == json.loads(json.dumps(ds.to_json()))
    again = Dataset.from_json(ds.to_json())
    assert again.sha256 == ds.sha256
    np.testing.assert_array_equal(again.episode(1).observations["brush"], [[2, 2, 2], [2, 2, 1]])


def test_npz_round_trip_and_hash() -> None:
    ds = generate(GridTask.painting(), 20, seed=3)
    back = Dataset.from_npz(ds.to_npz_bytes())
    assert back.sha256 == ds.sha256
    np.testing.assert_array_equal(back.observations["tool"], ds.observations["tool"])
    np.testing.assert_array_equal(back.actions, ds.actions)
    assert back.action_space == ds.action_space


def test_npz_without_meta_infers_attributes() -> None:
    ds = generate(GridTask.painting(), 5, seed=0)
    buffer = io.BytesIO()
    np.savez(buffer, **{"obs.tool": ds.observations["tool"]}, actions=ds.actions, rewards=ds.rewards,
             episode_lengths=ds.episode_lengths)
    back = Dataset.from_npz(buffer.getvalue())
    assert back.attributes == (AttributeSpec("tool", 3),)
    assert back.action_space.kind == "discrete"


def test_npz_with_pickled_objects_is_refused() -> None:
    buffer = io.BytesIO()
    np.savez(buffer, actions=np.array([{"a": 1}], dtype=object), rewards=np.zeros(1), episode_lengths=np.ones(1))
    with pytest.raises(DatasetError, match="pickle"):
        Dataset.from_npz(buffer.getvalue())


def test_hash_ignores_the_name_but_not_the_content() -> None:
    a = Dataset.from_json(small_doc())
    doc = small_doc()
    doc["name"] = "other"
    assert Dataset.from_json(doc).sha256 == a.sha256
    doc["trajectories"][0]["rewards"][0] = 0.25
    assert Dataset.from_json(doc).sha256 != a.sha256


def test_files_by_suffix(tmp_path) -> None:
    ds = Dataset.from_json(small_doc())
    for name in ("d.json", "d.npz"):
        path = save_dataset(ds, tmp_path / name)
        assert load_dataset(path).sha256 == ds.sha256
    with pytest.raises(DatasetError, match="unsupported"):
        save_dataset(ds, tmp_path / "d.csv")
    with pytest.raises(DatasetError, match="no such file"):
        load_dataset(tmp_path / "missing.npz")


def _mutate(path: list, value) -> dict:
    doc = copy.deepcopy(small_doc())
    target = doc
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return doc


@pytest.mark.parametrize(
    ("path", "value", "episode", "field", "message"),
    [
        (["trajectories", 1, "observations", "ball"], [[0, 0, 0], [0, 0, 0]], 1, "observations.ball", "unknown"),
        (["trajectories", 0, "observations", "brush"], KeyError, 0, "observations.brush", "missing"),
        (["trajectories", 0, "observations", "brush", 1], [1, 0], 0, "observations.brush", "3 numbers"),
        (["trajectories", 0, "observations", "brush"], [[0, 0, 0], [1, 0, 0]], 0, "observations.brush", "T+1"),
        (["trajectories", 1, "actions"], [1, 2], 1, "actions", "one action per step"),
        (["trajectories", 0, "observations", "brush", 2, 0], float("nan"), 0, "observations.brush", "NaN"),
        (["trajectories", 0, "rewards", 1], float("inf"), 0, "rewards", "infinity"),
        (["trajectories", 1, "actions", 0], 6, 1, "actions", "outside"),
        (["trajectories", 1, "actions", 0], 1.5, 1, "actions", "integer"),
        (["trajectories", 0, "rewards"], "x", 0, "rewards", "list"),
    ],
)
def test_validation_names_episode_and_field(path, value, episode, field, message) -> None:
    with pytest.raises(DatasetError) as info:
        Dataset.from_json(_mutate(path, value))
    error = info.value
    assert error.episode == episode
    assert error.field is not None and error.field.endswith(field)
    assert message in str(error)


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({**small_doc(), "trajectories": []}, "trajectories"),
        ({**small_doc(), "attributes": []}, "attributes"),
        ({**small_doc(), "action_space": {"kind": "discrete"}}, "action_space.n"),
        ({**small_doc(), "action_space": {"kind": "joystick"}}, "action_space.kind"),
        ({**small_doc(), "attributes": [{"name": "reward", "dim": 1}]}, "attributes[0].name"),
        ({**small_doc(), "attributes": [{"name": "brush", "dim": 0}]}, "attributes[0].dim"),
    ],
)
def test_dataset_level_errors(doc, field) -> None:
    with pytest.raises(DatasetError) as info:
        Dataset.from_json(doc)
    assert info.value.field == field


def test_continuous_actions() -> None:
    doc = small_doc()
    doc["action_space"] = {"kind": "continuous", "dim": 2}
    doc["trajectories"][0]["actions"] = [[0.1, 0.2], [0.3, 0.4]]
    doc["trajectories"][1]["actions"] = [[1.0, -1.0]]
    ds = Dataset.from_json(doc)
    assert ds.actions.shape == (3, 2)
    assert Dataset.from_npz(ds.to_npz_bytes()).action_space == ActionSpace("continuous", dim=2)
    doc["trajectories"][1]["actions"] = [[1.0]]
    with pytest.raises(DatasetError, match="2 numbers"):
        Dataset.from_json(doc)


def test_flat_arrays_are_checked_too() -> None:
    ds = generate(GridTask.painting(), 3, seed=0)
    with pytest.raises(DatasetError, match="T\\+1"):
        Dataset(ds.name, ds.attributes, ds.action_space, {"tool": ds.observations["tool"][:-1]}, ds.actions,
                ds.rewards, ds.episode_lengths)
    bad = ds.observations["tool"].copy()
    bad[ds.obs_offsets[2] + 1, 0] = np.nan
    with pytest.raises(DatasetError) as info:
        Dataset(ds.name, ds.attributes, ds.action_space, {"tool": bad}, ds.actions, ds.rewards, ds.episode_lengths)
    assert info.value.episode == 2


def test_subset_and_step_index() -> None:
    ds = generate(GridTask.painting(), 6, seed=1)
    sub = ds.subset([4, 1])
    assert sub.n_episodes == 2
    np.testing.assert_array_equal(sub.episode(0).actions, ds.episode(4).actions)
    episode, time = ds.step_index()
    rows = ds.current_obs_rows()
    for i in range(ds.n_episodes):
        ep = ds.episode(i)
        mask = episode == i
        assert time[mask].tolist() == list(range(ep.length))
        np.testing.assert_array_equal(ds.observations["tool"][rows[mask]], ep.observations["tool"][:-1])
