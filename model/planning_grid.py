"""The discrete cells an exploration dataset reveals, for tabular planning.

The tasks move a tool between the cells of a grid. Gridded data shows the cells
exactly; simulated or real data shows them with noise. Each attribute's grid is
learned from the data, one axis at a time:

* pitch: the typical length of a move along the axis -- the median of the
  step displacements ``|o_{t+1} - o_t|`` that are larger than a quarter of their
  99th percentile (smaller ones are jitter). An axis that never moves has pitch 0
  and a single cell.
* origin: the phase of the values on that pitch (circular mean of
  ``2 pi x / pitch``), so that cell centres ``origin + k * pitch`` sit in the
  middle of the observed clusters.

``StateGrid.cells`` keeps the distinct cells actually observed (joint over all
attributes); planners map an observation to the nearest of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from model.data import Dataset
from model.errors import ModelError

_JITTER_FRACTION = 0.25
"""Displacements below this fraction of the 99th percentile count as jitter, not moves."""


@dataclass(frozen=True)
class AttributeGrid:
    """A regular grid on one attribute: cell centres ``origin + index * pitch``."""

    origin: tuple[float, ...]
    """Coordinates of cell index 0 (per axis)."""
    pitch: tuple[float, ...]
    """Cell size per axis; 0 for an axis that never moves (one cell at ``origin``)."""

    @property
    def dim(self) -> int:
        return len(self.origin)

    def index(self, values: np.ndarray) -> np.ndarray:
        """``(..., dim)`` coordinates -> ``(..., dim)`` int64 cell indices."""
        values = np.asarray(values, dtype=np.float64)
        pitch = np.asarray(self.pitch)
        safe = np.where(pitch > 0, pitch, 1.0)
        idx = np.rint((values - np.asarray(self.origin)) / safe)
        return np.where(pitch > 0, idx, 0).astype(np.int64)

    def centre(self, index: np.ndarray) -> np.ndarray:
        """``(..., dim)`` cell indices -> cell-centre coordinates."""
        return np.asarray(self.origin) + np.asarray(index, dtype=np.float64) * np.asarray(self.pitch)

    def to_json(self) -> dict[str, Any]:
        return {"origin": list(self.origin), "pitch": list(self.pitch)}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> AttributeGrid:
        return cls(tuple(float(x) for x in doc["origin"]), tuple(float(x) for x in doc["pitch"]))


def learn_axis_grid(values: np.ndarray, displacements: np.ndarray) -> tuple[float, float]:
    """``(origin, pitch)`` of one axis from its values and its step displacements."""
    d = np.abs(np.asarray(displacements, dtype=np.float64))
    values = np.asarray(values, dtype=np.float64)
    if d.size == 0 or np.quantile(d, 0.99) <= 1e-9 * max(1.0, float(np.abs(values).max(initial=0.0))):
        return float(values.mean()) if values.size else 0.0, 0.0
    moves = d[d > _JITTER_FRACTION * np.quantile(d, 0.99)]
    pitch = float(np.median(moves))
    phase = np.angle(np.exp(2j * np.pi * values / pitch).mean())
    return float(phase / (2 * np.pi) * pitch), pitch


def learn_attribute_grid(dataset: Dataset, name: str) -> AttributeGrid:
    obs = dataset.observations[name]
    rows = dataset.current_obs_rows()
    displacement = obs[rows + 1] - obs[rows]
    axes = [learn_axis_grid(obs[:, j], displacement[:, j]) for j in range(obs.shape[1])]
    return AttributeGrid(tuple(a[0] for a in axes), tuple(a[1] for a in axes))


@dataclass(frozen=True)
class StateGrid:
    """Per-attribute grids and the distinct joint cells seen in a dataset."""

    attributes: dict[str, AttributeGrid]
    """Grid of every attribute, in dataset order."""
    cells: np.ndarray
    """``(n_cells, sum of dims)`` int64: every distinct joint cell observed (attributes in order)."""

    @classmethod
    def from_dataset(cls, dataset: Dataset) -> StateGrid:
        grids = {name: learn_attribute_grid(dataset, name) for name in dataset.attribute_names}
        joint = np.concatenate([grids[n].index(dataset.observations[n]) for n in grids], axis=1)
        return cls(grids, np.unique(joint, axis=0))

    def columns(self, names: Sequence[str]) -> np.ndarray:
        """Columns of ``cells`` that hold the given attributes."""
        starts, offset = {}, 0
        for n, g in self.attributes.items():
            starts[n] = (offset, offset + g.dim)
            offset += g.dim
        unknown = [n for n in names if n not in starts]
        if unknown:
            raise ModelError(f"the state grid has no attribute {unknown[0]!r}")
        return np.concatenate([np.arange(*starts[n]) for n in names]).astype(np.int64)

    def project(self, names: Sequence[str]) -> np.ndarray:
        """Distinct observed cells restricted to ``names``: ``(n, sum of their dims)`` int64."""
        return np.unique(self.cells[:, self.columns(names)], axis=0)

    def to_json(self) -> dict[str, Any]:
        return {
            "attributes": {n: g.to_json() for n, g in self.attributes.items()},
            "cells": self.cells.tolist(),
        }

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> StateGrid:
        grids = {str(n): AttributeGrid.from_json(g) for n, g in doc["attributes"].items()}
        width = sum(g.dim for g in grids.values())
        cells = np.asarray(doc["cells"], dtype=np.int64).reshape(-1, width)
        return cls(grids, cells)


class CellLookup:
    """Maps coordinates to the nearest of a fixed set of known cells."""

    def __init__(self, grids: Sequence[AttributeGrid], cells: np.ndarray) -> None:
        self.grids = list(grids)
        self.cells = np.asarray(cells, dtype=np.int64)
        self._row = {tuple(c): i for i, c in enumerate(self.cells.tolist())}
        self._centres = np.concatenate(
            [g.centre(self.cells[:, s:e]) for g, (s, e) in zip(self.grids, self._spans(), strict=True)], axis=1
        )

    def _spans(self) -> list[tuple[int, int]]:
        spans, offset = [], 0
        for g in self.grids:
            spans.append((offset, offset + g.dim))
            offset += g.dim
        return spans

    @property
    def centres(self) -> np.ndarray:
        """``(n_cells, width)`` cell-centre coordinates."""
        return self._centres

    def __len__(self) -> int:
        return int(self.cells.shape[0])

    def lookup(self, values: Sequence[np.ndarray]) -> np.ndarray:
        """Per attribute ``(N, dim)`` coordinates -> ``(N,)`` rows of the nearest known cell."""
        idx = np.concatenate([g.index(v) for g, v in zip(self.grids, values, strict=True)], axis=1)
        coords = np.concatenate([np.asarray(v, dtype=np.float64) for v in values], axis=1)
        out = np.empty(idx.shape[0], dtype=np.int64)
        missing = []
        for i, key in enumerate(map(tuple, idx.tolist())):
            row = self._row.get(key)
            if row is None:
                missing.append(i)
            else:
                out[i] = row
        if missing:
            m = np.asarray(missing)
            for start in range(0, m.size, 4096):
                chunk = m[start:start + 4096]
                dist2 = ((coords[chunk, None, :] - self._centres[None]) ** 2).sum(axis=2)
                out[chunk] = np.argmin(dist2, axis=1)
        return out
