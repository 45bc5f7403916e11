"""Prediction metrics shared by the DBN, the baselines and the benchmarks.

The paper's Table I reports, for each reward value ``v``, recall / precision of the
predicted reward, where a prediction is the most probable value::

    recall(v)    = #{t : pred_t = v and true_t = v} / #{t : true_t = v}
    precision(v) = #{t : pred_t = v and true_t = v} / #{t : pred_t = v}

A ratio with an empty denominator is undefined and reported as ``None``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RecallPrecision:
    """Recall and precision of one value of a discrete prediction."""

    value: float
    """The reward (or class) value these counts are about."""
    recall: float | None
    """``n_correct / n_true``; ``None`` when the value never occurs."""
    precision: float | None
    """``n_correct / n_predicted``; ``None`` when the value is never predicted."""
    n_true: int
    """Steps whose true value is ``value``."""
    n_predicted: int
    """Steps whose predicted value is ``value``."""
    n_correct: int
    """Steps where both are ``value``."""

    def to_json(self) -> dict[str, Any]:
        return {
            "value": self.value,
            "recall": self.recall,
            "precision": self.precision,
            "n_true": self.n_true,
            "n_predicted": self.n_predicted,
            "n_correct": self.n_correct,
        }


def recall_precision(
    true: np.ndarray | Sequence[float],
    predicted: np.ndarray | Sequence[float],
    values: Sequence[float] | None = None,
) -> dict[float, RecallPrecision]:
    """Per-value recall / precision of ``predicted`` against ``true`` (equal-length 1-D arrays).

    ``values`` fixes which values are reported (default: every value in either array),
    so a value that the model never predicts still gets a row.
    """
    t = np.asarray(true, dtype=np.float64).reshape(-1)
    p = np.asarray(predicted, dtype=np.float64).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"true and predicted must have the same length, got {t.shape[0]} and {p.shape[0]}")
    keys = sorted(set(np.unique(np.concatenate([t, p])).tolist())) if values is None else [float(v) for v in values]
    out: dict[float, RecallPrecision] = {}
    for v in keys:
        is_true, is_pred = t == v, p == v
        n_true, n_pred = int(is_true.sum()), int(is_pred.sum())
        n_correct = int((is_true & is_pred).sum())
        out[v] = RecallPrecision(
            value=v,
            recall=n_correct / n_true if n_true else None,
            precision=n_correct / n_pred if n_pred else None,
            n_true=n_true,
            n_predicted=n_pred,
            n_correct=n_correct,
        )
    return out
