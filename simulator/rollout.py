"""Run a policy on a task: returns, success, hidden-state traces, and optionally a video.

A policy is anything with ``reset()`` and ``act(observation) -> int``, where the
observation is ``{attribute name: (3,) float array}`` (``TASKS[task].attribute``), the
same names the collected datasets use. ``run_policy`` also takes the policy names
``"random"`` and ``"scripted"``.

Rendering replays the chosen episode (its start cell and actions) in a second,
rendering env; the physics is deterministic, so the replay is checked to match.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from model.errors import ConfigError
from model.progress import ProgressCallback, silent
from simulator.render import write_gif, write_mp4
from simulator.tasks import TaskInfo, check_episodes, check_seed, get_task

POLICIES = ("random", "scripted")
"""Policy names :func:`make_policy` knows."""


@runtime_checkable
class Policy(Protocol):
    """What a rollout needs of a policy (the same shape as ``model.planning.Policy``)."""

    def reset(self) -> None: ...

    def act(self, observation: Mapping[str, np.ndarray]) -> int: ...


class RandomPolicy:
    """Uniformly random actions from its own seeded generator (the exploration policy)."""

    def __init__(self, n_actions: int, seed: int | np.random.SeedSequence) -> None:
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Nothing to forget: the generator runs on across episodes."""

    def act(self, observation: Mapping[str, np.ndarray]) -> int:
        del observation
        return int(self.rng.integers(self.n_actions))


def make_policy(name: str, task: TaskInfo, layout: int, seed: int | np.random.SeedSequence) -> Policy:
    """``"random"`` (seeded) or ``"scripted"`` (optimal, from the true geometry)."""
    if name == "random":
        return RandomPolicy(task.n_actions, seed)
    if name == "scripted":
        from simulator.scripted import ScriptedPolicy

        return ScriptedPolicy(task.name, layout)
    raise ConfigError(f"unknown policy {name!r} (known: {', '.join(POLICIES)})", field="policy")


@dataclass
class EpisodeRecord:
    """One episode as it happened."""

    start: tuple[int, int, int]
    """Start cell."""
    observations: np.ndarray
    """``(T + 1, 3)`` tip positions."""
    actions: np.ndarray
    """``(T,)`` int64."""
    rewards: np.ndarray
    """``(T,)`` float64."""
    hidden: list[dict[str, Any]]
    """Hidden state at each observation (``T + 1`` entries; entry ``t`` is the state at ``o_t``)."""
    success: bool
    """The task was completed (the episode terminated)."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def run_episode(env: gym.Env, policy: Policy, attribute: str, seed: int | None = None,
                options: dict[str, Any] | None = None) -> EpisodeRecord:
    """Reset ``env`` (and ``policy``), act until termination or truncation."""
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    start = tuple(info["cell"])
    observations, actions, rewards, hidden = [obs], [], [], [info["hidden"]]
    n = int(env.action_space.n)  # type: ignore[attr-defined]
    while True:
        action = policy.act({attribute: obs.copy()})
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= action < n:
            raise ConfigError(f"the policy returned {action!r}, not an action in [0, {n})", field="policy")
        obs, reward, terminated, truncated, info = env.step(int(action))
        observations.append(obs)
        actions.append(int(action))
        rewards.append(float(reward))
        hidden.append(info["hidden"])
        if terminated or truncated:
            break
    return EpisodeRecord(
        start=start,  # type: ignore[arg-type]
        observations=np.asarray(observations, dtype=np.float64),
        actions=np.asarray(actions, dtype=np.int64),
        rewards=np.asarray(rewards, dtype=np.float64),
        hidden=hidden,
        success=bool(info["success"]),
    )


def replay_frames(task: TaskInfo, layout: int, record: EpisodeRecord) -> list[np.ndarray]:
    """Frames of ``record`` re-simulated in a rendering env (``T + 1`` frames)."""
    env = task.make(layout, render_mode="rgb_array")
    try:
        obs, _ = env.reset(options={"start": record.start})
        frames = [env.render()]
        replayed = [obs]
        for action in record.actions:
            obs, *_ = env.step(int(action))
            replayed.append(obs)
            frames.append(env.render())
    finally:
        env.close()
    if not np.array_equal(np.asarray(replayed), record.observations):
        raise RuntimeError("the replay diverged from the recorded episode (the physics should be deterministic)")
    return [np.asarray(f) for f in frames]


@dataclass
class EpisodeSummary:
    """Per-episode figures of a rollout."""

    return_: float
    """Sum of rewards (``"return"`` in JSON)."""
    success: bool
    length: int
    """Steps taken."""
    hidden: list[dict[str, Any]]
    """Hidden state at each of the ``length + 1`` observations."""

    def to_json(self) -> dict[str, Any]:
        return {"return": self.return_, "success": self.success, "length": self.length, "hidden": self.hidden}


@dataclass
class RolloutSummary:
    """The outcome of :func:`run_policy`."""

    task: str
    layout: int
    seed: int
    episodes: list[EpisodeSummary]
    rendered: list[str] = field(default_factory=list)
    """Video files written."""
    rendered_episode: int | None = None
    """Index of the episode in the video."""

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.return_ for e in self.episodes])) if self.episodes else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "layout": self.layout,
            "seed": self.seed,
            "n_episodes": len(self.episodes),
            "success_rate": self.success_rate,
            "mean_return": self.mean_return,
            "episodes": [e.to_json() for e in self.episodes],
            "rendered": list(self.rendered),
            "rendered_episode": self.rendered_episode,
        }


def run_policy(
    task: str,
    layout: int,
    policy: Policy | str,
    episodes: int,
    seed: int,
    render_path: str | Path | None = None,
    progress: ProgressCallback = silent,
) -> RolloutSummary:
    """Run ``episodes`` episodes of ``policy``; seeded, so the same arguments give the same summary.

    With ``render_path`` (``.gif`` or ``.mp4``), the first successful episode (the first
    episode if none succeeded) is written there as an animation.
    """
    info = get_task(task)
    layout = info.check_layout(layout)
    check_episodes(episodes)
    if render_path is not None and Path(render_path).suffix.lower() not in (".gif", ".mp4"):
        raise ConfigError(f"render_path must end in .gif or .mp4, got {str(render_path)!r}", field="render_path")
    env_seq, policy_seq = np.random.SeedSequence(check_seed(seed)).spawn(2)
    if isinstance(policy, str):
        policy = make_policy(policy, info, layout, policy_seq)
    env = info.make(layout)
    records: list[EpisodeRecord] = []
    try:
        for i in range(episodes):
            first_seed = int(env_seq.generate_state(1)[0]) if i == 0 else None
            records.append(run_episode(env, policy, info.attribute, seed=first_seed))
            progress("rollout", (i + 1) / episodes, f"episode {i + 1}/{episodes}")
    finally:
        env.close()
    summary = RolloutSummary(
        task=info.name,
        layout=layout,
        seed=seed,
        episodes=[EpisodeSummary(float(r.rewards.sum()), r.success, r.length, r.hidden) for r in records],
    )
    if render_path is not None:
        chosen = next((i for i, r in enumerate(records) if r.success), 0)
        progress("render", 0.0, f"rendering episode {chosen}")
        frames = replay_frames(info, layout, records[chosen])
        path = Path(render_path)
        (write_mp4 if path.suffix.lower() == ".mp4" else write_gif)(frames, path)
        summary.rendered, summary.rendered_episode = [str(path)], chosen
        progress("render", 1.0, f"wrote {path}")
    return summary

