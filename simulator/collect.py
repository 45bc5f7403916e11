"""Collect exploration data from a robot task as a :class:`model.data.Dataset`.

One attribute, the tool tip position (named as ``TASKS[task].attribute``: ``brush``
or ``drill``), six discrete actions and the rewards. Each episode ends at success
(termination) or after ``MAX_EPISODE_STEPS`` steps (truncation). The seed fixes
everything: the start cells and the actions, so the same arguments give the same
dataset, bit for bit.
"""

from __future__ import annotations

import numpy as np

from model.data import ActionSpace, AttributeSpec, Dataset, Episode
from model.progress import ProgressCallback, silent
from simulator.rollout import make_policy, run_episode
from simulator.tasks import check_episodes, check_seed, get_task

DEFAULT_EPISODES = 300
"""Episodes the CLI collects when ``--episodes`` is not given."""


def collect_dataset(
    task: str,
    episodes: int,
    layout: int,
    seed: int,
    policy: str = "random",
    progress: ProgressCallback = silent,
) -> Dataset:
    """Run ``episodes`` episodes of ``policy`` (``random`` or ``scripted``) on one layout.

    Raises :class:`model.errors.ConfigError` for an unknown task, layout or policy and
    for counts or seeds out of range. ``progress("simulate", fraction, message)`` is
    called after every episode.
    """
    info = get_task(task)
    layout = info.check_layout(layout)
    check_episodes(episodes)

    env_seq, policy_seq = np.random.SeedSequence(check_seed(seed)).spawn(2)
    actor = make_policy(policy, info, layout, policy_seq)
    env = info.make(layout)
    recorded: list[Episode] = []
    successes = 0
    try:
        for i in range(episodes):
            first_seed = int(env_seq.generate_state(1)[0]) if i == 0 else None
            record = run_episode(env, actor, info.attribute, seed=first_seed)
            successes += record.success
            recorded.append(Episode({info.attribute: record.observations}, record.actions, record.rewards))
            progress("simulate", (i + 1) / episodes, f"episode {i + 1}/{episodes}, {successes} successes")
    finally:
        env.close()
    return Dataset.from_episodes(
        name=f"{info.name}-layout{layout}-{policy}-seed{seed}",
        attributes=[AttributeSpec(info.attribute, info.dim)],
        action_space=ActionSpace("discrete", n=info.n_actions),
        episodes=recorded,
    )
