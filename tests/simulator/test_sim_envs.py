"""The Gymnasium environments: API, physics against geometry, hidden state, rewards."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from sim_helpers import CASES, cell_path, make_env

import simulator
from model.errors import ConfigError
from simulator.base import MOVES
from simulator.painting import PaintingEnv
from simulator.scripted import ScriptedPolicy, shortest_plan
from simulator.tasks import TASKS
from simulator.tire import TireEnv

TASK_NAMES = sorted(TASKS)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env_passes(task: str) -> None:
    env = make_env(task, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
    finally:
        env.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_registration(task: str) -> None:
    info = TASKS[task]
    assert info.env_id in (simulator.PAINTING_ID, simulator.TIRE_ID)
    spec = gym.spec(info.env_id)
    assert spec.max_episode_steps == 100
    env = gym.make(info.env_id, layout=2)
    try:
        assert env.action_space == gym.spaces.Discrete(6)
        assert env.observation_space.shape == (3,) and env.observation_space.dtype == np.float64
        assert env.unwrapped.layout == 2
    finally:
        env.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_truncates_after_100_steps(task: str) -> None:
    env = make_env(task)
    try:
        env.reset(seed=3)
        for t in range(100):
            # Up, against the ceiling of the grid once there: never an event, never a success.
            _, reward, terminated, truncated, _ = env.step(4)
            assert reward == 0.0 and not terminated
            assert truncated == (t == 99)
    finally:
        env.close()


@pytest.mark.parametrize("task", TASK_NAMES)
def test_seeded_runs_are_reproducible_step_for_step(task: str) -> None:
    actions = np.random.default_rng(0).integers(0, 6, size=60)

    def run(seed: int) -> list[tuple]:
        env = make_env(task, layout=1)
        try:
            obs, info = env.reset(seed=seed)
            trace = [(obs.tobytes(), info["cell"])]
            for action in actions:
                obs, reward, terminated, truncated, info = env.step(int(action))
                trace.append((obs.tobytes(), reward, terminated, info["cell"], str(info["hidden"])))
                if terminated:
                    obs, info = env.reset()
                    trace.append((obs.tobytes(), info["cell"]))
        finally:
            env.close()
        return trace

    assert run(7) == run(7)
    starts = {run(seed)[0][1] for seed in range(6)}
    assert len(starts) > 1, "different seeds should give different start cells"


@pytest.mark.parametrize("task", TASK_NAMES)
def test_observations_are_copies(task: str) -> None:
    env = make_env(task)
    try:
        obs, _ = env.reset(seed=0)
        tip = env.unwrapped.data.site("tip").xpos
        assert not np.shares_memory(obs, tip)
        obs[:] = 123.0
        assert np.all(env.unwrapped.tip_position() != 123.0)
        first, *_ = env.step(4)
        second, *_ = env.step(5)
        assert not np.shares_memory(first, second)
    finally:
        env.close()


@pytest.mark.parametrize(("task", "layout"), CASES)
def test_start_cells_avoid_events_and_depend_on_seed(task: str, layout: int) -> None:
    env = make_env(task, layout)
    spec = TASKS[task].layouts[layout].spec
    forbidden = {spec.bucket} if task == "painting" else {spec.hub, *spec.nuts}  # type: ignore[union-attr]
    try:
        env.reset(seed=layout)
        starts = [env.reset()[1]["cell"] for _ in range(150)]
        hidden = [env.reset()[1]["hidden"] for _ in range(3)]
    finally:
        env.close()
    assert not forbidden & set(starts)
    assert len(set(starts)) > 20
    assert all(not any(np.ravel(list(h.values()))) for h in hidden)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_reset_options(task: str) -> None:
    env = make_env(task, layout=0)
    try:
        obs, info = env.reset(options={"layout": 4, "start": (1, 1, 2)})
        assert info["layout"] == 4 and info["cell"] == (1, 1, 2)
        np.testing.assert_allclose(obs, env.unwrapped.cell_center((1, 1, 2)), atol=1e-9)
        assert env.reset()[1]["layout"] == 4, "the layout option is kept for later episodes"
        for bad in ({"layout": 5}, {"layout": -1}, {"layout": 1.0}, {"colour": 1}):
            with pytest.raises(ConfigError):
                env.reset(options=bad)
        event = TASKS[task].layouts[4].spec
        cell = event.bucket if task == "painting" else event.hub  # type: ignore[union-attr]
        with pytest.raises(ConfigError):
            env.reset(options={"layout": 4, "start": cell})
    finally:
        env.close()
    env_class = PaintingEnv if task == "painting" else TireEnv
    for bad in (9, -1, True):
        with pytest.raises(ConfigError):
            env_class(layout=bad)


def _blocker(task: str, info: dict) -> str | None:
    if not info["blocked"]:
        return None
    touched = set(info["touched"])
    if task == "painting" and touched & {"canvas", "bucket"}:
        assert len(touched) == 1
        return touched.pop()
    return "boundary"  # a joint limit (touched empty) or, for the tire, the wheel behind layer x = 0


@pytest.mark.parametrize(("task", "layout"), CASES)
def test_every_move_from_every_cell_matches_the_geometry(task: str, layout: int) -> None:
    """Exhaustive: free moves reach the adjacent cell centre; moves into walls or solids leave the tool in place."""
    env = make_env(task, layout).unwrapped
    spec = TASKS[task].layouts[layout].spec
    try:
        starts = env.start_cells()
        for start in starts:
            for action in range(6):
                env.reset(options={"start": start})
                _check_move(env, task, spec, start, action)
        if task == "painting":  # the bucket cell cannot be a start cell: get in from above first
            above = (spec.bucket[0], spec.bucket[1], 1)  # type: ignore[union-attr]
            for action in range(6):
                env.reset(options={"start": above})
                env.step(5)
                assert env.cell == spec.bucket  # type: ignore[union-attr]
                _check_move(env, task, spec, spec.bucket, action)  # type: ignore[union-attr]
    finally:
        env.close()


def _check_move(env: gym.Env, task: str, spec: object, start: tuple, action: int) -> None:
    before = env.unwrapped.tip_position()  # type: ignore[attr-defined]
    obs, _, _, _, info = env.step(action)
    expected, blocker = spec.transition(start, action, env.shape)  # type: ignore[attr-defined]
    assert info["cell"] == expected, (start, action)
    assert _blocker(task, info) == blocker, (start, action, info["touched"])
    tol = env.config.arrive_tol * env.pitch  # type: ignore[attr-defined]
    np.testing.assert_allclose(obs, env.cell_center(expected), atol=tol)  # type: ignore[attr-defined]
    if blocker is None:
        np.testing.assert_allclose(obs - before, env.pitch * MOVES[action], atol=2 * tol)  # type: ignore[attr-defined]
    else:
        np.testing.assert_allclose(obs, before, atol=2 * tol)


def _inside_bucket(env: PaintingEnv, tip: np.ndarray) -> bool:
    """From the bucket's geoms: inside the walls, above the bottom, below the rim."""
    m, d = env.model, env.data
    wall = m.geom("bucket_wall_px")
    inner = wall.pos[0] - wall.size[0]
    rim = d.geom("bucket_wall_px").xpos[2] + wall.size[2]
    bottom = d.geom("bucket_bottom").xpos[2] + m.geom("bucket_bottom").size[2]
    centre = d.body("bucket").xpos
    return bool(np.all(np.abs(tip[:2] - centre[:2]) < inner) and bottom < tip[2] < rim)


@pytest.mark.parametrize("layout", range(5))
def test_brush_loads_exactly_when_its_tip_is_in_the_bucket(layout: int) -> None:
    env = make_env("painting", layout)
    raw: PaintingEnv = env.unwrapped  # type: ignore[assignment]
    policy = ScriptedPolicy("painting", layout)
    rng = np.random.default_rng(layout)
    loads = 0
    try:
        obs, info = env.reset(seed=layout)
        for t in range(300):
            # Mostly random, sometimes the scripted policy: many visits to the bucket either way.
            action = policy.act({"brush": obs}) if t % 3 else int(rng.integers(6))
            was = info["hidden"]["loaded"]
            obs, reward, terminated, truncated, info = env.step(action)
            now = info["hidden"]["loaded"]
            assert now == (was or _inside_bucket(raw, obs)), t
            assert now == (was or info["cell"] == raw.spec_layout.bucket)
            loads += now and not was
            if terminated or truncated:
                obs, info = env.reset()
                policy.reset()
    finally:
        env.close()
    assert loads >= 5


@pytest.mark.parametrize("layout", range(5))
def test_nut_loosens_exactly_when_the_drill_is_on_it(layout: int) -> None:
    env = make_env("tire", layout)
    raw: TireEnv = env.unwrapped  # type: ignore[assignment]
    policy = ScriptedPolicy("tire", layout)
    rng = np.random.default_rng(layout)
    loosened = 0
    try:
        obs, info = env.reset(seed=layout)
        for t in range(300):
            action = policy.act({"drill": obs}) if t % 3 else int(rng.integers(6))
            was = info["hidden"]["nuts_loose"]
            obs, reward, terminated, truncated, info = env.step(action)
            now = info["hidden"]["nuts_loose"]
            for i in range(4):
                nut = raw.data.body(f"nut{i}").xpos  # the nut head's axis point, on the wheel face plane
                on_nut = bool(np.all(np.abs(obs - nut) < 0.25 * raw.pitch))
                assert now[i] == (was[i] or on_nut), (t, i)
                assert now[i] == (was[i] or info["cell"] == raw.spec_layout.nuts[i])
                loosened += now[i] and not was[i]
            if terminated or truncated:
                obs, info = env.reset()
                policy.reset()
    finally:
        env.close()
    assert loosened >= 8


@pytest.mark.parametrize(("task", "layout"), CASES)
def test_scripted_policy_succeeds_in_the_fewest_steps(task: str, layout: int) -> None:
    info = TASKS[task]
    env = make_env(task, layout)
    policy = ScriptedPolicy(task, layout)
    try:
        for seed in range(3):
            obs, step_info = env.reset(seed=seed)
            policy.reset()
            hidden = (False,) if task == "painting" else (False,) * 4
            optimum = len(shortest_plan(info.layouts[layout].spec, env.unwrapped.shape, (step_info["cell"], hidden)))
            rewards = []
            terminated = truncated = False
            while not (terminated or truncated):
                obs, reward, terminated, truncated, step_info = env.step(policy.act({info.attribute: obs}))
                rewards.append(reward)
            assert terminated and not truncated and step_info["success"]
            assert rewards == [0.0] * (optimum - 1) + [1.0]
            part = "paint" if task == "painting" else "wheel_off"
            assert step_info["reward_parts"] == {part: 1.0}
    finally:
        env.close()


@pytest.mark.parametrize("layout", range(5))
def test_pressing_pays_only_with_a_loaded_brush(layout: int) -> None:
    env = make_env("painting", layout)
    raw: PaintingEnv = env.unwrapped  # type: ignore[assignment]
    spec = raw.spec_layout
    face = next(c for c in raw.start_cells() if spec.on_face(c, raw.shape))
    try:
        env.reset(options={"start": face})
        for _ in range(3):  # unloaded presses: blocked by the canvas, nothing paid, the episode goes on
            _, reward, terminated, _, info = env.step(spec.press_action)
            assert (reward, terminated, info["touched"], info["cell"]) == (0.0, False, ["canvas"], face)
        for action in cell_path("painting", layout, face, spec.bucket) + cell_path("painting", layout, spec.bucket,
                                                                                   face):
            _, reward, terminated, _, info = env.step(action)
            assert reward == 0.0 and not terminated
        assert info["hidden"]["loaded"] and info["cell"] == face
        _, reward, terminated, _, info = env.step(spec.press_action)
        assert (reward, terminated, info["success"], info["cell"]) == (1.0, True, True, face)
        env.reset(options={"start": face})
        assert env.step(spec.press_action)[1] == 0.0, "the load does not carry over to the next episode"
    finally:
        env.close()


@pytest.mark.parametrize("layout", range(5))
def test_wheel_comes_off_only_after_all_four_nuts(layout: int) -> None:
    env = make_env("tire", layout)
    raw: TireEnv = env.unwrapped  # type: ignore[assignment]
    spec = raw.spec_layout
    start = (1, spec.hub[1], spec.hub[2])
    try:
        env.reset(options={"start": start})
        cell = start
        for i, nut in enumerate(spec.nuts[:3]):  # three nuts, then the hub: nothing happens
            for action in cell_path("tire", layout, cell, nut, avoid=frozenset({spec.hub, *spec.nuts[i + 1:]})):
                _, reward, terminated, _, info = env.step(action)
                assert reward == 0.0 and not terminated
            cell = nut
        for action in cell_path("tire", layout, cell, spec.hub, avoid=frozenset({spec.nuts[3]})):
            _, reward, terminated, _, info = env.step(action)
            assert reward == 0.0 and not terminated
        assert info["cell"] == spec.hub and info["hidden"]["nuts_loose"] == [True, True, True, False]
        for action in cell_path("tire", layout, spec.hub, spec.nuts[3]):
            _, reward, terminated, _, info = env.step(action)
            assert reward == 0.0 and not terminated
        path = cell_path("tire", layout, spec.nuts[3], spec.hub)
        for action in path[:-1]:
            assert env.step(action)[1] == 0.0
        _, reward, terminated, _, info = env.step(path[-1])
        assert (reward, terminated, info["success"]) == (1.0, True, True)
        assert info["hidden"]["nuts_loose"] == [True] * 4
    finally:
        env.close()


def test_no_nut_is_next_to_the_hub() -> None:
    for layout in TASKS["tire"].layouts:
        hub = np.array(layout.spec.hub)  # type: ignore[union-attr]
        for nut in layout.spec.nuts:  # type: ignore[union-attr]
            assert np.abs(np.array(nut) - hub).sum() >= 2


def test_bad_actions_are_refused() -> None:
    env = make_env("painting").unwrapped
    try:
        env.reset(seed=0)
        for bad in (6, -1, 2.5, "x"):
            with pytest.raises(ConfigError):
                env.step(bad)
    finally:
        env.close()

