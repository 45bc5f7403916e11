"""Offscreen rendering and the GIF / MP4 writers."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from sim_helpers import make_env

from model.errors import ConfigError
from simulator.render import write_gif, write_mp4, write_png
from simulator.rollout import run_policy
from simulator.tasks import TASKS


@pytest.mark.parametrize("task", sorted(TASKS))
def test_frames_are_not_blank_and_change_when_the_robot_moves(task: str) -> None:
    env = make_env(task, render_mode="rgb_array")
    try:
        env.reset(options={"start": (1, 2, 2)})
        first = env.render()
        again = env.render()
        env.step(3)  # -y: a free move in both grids
        moved = env.render()
    finally:
        env.close()
    assert first.shape == (360, 480, 3) and first.dtype == np.uint8
    assert first.std() > 20, "a blank frame"
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 100
    assert np.array_equal(first, again)
    changed = np.any(first != moved, axis=2).mean()
    assert 0.001 < changed < 0.5


def test_events_change_colours_in_frames() -> None:
    env = make_env("painting", layout=0, render_mode="rgb_array")
    bucket = TASKS["painting"].layouts[0].spec.bucket  # type: ignore[union-attr]
    above = (bucket[0], bucket[1], 1)
    try:
        env.reset(options={"start": above})
        env.step(5)  # into the bucket
        env.step(4)  # and out again: now only the colours differ from the start
        loaded = env.render()
        env.reset(options={"start": above})
        clean = env.render()
    finally:
        env.close()
    assert np.any(loaded != clean, axis=2).mean() > 0.001


def test_no_frames_without_render_mode_and_close_releases_the_renderer() -> None:
    env = make_env("tire")
    env.reset(seed=0)
    assert env.render() is None
    env.close()
    raw = make_env("tire", render_mode="rgb_array").unwrapped
    raw.reset(seed=0)
    raw.render()
    assert raw._renderer is not None  # type: ignore[attr-defined]
    raw.close()
    assert raw._renderer is None  # type: ignore[attr-defined]


@pytest.mark.parametrize(("task", "suffix"), [("painting", ".gif"), ("tire", ".mp4")])
def test_run_policy_renders_the_successful_episode(task: str, suffix: str, tmp_path: Path) -> None:
    path = tmp_path / f"episode{suffix}"
    summary = run_policy(task, 1, "scripted", episodes=1, seed=0, render_path=path)
    assert summary.rendered == [str(path)] and summary.rendered_episode == 0
    assert _frame_count(path) == summary.episodes[0].length + 1
    if suffix == ".gif":
        frames = iio.imread(path, index=None)
        assert frames[..., :3].std() > 20
        assert np.any(frames[0] != frames[-1])


def _frame_count(path: Path) -> int:
    if path.suffix == ".gif":
        return int(iio.imread(path, index=None).shape[0])
    import imageio_ffmpeg

    return int(imageio_ffmpeg.count_frames_and_secs(str(path))[0])


def test_writers_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8) for _ in range(5)]
    write_mp4(frames, tmp_path / "a.mp4")
    assert _frame_count(tmp_path / "a.mp4") == 5
    write_gif(frames, tmp_path / "a.gif")
    assert _frame_count(tmp_path / "a.gif") == 5
    write_png(frames[0], tmp_path / "a.png")
    assert np.array_equal(iio.imread(tmp_path / "a.png"), frames[0])
    with pytest.raises(ConfigError):
        write_gif([], tmp_path / "b.gif")
    with pytest.raises(ConfigError):
        write_gif([np.zeros((8, 8), dtype=np.uint8)], tmp_path / "b.gif")
    with pytest.raises(ConfigError):
        run_policy("tire", 0, "random", episodes=1, seed=0, render_path=tmp_path / "b.avi")
