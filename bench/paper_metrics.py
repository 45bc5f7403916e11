"""The paper benchmark's bookkeeping: metrics, the per-cell result store, aggregation (no models, no simulator).

A *cell* is one ``(method, task, layout, size, seed)``; its result is one JSON file, written
atomically, so an interrupted run resumes by skipping the files that exist.

* :func:`reward_table` -- recall / precision of the most probable reward value per step
  (``model.metrics.recall_precision``), every value of ``values`` reported.
* :func:`success_summary` -- the success rate of test episodes.
* :func:`macro_f1`, :func:`average_precision` -- scores that choose a baseline's reward weighting.
* :func:`curves` -- success vs training steps: per ``(task, method variant, size)`` the mean
  over layouts within a seed, then mean and standard deviation over seeds.
* :func:`first_reaching` -- the smallest data size whose mean success reaches a threshold.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.metrics import recall_precision


# -- metrics ---------------------------------------------------------------------------------------
def predicted_values(probs: np.ndarray, support: Sequence[float]) -> np.ndarray:
    """The most probable value per row of ``probs (N, K)`` over ``support (K,)`` (first one on ties)."""
    p = np.asarray(probs, dtype=np.float64)
    s = np.asarray(support, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != s.size:
        raise ValueError(f"probs must be (N, {s.size}), got {p.shape}")
    return s[np.argmax(p, axis=1)]


def reward_table(true: np.ndarray, predicted: np.ndarray, values: Sequence[float] = (0.0, 1.0)) -> dict[str, Any]:
    """``{repr(value): {recall, precision, n_true, n_predicted, n_correct}}`` for every value in ``values``."""
    return {repr(float(v)): m.to_json() for v, m in recall_precision(true, predicted, values).items()}


def success_summary(successes: Sequence[bool], lengths: Sequence[int]) -> dict[str, Any]:
    """Success rate, count and mean length of test episodes."""
    if len(successes) != len(lengths):
        raise ValueError(f"{len(successes)} outcomes but {len(lengths)} lengths")
    n = len(successes)
    wins = int(sum(bool(s) for s in successes))
    return {"episodes": n, "successes": wins, "rate": wins / n if n else None,
            "mean_length": float(np.mean(lengths)) if n else None}


def macro_f1(table: Mapping[str, Mapping[str, Any]]) -> float:
    """Mean over values of ``2 P R / (P + R)`` (0 where undefined): a reward-prediction score that counts
    the rare value as much as the common one (used to choose a baseline's reward weighting)."""
    scores = []
    for row in table.values():
        p, r = row["precision"], row["recall"]
        scores.append(0.0 if not p or not r else 2 * p * r / (p + r))
    return float(np.mean(scores)) if scores else 0.0


SELECTIONS = ("average_precision", "macro_f1", "planning")
"""What may choose a baseline's reward weighting (``bench.paper_runs.Setup.selection``)."""


def average_precision(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the precision-recall curve of ranking steps by ``scores (N,)`` for ``positive (N,)``
    (bool): the sum over score thresholds of precision times the rise in recall, steps with equal
    scores entering together (scikit-learn's ``average_precision_score``). ``None`` with no positive.

    A threshold-free score of a reward model for a planner that ranks plans by expected reward:
    it asks whether the rewarded steps get the highest probabilities, not whether they pass 1/2."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(positive, dtype=bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"{s.size} scores but {y.size} labels")
    n_positive = int(y.sum())
    if n_positive == 0:
        return None
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last_of_tie = np.r_[np.flatnonzero(np.diff(s)), s.size - 1]  # one threshold per distinct score
    hits = np.cumsum(y)[last_of_tie]
    precision = hits / (last_of_tie + 1)
    recall = hits / n_positive
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


# -- the store -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CellKey:
    """One benchmark cell."""

    method: str
    task: str
    layout: int
    size: int
    """Random-exploration episodes in the training data (the model-free methods: the same number of steps)."""
    seed: int

    @property
    def filename(self) -> str:
        return f"{self.method}__{self.task}__l{self.layout}__n{self.size}__s{self.seed}.json"

    def to_json(self) -> dict[str, Any]:
        return {"method": self.method, "task": self.task, "layout": self.layout, "size": self.size,
                "seed": self.seed}


class CellStore:
    """One JSON file per finished cell under ``root / cells``."""

    def __init__(self, root: str | Path) -> None:
        self.dir = Path(root) / "cells"
        self.dir.mkdir(parents=True, exist_ok=True)

    def path(self, key: CellKey) -> Path:
        return self.dir / key.filename

    def done(self, key: CellKey) -> bool:
        return self.path(key).exists()

    def missing(self, keys: Iterable[CellKey]) -> list[CellKey]:
        return [k for k in keys if not self.done(k)]

    def write(self, key: CellKey, result: Mapping[str, Any]) -> Path:
        """Write ``result`` (with the key's fields) atomically: a crash leaves either no file or a whole one."""
        path = self.path(key)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({**key.to_json(), **result}, indent=1, default=_json_default))
        tmp.replace(path)
        return path

    def read(self, key: CellKey) -> dict[str, Any]:
        return dict(json.loads(self.path(key).read_text()))

    def load(self, keys: Iterable[CellKey] | None = None) -> list[dict[str, Any]]:
        """The finished cells among ``keys`` (every file when ``None``)."""
        if keys is None:
            return [json.loads(p.read_text()) for p in sorted(self.dir.glob("*.json"))]
        return [self.read(k) for k in keys if self.done(k)]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# -- aggregation -----------------------------------------------------------------------------------
def cell_cpu(cell: Mapping[str, Any]) -> str:
    """The CPU a cell ran on: its name, with family, model and stepping where the cell records them (a name
    alone can cover several generations; a cell with them and one without do not count as one CPU)."""
    name = cell.get("cpu", "unrecorded")
    return f"{name} ({cell['cpu_id']})" if cell.get("cpu_id") else name


def success_rates(cell: Mapping[str, Any]) -> list[tuple[str, float]]:
    """``(variant, rate)`` of every planner a cell has a success rate for (``method`` or ``method+planner``)."""
    return [(cell["method"] if variant == "default" else f"{cell['method']}+{variant}", float(summary["rate"]))
            for variant, summary in (cell.get("success") or {}).items()
            if summary is not None and summary.get("rate") is not None]


def curves(cells: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{task: {variant: [point per size]}}``; a variant is ``method`` or ``method+planner`` (see cells' success).

    Each point: ``size``, ``steps`` (mean training steps), ``mean`` and ``std`` of the success rate over
    seeds (each seed's value is the mean over its layouts), ``seeds`` and ``layouts`` counted.
    """
    # (task, variant, size) -> seed -> [(layout rate, steps)]
    acc: dict[tuple[str, str, int], dict[int, list[tuple[float, float]]]] = defaultdict(lambda: defaultdict(list))
    for cell in cells:
        for name, rate in success_rates(cell):
            acc[(cell["task"], name, int(cell["size"]))][int(cell["seed"])].append((rate, float(cell["steps"])))
    out: dict[str, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for (task, name, size), by_seed in sorted(acc.items()):
        per_seed = [float(np.mean([r for r, _ in v])) for _, v in sorted(by_seed.items())]
        steps = [s for v in by_seed.values() for _, s in v]
        out[task][name].append({
            "size": size,
            "steps": float(np.mean(steps)),
            "mean": float(np.mean(per_seed)),
            "std": float(np.std(per_seed)) if len(per_seed) > 1 else 0.0,
            "seeds": len(per_seed),
            "layouts": min(len(v) for v in by_seed.values()),
        })
    return {t: {m: sorted(p, key=lambda x: x["size"]) for m, p in v.items()} for t, v in out.items()}


def first_reaching(points: Sequence[Mapping[str, Any]], threshold: float = 0.95) -> float | None:
    """Training steps of the smallest size whose mean success is at least ``threshold`` (``None``: never)."""
    for point in sorted(points, key=lambda p: p["size"]):
        if point["mean"] >= threshold - 1e-12:
            return float(point["steps"])
    return None


def mean_table(cells: Iterable[Mapping[str, Any]], values: Sequence[str] = ("0.0", "1.0")
               ) -> dict[str, dict[str, dict[int, dict[str, Any]]]]:
    """``{task: {method: {size: {value: {recall, precision, cells}}}}}``: recall / precision from the confusion
    counts pooled over layouts and seeds (a ratio of sums, so rare rewards are not averaged away)."""
    pooled: dict[tuple[str, str, int, str], list[int]] = defaultdict(lambda: [0, 0, 0, 0])
    for cell in cells:
        table = cell.get("reward")
        if not table:
            continue
        for v in values:
            row = table.get(v)
            if row is None:
                continue
            acc = pooled[(cell["task"], cell["method"], int(cell["size"]), v)]
            acc[0] += int(row["n_true"])
            acc[1] += int(row["n_predicted"])
            acc[2] += int(row["n_correct"])
            acc[3] += 1
    out: dict[str, dict[str, dict[int, dict[str, Any]]]] = defaultdict(lambda: defaultdict(dict))
    for (task, method, size, v), (n_true, n_pred, n_correct, n_cells) in sorted(pooled.items()):
        out[task][method].setdefault(size, {})[v] = {
            "recall": n_correct / n_true if n_true else None,
            "precision": n_correct / n_pred if n_pred else None,
            "n_true": n_true, "n_predicted": n_pred, "n_correct": n_correct, "cells": n_cells,
        }
    return {t: dict(m) for t, m in out.items()}


def fmt_ratio(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"
