"""run_policy and the task registry."""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np
import pytest
from sim_helpers import CASES

from model.errors import ConfigError
from simulator.rollout import Policy, RandomPolicy, run_policy
from simulator.scripted import ScriptedPolicy
from simulator.tasks import TASKS, get_task


@pytest.mark.parametrize(("task", "layout"), CASES)
def test_scripted_rollouts_always_succeed(task: str, layout: int) -> None:
    summary = run_policy(task, layout, ScriptedPolicy(task, layout), episodes=3, seed=layout)
    assert summary.success_rate == 1.0 and summary.mean_return == 1.0
    for episode in summary.episodes:
        assert len(episode.hidden) == episode.length + 1
        final = episode.hidden[-1]
        assert final == ({"loaded": True} if task == "painting" else {"nuts_loose": [True] * 4})
        first = episode.hidden[0]
        assert first == ({"loaded": False} if task == "painting" else {"nuts_loose": [False] * 4})


def test_random_rollouts_are_seeded_and_serialise() -> None:
    a = run_policy("painting", 0, "random", episodes=4, seed=3)
    b = run_policy("painting", 0, RandomPolicy(6, np.random.SeedSequence(3).spawn(2)[1]), episodes=4, seed=3)
    assert a.to_json() == b.to_json()
    doc = json.loads(json.dumps(a.to_json()))
    assert doc["n_episodes"] == 4 and len(doc["episodes"]) == 4
    assert doc["success_rate"] == a.success_rate
    assert {"return", "success", "length", "hidden"} <= set(doc["episodes"][0])
    assert all(e.length == 100 or e.success for e in a.episodes)


class _Stubborn:
    """Always pushes +z: never succeeds."""

    def __init__(self) -> None:
        self.resets = 0
        self.seen: list[Mapping[str, np.ndarray]] = []

    def reset(self) -> None:
        self.resets += 1

    def act(self, observation: Mapping[str, np.ndarray]) -> int:
        self.seen.append(observation)
        return 4


def test_policies_see_attribute_dicts_and_are_reset() -> None:
    policy = _Stubborn()
    assert isinstance(policy, Policy)
    summary = run_policy("tire", 2, policy, episodes=2, seed=0)
    assert policy.resets == 2 and summary.success_rate == 0.0
    assert [e.length for e in summary.episodes] == [100, 100]
    assert set(policy.seen[0]) == {"drill"} and policy.seen[0]["drill"].shape == (3,)


def test_bad_policies_and_arguments() -> None:
    class Bad(_Stubborn):
        def act(self, observation: Mapping[str, np.ndarray]) -> int:
            return 6

    with pytest.raises(ConfigError):
        run_policy("tire", 0, Bad(), episodes=1, seed=0)
    for kwargs in ({"task": "x"}, {"layout": 7}, {"episodes": 0}, {"seed": -1}, {"policy": "clever"}):
        args = {"task": "tire", "layout": 0, "policy": "random", "episodes": 1, "seed": 0, **kwargs}
        with pytest.raises(ConfigError):
            run_policy(**args)


def test_task_registry() -> None:
    assert sorted(TASKS) == ["painting", "tire"]
    assert TASKS["painting"].attribute == "brush" and TASKS["tire"].attribute == "drill"
    for info in TASKS.values():
        assert info.dim == 3 and info.n_actions == 6 and info.max_episode_steps == 100
        assert len(info.layouts) == 5 and [layout.index for layout in info.layouts] == list(range(5))
        doc = json.loads(json.dumps(info.to_json()))
        assert doc["env_id"] == info.env_id and all(layout["description"] for layout in doc["layouts"])
        env = info.make(4)
        try:
            assert env.unwrapped.layout == 4
        finally:
            env.close()
    assert len({layout.description for layout in TASKS["tire"].layouts}) == 5
    with pytest.raises(ConfigError):
        get_task("juggling")
    with pytest.raises(TypeError):
        TASKS["x"] = TASKS["tire"]  # type: ignore[index]


def test_docs_list_the_layouts_as_the_code_has_them() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "SIMULATOR.md").read_text()
    for task in ("painting", "tire"):
        section = text.split("## Painting" if task == "painting" else "## Tire")[1].split("\n## ")[0]
        rows = {line.split("|")[1].strip(): line for line in section.splitlines() if line.startswith("| ")}
        for layout in TASKS[task].layouts:
            spec = layout.spec
            cells = [spec.bucket] if task == "painting" else [spec.hub, *spec.nuts]  # type: ignore[union-attr]
            row = rows[str(layout.index)]
            assert all(str(cell) in row for cell in cells), row
            if task == "painting":
                assert f"| {spec.canvas} |" in row  # type: ignore[union-attr]
