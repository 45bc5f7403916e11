"""World-model baselines of the paper's evaluation, in torch, on the same observations and data as the DBN.

* ``lstm`` -- Oh et al. (2015) action-conditional predictor, LSTM core (:mod:`model.baselines.recurrent`)
* ``gru`` -- the same with a GRU core (:mod:`model.baselines.recurrent`)
* ``chiappa`` -- Chiappa et al. (2017) recurrent simulator, prediction-dependent training
  (:mod:`model.baselines.recurrent`)
* ``transformer`` -- a causal Transformer over the history (:mod:`model.baselines.transformer`)
* ``stacked_history`` -- "Stacking History": the DBN-style MLP on a long window of past steps
  (:mod:`model.baselines.mlp`)
* ``markov_mlp`` -- the same MLP on ``(o_t, a_t)`` only, no memory (:mod:`model.baselines.mlp`)

Each is trained by ``train(dataset, config, seed)`` (early stopping on held-out
episodes, :mod:`model.baselines.common`), predicts the next observation and the reward
distribution, and is a :class:`model.planning.WorldModel` for the CEM planner.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from model.baselines.common import BaselineEvaluation, SequenceWorldModel, TrainConfig, TrainReport
from model.baselines.mlp import MLPConfig, StackedConfig, train_markov_mlp, train_stacked_history
from model.baselines.planning import BatchCEM, BatchWorldModel, Guide, GuidedCEMPolicy, fit_horizon
from model.baselines.recurrent import ChiappaConfig, RecurrentConfig, train_chiappa, train_gru, train_lstm
from model.baselines.transformer import TransformerConfig, train_transformer
from model.data import Dataset
from model.errors import ConfigError
from model.progress import ProgressCallback, silent


@dataclass(frozen=True)
class Baseline:
    """A baseline's name, its config class and its training function."""

    name: str
    config_class: type[TrainConfig]
    train: Callable[..., SequenceWorldModel]
    summary: str


BASELINES: dict[str, Baseline] = {
    b.name: b
    for b in (
        Baseline("lstm", RecurrentConfig, train_lstm, "Oh et al. (2015) action-conditional predictor, LSTM core"),
        Baseline("gru", RecurrentConfig, train_gru, "Oh et al. (2015) action-conditional predictor, GRU core"),
        Baseline("chiappa", ChiappaConfig, train_chiappa,
                 "Chiappa et al. (2017) recurrent simulator, prediction-dependent training"),
        Baseline("transformer", TransformerConfig, train_transformer, "causal Transformer over the history"),
        Baseline("stacked_history", StackedConfig, train_stacked_history,
                 "'Stacking History': DBN-style MLP on a long window of past steps"),
        Baseline("markov_mlp", MLPConfig, train_markov_mlp, "DBN-style MLP on (o_t, a_t), no memory"),
    )
}
"""The baselines by name."""


def make_config(name: str, **overrides: Any) -> TrainConfig:
    """The default config of baseline ``name`` with ``overrides`` (fields it lacks are an error)."""
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r} (known: {', '.join(BASELINES)})", field="baseline")
    config = BASELINES[name].config_class()
    try:
        return replace(config, **overrides)
    except TypeError as exc:
        raise ConfigError(str(exc), field="baseline") from None


def train_baseline(name: str, dataset: Dataset, config: TrainConfig | None = None, seed: int = 0,
                   progress: ProgressCallback = silent) -> SequenceWorldModel:
    """Train baseline ``name`` (its default config unless ``config`` is given)."""
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r} (known: {', '.join(BASELINES)})", field="baseline")
    baseline = BASELINES[name]
    config = config or baseline.config_class()
    if not isinstance(config, baseline.config_class):
        raise ConfigError(f"{name} needs a {baseline.config_class.__name__}, got {type(config).__name__}",
                          field="config")
    return baseline.train(dataset, config, seed, progress)


__all__ = [
    "BASELINES",
    "Baseline",
    "BaselineEvaluation",
    "BatchCEM",
    "BatchWorldModel",
    "ChiappaConfig",
    "Guide",
    "GuidedCEMPolicy",
    "MLPConfig",
    "RecurrentConfig",
    "SequenceWorldModel",
    "StackedConfig",
    "TrainConfig",
    "TrainReport",
    "TransformerConfig",
    "fit_horizon",
    "make_config",
    "train_baseline",
]
