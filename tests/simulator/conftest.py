"""Simulator tests: offscreen rendering without a GPU (EGL, Mesa's software driver)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
