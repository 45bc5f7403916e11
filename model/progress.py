"""Progress reporting: long computations call ``progress(stage, fraction, message)``."""

from __future__ import annotations

from typing import Protocol


class ProgressCallback(Protocol):
    def __call__(self, stage: str, fraction: float, message: str) -> None:
        """``fraction`` in [0, 1] of the whole computation; ``stage`` a short name."""


def silent(stage: str, fraction: float, message: str) -> None:
    """The default callback: reports nothing."""
