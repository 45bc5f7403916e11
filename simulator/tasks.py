"""The task registry: what the service lists under ``/simulators`` and what the CLI accepts.

``TASKS[name]`` describes one task: its Gymnasium id, the name and size of the
observed attribute (the tool tip position, as collected datasets name it), the
number of actions and the layouts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np

from model.errors import ConfigError
from simulator import MAX_EPISODE_STEPS, PAINTING_ID, TIRE_ID
from simulator.base import ACTION_NAMES, GantryConfig
from simulator.painting import LAYOUTS as PAINTING_LAYOUTS
from simulator.painting import PaintingLayout
from simulator.tire import LAYOUTS as TIRE_LAYOUTS
from simulator.tire import TireLayout


@dataclass(frozen=True)
class LayoutInfo:
    """One placement of a task's objects."""

    index: int
    """Value of the ``layout`` option."""
    description: str
    """Where the objects are, in grid cells."""
    spec: PaintingLayout | TireLayout
    """The geometry itself (used by scripted policies and tests)."""

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "description": self.description}


@dataclass(frozen=True)
class TaskInfo:
    """A robot task as the rest of latchgraph sees it."""

    name: str
    """Short name (``painting``, ``tire``)."""
    env_id: str
    """Registered Gymnasium id."""
    attribute: str
    """Name of the observed attribute in datasets and policy observations."""
    dim: int
    """Floats per observation (the tip's x, y, z in metres)."""
    n_actions: int
    """Discrete actions (see ``actions``)."""
    layouts: tuple[LayoutInfo, ...]
    """The layouts, index = ``layout`` option."""
    summary: str
    """One sentence on the task."""
    max_episode_steps: int = MAX_EPISODE_STEPS
    """Steps before truncation."""
    actions: tuple[str, ...] = ACTION_NAMES
    """Meaning of each action index."""

    def check_layout(self, layout: Any) -> int:
        """``layout`` as an int, or :class:`ConfigError`."""
        if isinstance(layout, bool) or not isinstance(layout, (int, np.integer)) or not 0 <= layout < len(self.layouts):
            raise ConfigError(f"{self.name} has layouts 0..{len(self.layouts) - 1}, got {layout!r}", field="layout")
        return int(layout)

    def make(self, layout: int = 0, render_mode: str | None = None, config: GantryConfig | None = None) -> gym.Env:
        """A new environment (with the ``TimeLimit`` of the registration)."""
        self.check_layout(layout)
        return gym.make(self.env_id, layout=layout, render_mode=render_mode, config=config)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "env_id": self.env_id,
            "attribute": self.attribute,
            "dim": self.dim,
            "n_actions": self.n_actions,
            "actions": list(self.actions),
            "max_episode_steps": self.max_episode_steps,
            "summary": self.summary,
            "layouts": [layout.to_json() for layout in self.layouts],
        }


def _layouts(specs: tuple[PaintingLayout | TireLayout, ...]) -> tuple[LayoutInfo, ...]:
    return tuple(LayoutInfo(i, spec.describe(), spec) for i, spec in enumerate(specs))


TASKS: Mapping[str, TaskInfo] = MappingProxyType(
    {
        "painting": TaskInfo(
            name="painting",
            env_id=PAINTING_ID,
            attribute="brush",
            dim=3,
            n_actions=6,
            layouts=_layouts(PAINTING_LAYOUTS),
            summary="Dip the brush in the paint bucket, then press it on the canvas (+1, ends the episode).",
        ),
        "tire": TaskInfo(
            name="tire",
            env_id=TIRE_ID,
            attribute="drill",
            dim=3,
            n_actions=6,
            layouts=_layouts(TIRE_LAYOUTS),
            summary="Put the drill on each of the four lug nuts, then on the hub to take the wheel off (+1, ends).",
        ),
    }
)
"""All tasks by name (read-only)."""


def get_task(name: Any) -> TaskInfo:
    """``TASKS[name]``, or :class:`ConfigError` naming the known tasks."""
    if not isinstance(name, str) or name not in TASKS:
        raise ConfigError(f"unknown task {name!r} (known: {', '.join(sorted(TASKS))})", field="task")
    return TASKS[name]


def check_episodes(episodes: Any) -> int:
    """``episodes`` as an int >= 1, or :class:`ConfigError`."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ConfigError(f"must be an integer >= 1, got {episodes!r}", field="episodes")
    return int(episodes)


def check_seed(seed: Any) -> int:
    """``seed`` as an int >= 0, or :class:`ConfigError`."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"must be an integer >= 0, got {seed!r}", field="seed")
    return int(seed)
