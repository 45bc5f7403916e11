"""MuJoCo robot tasks as Gymnasium environments: painting and tire removal.

Importing the package registers ``latchgraph/Painting-v0`` and ``latchgraph/Tire-v0``
(episodes of :data:`MAX_EPISODE_STEPS` steps, then truncation). See ``docs/SIMULATOR.md``.

Rendering is offscreen. Without ``MUJOCO_GL`` and without a display, the package
selects EGL (Mesa's software rasteriser works without a GPU) -- before MuJoCo is
imported, which is when MuJoCo reads the variable.
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

import gymnasium  # noqa: E402

PAINTING_ID = "latchgraph/Painting-v0"
TIRE_ID = "latchgraph/Tire-v0"
MAX_EPISODE_STEPS = 100
"""Steps per episode before the ``TimeLimit`` wrapper truncates it."""


def register_envs() -> None:
    """Register both environment ids with Gymnasium (idempotent)."""
    for env_id, entry_point in ((PAINTING_ID, "simulator.painting:PaintingEnv"), (TIRE_ID, "simulator.tire:TireEnv")):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS)


register_envs()

__all__ = ["MAX_EPISODE_STEPS", "PAINTING_ID", "TIRE_ID", "register_envs"]
