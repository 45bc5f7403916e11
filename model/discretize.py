"""Discretisation of continuous values into cells, for the counts estimator.

Default bins are derived from the data, per dimension:

* at most ``max_exact`` distinct values: one cell per value (gridded data gives exact counts);
* otherwise, if a fine histogram shows empty gaps (gridded data plus noise), one
  cell per cluster between gaps;
* otherwise ``fallback_bins`` equal-width bins over the observed range.

A user-chosen ``bins`` gives ``bins`` equal-width bins per dimension instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.errors import ConfigError


@dataclass(frozen=True)
class Discretizer:
    """Per-dimension cut points; ``codes`` maps rows to one integer cell id."""

    edges: tuple[np.ndarray, ...]
    """Interior cut points per dimension (sorted)."""
    spacing: float
    """Typical distance between neighbouring cell centres (median over dimensions)."""

    @property
    def cells_per_dim(self) -> tuple[int, ...]:
        return tuple(len(e) + 1 for e in self.edges)

    def codes(self, values: np.ndarray) -> np.ndarray:
        """``(N, dim)`` floats -> ``(N,)`` int64 cell ids."""
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        code = np.zeros(values.shape[0], dtype=np.int64)
        for d, cuts in enumerate(self.edges):
            code = code * (len(cuts) + 1) + np.searchsorted(cuts, values[:, d], side="right")
        return code

    @classmethod
    def fit(
        cls, values: np.ndarray, bins: int | None = None, *, max_exact: int = 64, fallback_bins: int = 10
    ) -> Discretizer:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        if bins is not None and bins < 1:
            raise ConfigError("must be >= 1", field="bins")
        edges: list[np.ndarray] = []
        spacings: list[float] = []
        for d in range(values.shape[1]):
            column = values[:, d]
            cuts = _equal_width(column, bins) if bins is not None else _auto_cuts(column, max_exact, fallback_bins)
            edges.append(cuts)
            lo, hi = float(column.min()), float(column.max())
            spacings.append((hi - lo) / max(len(cuts), 1) if hi > lo else 1.0)
        return cls(tuple(edges), float(np.median(spacings)))


def _equal_width(column: np.ndarray, bins: int) -> np.ndarray:
    lo, hi = float(column.min()), float(column.max())
    if hi <= lo or bins == 1:
        return np.zeros(0)
    return np.linspace(lo, hi, bins + 1)[1:-1]


def _auto_cuts(column: np.ndarray, max_exact: int, fallback_bins: int) -> np.ndarray:
    unique = np.unique(column)
    if unique.size <= max_exact:
        return (unique[1:] + unique[:-1]) / 2.0
    lo, hi = float(unique[0]), float(unique[-1])
    hist, bin_edges = np.histogram(column, bins=200, range=(lo, hi))
    empty = hist <= 0.0005 * column.size
    cuts = []
    run_start = None
    for i, is_empty in enumerate(empty):
        if is_empty and run_start is None:
            run_start = i
        elif not is_empty and run_start is not None:
            if run_start > 0:  # a gap strictly inside the range
                cuts.append((bin_edges[run_start] + bin_edges[i]) / 2.0)
            run_start = None
    if 1 <= len(cuts) <= max_exact:
        return np.array(cuts)
    return _equal_width(column, fallback_bins)
