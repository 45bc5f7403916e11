"""Memory units: binary latches on "attribute O^i entered Ball(c, r)".

Paper, section "Creating memory units"::

    P(M_0 = 0) = 1
    M_{t+1} = 1  iff  M_t = 1  or  ||o^i_t - c||_2 <= r

So ``M_t`` says whether the event happened at some step *before* ``t``; the
reward ``r_t`` (for ``a_t`` at ``o_t``) is explained by ``o_t``, ``a_t`` and ``M_t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class MemoryUnit:
    """A latch that turns on once ``attribute`` has been inside ``Ball(center, radius)``."""

    id: str
    """Variable id in the causal graph (``M0``, ``M1``, ...)."""
    attribute: str
    """The attribute whose visits it watches."""
    center: tuple[float, ...]
    """Ball centre, in the attribute's own coordinates."""
    radius: float
    """Ball radius (Euclidean, inclusive)."""
    target: str
    """Id of the variable it was created to explain."""
    information_gain: float = 0.0
    """Drop in H(target | parents) when the unit was added, in nats (whole dataset)."""

    def inside(self, values: np.ndarray) -> np.ndarray:
        """``(..., dim) -> (...)`` bool: which rows lie inside the ball."""
        diff = np.asarray(values, dtype=np.float64) - np.asarray(self.center, dtype=np.float64)
        return np.sqrt((diff * diff).sum(axis=-1)) <= self.radius

    def step(self, state: bool | np.ndarray, observation: np.ndarray) -> bool | np.ndarray:
        """One latch update: ``M_{t+1} = M_t or o_t in ball``."""
        return np.logical_or(state, self.inside(observation))

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "attribute": self.attribute,
            "center": [float(x) for x in self.center],
            "radius": float(self.radius),
            "target": self.target,
            "information_gain": float(self.information_gain),
        }

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> MemoryUnit:
        return cls(
            id=str(doc["id"]),
            attribute=str(doc["attribute"]),
            center=tuple(float(x) for x in doc["center"]),
            radius=float(doc["radius"]),
            target=str(doc["target"]),
            information_gain=float(doc.get("information_gain", 0.0)),
        )


def latch_trace(inside: np.ndarray, obs_offsets: np.ndarray) -> np.ndarray:
    """Memory values for every flat observation row.

    ``inside``: ``(N_obs,)`` bool, the event at each observation row.
    ``obs_offsets``: ``(L + 1,)`` episode starts in the flat observation arrays.
    Returns ``(N_obs,)`` int8 with ``M_0 = 0`` and ``M_{t+1} = M_t | inside_t`` per episode.
    """
    inside = np.asarray(inside, dtype=bool)
    # Exclusive cumulative OR within each episode: count events up to t-1.
    counts = np.cumsum(inside, dtype=np.int64)
    before = np.concatenate([[0], counts[:-1]])
    starts = obs_offsets[:-1]
    lengths = np.diff(obs_offsets)
    base = np.repeat(before[starts], lengths)
    return (before - base > 0).astype(np.int8)


def memory_values(units: list[MemoryUnit], observations: dict[str, np.ndarray], obs_offsets: np.ndarray) -> np.ndarray:
    """``(N_obs, len(units))`` int8 latch values for flat observation rows."""
    out = np.zeros((int(obs_offsets[-1]), len(units)), dtype=np.int8)
    for k, unit in enumerate(units):
        out[:, k] = latch_trace(unit.inside(observations[unit.attribute]), obs_offsets)
    return out
