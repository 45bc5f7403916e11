"""Write rendered episodes as animated GIF (Pillow) or MP4 (imageio-ffmpeg's bundled ffmpeg).

Frames are ``(H, W, 3)`` uint8 arrays, as ``env.render()`` returns them with
``render_mode="rgb_array"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import numpy as np

from model.errors import ConfigError

FPS = 8
"""Frames per second of written animations (one frame per env step)."""


def _stack(frames: Sequence[np.ndarray]) -> np.ndarray:
    if len(frames) == 0:
        raise ConfigError("no frames to write", field="frames")
    stack = np.asarray(np.stack([np.asarray(f) for f in frames]))
    if stack.ndim != 4 or stack.shape[-1] != 3 or stack.dtype != np.uint8:
        raise ConfigError(f"frames must be (H, W, 3) uint8 images, got {stack.shape} {stack.dtype}", field="frames")
    return stack


def write_gif(frames: Sequence[np.ndarray], path: str | Path, fps: int = FPS) -> Path:
    """An animated GIF that loops forever; the last frame is held for a second."""
    stack = _stack(frames)
    path = Path(path)
    durations = [1000 // fps] * len(stack)
    durations[-1] = 1000
    iio.imwrite(path, stack, extension=".gif", duration=durations, loop=0)
    return path


def write_mp4(frames: Sequence[np.ndarray], path: str | Path, fps: int = FPS) -> Path:
    """An H.264 MP4 (frame sizes must be multiples of 8 pixels; the defaults are)."""
    stack = _stack(frames)
    path = Path(path)
    with imageio_v2.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",  # type: ignore[call-overload]
                               macro_block_size=8, pixelformat="yuv420p") as writer:
        for frame in stack:
            writer.append_data(frame)  # type: ignore[attr-defined]
    return path


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    """One frame as PNG."""
    path = Path(path)
    iio.imwrite(path, _stack([frame])[0], extension=".png")
    return path


def scripted_snapshot(task: str, layout: int, start: tuple[int, int, int], steps: int | None = None) -> np.ndarray:
    """The frame after ``steps`` steps of the scripted policy from ``start`` (``None``: until success)."""
    from simulator.scripted import ScriptedPolicy
    from simulator.tasks import get_task

    info = get_task(task)
    policy = ScriptedPolicy(task, layout)
    env = info.make(layout, render_mode="rgb_array")
    try:
        obs, _ = env.reset(options={"start": start})
        taken = 0
        while steps is None or taken < steps:
            obs, _, terminated, truncated, _ = env.step(policy.act({info.attribute: obs}))
            taken += 1
            if terminated or truncated:
                break
        return np.asarray(env.render())
    finally:
        env.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Render the README pictures: ``python -m simulator.render [folder]`` (default ``docs/img``)."""
    folder = Path(argv[0] if argv else "docs/img")
    folder.mkdir(parents=True, exist_ok=True)
    # Painting, layout 0: the whole scripted episode (bucket green, brush blue, paint on the canvas).
    write_png(scripted_snapshot("painting", 0, (0, 0, 2)), folder / "painting.png")
    # Tire, layout 0: three nuts loosened (green), the drill on its way to the fourth.
    write_png(scripted_snapshot("tire", 0, (1, 0, 4), steps=8), folder / "tire.png")
    print(f"wrote {folder / 'painting.png'} and {folder / 'tire.png'}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
