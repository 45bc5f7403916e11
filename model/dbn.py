"""The learned transition and reward model: a dynamic Bayesian network with memory units.

Paper, "Background and Notations": the transition function is a DBN,
``T(S_{t+1} | S_t, A_t) = prod_i P(O^i_{t+1} | pa(O^i_{t+1})) prod_k P(M^k_{t+1} | pa(M^k_{t+1}))``,
with the reward treated as one more observed variable. One time slice, for a
graph with attribute ``o``, action ``a``, reward ``r`` and memory unit ``M``
(``M`` watches ``o``)::

          time t                                   time t+1
     +-----------+        mean, scale = f_o(pa)   +-------------+
     |   o_t     |---------------+--------------->|  o_{t+1}    |  Normal(o_t + delta, sigma)
     +-----------+               |                +-------------+
        |    |                   |
        |    |   +-----------+   |     logits = f_r(pa)   +-------+
        |    +-->|   a_t     |---+----------------------->|  r_t  |  Categorical(support) | Normal
        |        +-----------+   |                   +--->+-------+
        |        +-----------+   |                   |
        |        |   M_t     |---+-------------------+
        |        +-----------+
        |              |  latch (deterministic):  M_{t+1} = M_t OR ||o_t - c|| <= radius
        |              v
        +-------> +-------------+
                  |  M_{t+1}    |          M_0 = 0
                  +-------------+

Each observed variable ``X`` has a factor whose parameters a small MLP ``f_X``
computes from the values of ``pa(X)`` read at time ``t`` (attributes
standardised, the action one-hot, memory units as 0/1 inputs -- "the values of
the variables in the graph are also provided to the neural network as
additional inputs"). ``pa(X)`` comes from ``graph.variables[X].parents``.
Attributes predict the standardised displacement ``o_{t+1} - o_t`` when ``X``
is its own parent (else ``o_{t+1}`` itself); the reward is categorical over the
values seen in the data, or Normal when there are more than
``FitConfig.max_reward_values`` of them. Memory units are latches of their own
(``model.memory`` semantics, exactly; sites ``M0_t`` are ``Delta`` factors).

Two Pyro programs express the same joint:

* :meth:`_DBNNet.forward` -- the factors on a flat minibatch of steps, for fitting.
  Memory is deterministic given the observations, so its values are computed once
  (``model.memory.memory_values``) and the remaining factors have no latent
  variables: maximum likelihood by SVI with an empty guide (``Trace_ELBO`` is then
  ``-log p(data)``).
* :meth:`DBNModel.sequence_model` -- the DBN unrolled with ``pyro.markov`` over
  time from an initial observation and an action sequence, sampled by
  ``pyro.infer.Predictive`` in :meth:`DBNModel.imagine`. A test conditions it on
  an episode and checks that its log joint equals the flat model's.

Pyro state. Nothing here touches Pyro's global parameter store: the networks are
plain ``torch.nn.Module`` s owned by the model object (no ``pyro.param`` /
``pyro.module``), fitted with ``Trace_ELBO()(model, guide)`` -- Pyro's
``ELBOModule``, whose parameters a ``torch.optim.Adam`` of our own updates.
Two fits never share parameters. Pyro's effect-handler stack and torch's global
RNG are still process-wide, so fits and ``imagine`` calls should not run
concurrently in threads of one process (run jobs in processes); ``predict``,
``evaluate`` and the planning protocol use no Pyro handlers and no RNG.
Seeds: initialisation runs under ``torch.random.fork_rng`` seeded with
``FitConfig.seed``; split and minibatch order use ``numpy.random.default_rng``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.infer import Predictive, Trace_ELBO
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from model.data import ActionSpace, AttributeSpec, Dataset, Episode
from model.errors import ConfigError, DatasetError, GraphError, ModelError, check_options
from model.graph import CausalGraph
from model.memory import MemoryUnit, latch_trace, memory_values
from model.metrics import RecallPrecision, recall_precision
from model.planning import StepPrediction, WorldModel
from model.planning_grid import StateGrid
from model.progress import ProgressCallback, silent

MODEL_FORMAT = "latchgraph-dbn"
MODEL_VERSION = 1
WEIGHTS_FILE = "weights.safetensors"
GRAPH_FILE = "graph.json"
METADATA_FILE = "metadata.json"


@dataclass(frozen=True)
class FitConfig:
    """Options of :func:`fit_dbn`."""

    seed: int = 0
    """Seeds network initialisation, the train / held-out episode split and the minibatch order."""
    hidden: int = 64
    """Units per hidden layer of every factor network."""
    layers: int = 2
    """Hidden layers per factor network."""
    learning_rate: float = 3e-3
    """Adam step size."""
    weight_decay: float = 0.0
    """Adam L2 penalty."""
    batch_size: int = 1024
    """Steps per minibatch."""
    max_epochs: int = 100
    """Upper bound on passes over the training steps."""
    patience: int = 10
    """Stop when the held-out log-likelihood has not improved for this many epochs."""
    validation_fraction: float = 0.2
    """Fraction of episodes held out for early stopping (at least one when there are two or more)."""
    min_scale: float = 1e-2
    """Floor on every predicted standard deviation, in standardised units."""
    max_reward_values: int = 20
    """A categorical reward factor is used up to this many distinct reward values; Normal above."""
    predict_delta: bool = True
    """Attributes that are their own parent predict ``o_{t+1} - o_t`` rather than ``o_{t+1}``."""
    heteroscedastic: bool = False
    """Networks also predict the Normal scales (per input); by default each Normal factor learns one scale
    per coordinate, which keeps the mean's gradient from being discounted where the fit is still poor."""
    reward_early_stopping: bool = True
    """Early-stop the reward factor on its held-out log-likelihood, as every other factor. ``False``
    trains it for ``max_epochs``: with a handful of rewarded steps, held-out ones reached from
    (state, action) pairs never rewarded in training can cost a net that fits the training ones more
    than one that predicts the base rate everywhere, and the stop keeps the latter (no goal to plan to)."""

    def __post_init__(self) -> None:
        checks = [
            ("hidden", self.hidden >= 1),
            ("layers", self.layers >= 0),
            ("learning_rate", self.learning_rate > 0),
            ("weight_decay", self.weight_decay >= 0),
            ("batch_size", self.batch_size >= 1),
            ("max_epochs", self.max_epochs >= 1),
            ("patience", self.patience >= 1),
            ("validation_fraction", 0 <= self.validation_fraction < 1),
            ("min_scale", self.min_scale > 0),
            ("max_reward_values", self.max_reward_values >= 1),
        ]
        check_options(self, checks)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> FitConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(doc) - known
        if unknown:
            raise ConfigError(f"unknown options {sorted(unknown)}", field="fit")
        return cls(**dict(doc))


# -- layout: everything needed to turn data into tensors and back ---------------------------------
@dataclass
class _Factor:
    """One observed variable's factor ``P(X | pa(X))``."""

    variable: str
    kind: Literal["attribute", "reward_categorical", "reward_normal"]
    parents: list[str]
    out_dim: int
    """Network outputs: the mean (and, heteroscedastic, the raw scale) or the logits."""
    scale_dim: int = 0
    """Shared learned scales (homoscedastic Normal factors); 0 when the network predicts them."""
    delta: bool = False
    target_mean: list[float] = field(default_factory=list)
    target_std: list[float] = field(default_factory=list)

    @property
    def site(self) -> str:
        return self.variable


@dataclass
class _Layout:
    attributes: list[AttributeSpec]
    action_space: ActionSpace
    memory_ids: list[str]
    attr_mean: dict[str, list[float]]
    attr_std: dict[str, list[float]]
    action_mean: list[float]
    action_std: list[float]
    reward_support: list[float]
    """Categorical rewards: the sorted values; empty for a Normal reward."""
    factors: list[_Factor]

    @property
    def n_features(self) -> int:
        return self.blocks()["__end__"][0]

    def blocks(self) -> dict[str, tuple[int, int]]:
        """Feature columns of each parent id (attributes, ``action``, memory ids)."""
        out, offset = {}, 0
        for spec in self.attributes:
            out[spec.name] = (offset, offset + spec.dim)
            offset += spec.dim
        width = self.action_space.n if self.action_space.discrete else self.action_space.dim
        assert width is not None
        out["action"] = (offset, offset + width)
        offset += width
        for uid in self.memory_ids:
            out[uid] = (offset, offset + 1)
            offset += 1
        out["__end__"] = (offset, offset)
        return out

    def columns(self, parents: Sequence[str]) -> list[int]:
        blocks = self.blocks()
        return [c for p in parents for c in range(*blocks[p])]

    def to_json(self) -> dict[str, Any]:
        return {
            "attributes": [a.to_json() for a in self.attributes],
            "action_space": self.action_space.to_json(),
            "memory_ids": self.memory_ids,
            "attr_mean": self.attr_mean,
            "attr_std": self.attr_std,
            "action_mean": self.action_mean,
            "action_std": self.action_std,
            "reward_support": self.reward_support,
            "factors": [asdict(f) for f in self.factors],
        }

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> _Layout:
        return cls(
            attributes=[AttributeSpec(str(a["name"]), int(a["dim"])) for a in doc["attributes"]],
            action_space=ActionSpace.from_json(doc["action_space"]),
            memory_ids=[str(u) for u in doc["memory_ids"]],
            attr_mean={str(k): [float(x) for x in v] for k, v in doc["attr_mean"].items()},
            attr_std={str(k): [float(x) for x in v] for k, v in doc["attr_std"].items()},
            action_mean=[float(x) for x in doc["action_mean"]],
            action_std=[float(x) for x in doc["action_std"]],
            reward_support=[float(x) for x in doc["reward_support"]],
            factors=[_Factor(**f) for f in doc["factors"]],
        )


def _std(x: np.ndarray) -> np.ndarray:
    s = x.std(axis=0)
    return np.where(s > 1e-8, s, 1.0)


def _check_graph(dataset: Dataset, graph: CausalGraph) -> None:
    kinds = {v.id: v.kind for v in graph.variables}
    for spec in dataset.attributes:
        if kinds.get(spec.name) != "attribute":
            raise GraphError(f"the graph has no attribute variable {spec.name!r} of the dataset")
        dim = graph.variable(spec.name).dim
        if dim is not None and dim != spec.dim:
            raise GraphError(f"attribute {spec.name!r} has dim {dim} in the graph but {spec.dim} in the data")
    extra = [v.id for v in graph.attributes if v.id not in dataset.attribute_names]
    if extra:
        raise GraphError(f"graph attribute {extra[0]!r} is not in the dataset")
    if "reward" not in kinds:
        raise GraphError("the graph has no reward variable")
    unit_ids = {u.id for u in graph.memory_units}
    for var in graph.variables:
        if var.kind == "memory" and var.id not in unit_ids:
            raise GraphError(f"memory variable {var.id!r} has no memory unit")
    for unit in graph.memory_units:
        if unit.attribute not in dataset.attribute_names:
            raise GraphError(f"memory unit {unit.id!r} watches {unit.attribute!r}, which is not in the dataset")
        if len(unit.center) != dataset.attribute(unit.attribute).dim:
            raise GraphError(f"memory unit {unit.id!r}: centre has {len(unit.center)} coordinates, "
                             f"attribute {unit.attribute!r} has {dataset.attribute(unit.attribute).dim}")
    for var in graph.variables:
        if var.kind not in ("attribute", "reward"):
            continue
        for parent in var.parents:
            kind = kinds.get(parent)
            if kind not in ("attribute", "action", "memory"):
                raise GraphError(f"{var.id!r} has parent {parent!r} of kind {kind!r}; "
                                 "observed factors take attributes, the action and memory units")
            if kind == "memory" and parent not in unit_ids:
                raise GraphError(f"{var.id!r} has parent {parent!r}, which has no memory unit")


def _build_layout(train: Dataset, everything: Dataset, graph: CausalGraph, config: FitConfig) -> _Layout:
    rows = train.current_obs_rows()
    attr_mean = {n: train.observations[n].mean(axis=0).tolist() for n in train.attribute_names}
    attr_std = {n: _std(train.observations[n]).tolist() for n in train.attribute_names}
    if train.action_space.discrete:
        action_mean: list[float] = []
        action_std: list[float] = []
    else:
        action_mean, action_std = train.actions.mean(axis=0).tolist(), _std(train.actions).tolist()
    factors = []
    for spec in train.attributes:
        parents = list(graph.parents(spec.name))
        delta = config.predict_delta and spec.name in parents
        obs = train.observations[spec.name]
        target = obs[rows + 1] - (obs[rows] if delta else 0.0)
        out, shared = (2 * spec.dim, 0) if config.heteroscedastic else (spec.dim, spec.dim)
        factors.append(_Factor(spec.name, "attribute", parents, out, shared, delta,
                               target.mean(axis=0).tolist(), _std(target).tolist()))
    values = np.unique(everything.rewards)
    reward_parents = list(graph.parents("reward"))
    if values.size <= config.max_reward_values:
        support = values.tolist()
        factors.append(_Factor("reward", "reward_categorical", reward_parents, len(support)))
    else:
        support = []
        out, shared = (2, 0) if config.heteroscedastic else (1, 1)
        factors.append(_Factor("reward", "reward_normal", reward_parents, out, shared, False,
                               [float(train.rewards.mean())], [float(_std(train.rewards[:, None])[0])]))
    return _Layout(list(train.attributes), train.action_space, [u.id for u in graph.memory_units],
                   attr_mean, attr_std, action_mean, action_std, support, factors)


# -- networks and the two Pyro programs -------------------------------------------------------------
class _FactorNet(nn.Module):
    """MLP from the parents' feature columns to a factor's distribution parameters."""

    def __init__(self, columns: list[int], out_dim: int, scale_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        # Shared scales, softplus-parameterised like the per-input ones (softplus(0.5413) = 1).
        self.raw_scale = nn.Parameter(torch.full((scale_dim,), 0.5413))
        self.register_buffer("columns", torch.tensor(columns, dtype=torch.long))
        self.no_inputs = len(columns) == 0
        width = max(len(columns), 1)
        mods: list[nn.Module] = []
        for _ in range(layers):
            mods += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        mods.append(nn.Linear(width, out_dim))
        self.mlp = nn.Sequential(*mods)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if self.no_inputs:
            x = features.new_zeros(features.shape[:-1] + (1,))
        else:
            x = features.index_select(-1, self.columns)  # type: ignore[arg-type]
        return self.mlp(x)  # type: ignore[no-any-return]


class _DBNNet(nn.Module):
    """The factor networks; ``forward`` is the Pyro model of a flat minibatch of steps."""

    def __init__(self, layout: _Layout, config: FitConfig) -> None:
        super().__init__()
        self.layout = layout
        self.min_scale = config.min_scale
        self.nets = nn.ModuleList(
            [_FactorNet(layout.columns(f.parents), f.out_dim, f.scale_dim, config.hidden, config.layers)
             for f in layout.factors]
        )

    def factor_nets(self) -> list[_FactorNet]:
        return [cast(_FactorNet, m) for m in self.nets]

    def standardised(self, features: torch.Tensor) -> dict[str, dist.TorchDistribution]:
        """Each factor's distribution over its standardised target, batch shape ``features.shape[:-1]``."""
        out: dict[str, dist.TorchDistribution] = {}
        for factor, net in zip(self.layout.factors, self.factor_nets(), strict=True):
            raw = net(features)
            if factor.kind == "reward_categorical":
                out[factor.site] = dist.Categorical(logits=raw)
                continue
            if factor.scale_dim:
                loc, raw_scale = raw, net.raw_scale.expand(raw.shape)
            else:
                half = factor.out_dim // 2
                loc, raw_scale = raw[..., :half], raw[..., half:]
            scale = nn.functional.softplus(raw_scale) + self.min_scale
            if factor.kind == "attribute":
                out[factor.site] = dist.Normal(loc, scale).to_event(1)
            else:
                out[factor.site] = dist.Normal(loc[..., 0], scale[..., 0])
        return out

    def forward(self, features: torch.Tensor, targets: dict[str, torch.Tensor]) -> None:
        n = features.shape[0]
        # Per-step mean log-likelihood: the optimum is the maximum-likelihood fit, losses read per step.
        with pyro.plate("steps", n, dim=-1), poutine.scale(scale=1.0 / n):
            for site, d in self.standardised(features).items():
                pyro.sample(site, d, obs=targets[site])


class _EmptyGuide(nn.Module):
    """No latent variables remain once memory is computed, so the guide samples nothing."""

    def forward(self, *args: Any, **kwargs: Any) -> None:
        return None


# -- public results --------------------------------------------------------------------------------
@dataclass
class FitReport:
    """How a fit went."""

    epochs: int
    """Epochs run."""
    best_epochs: dict[str, int]
    """Per factor: the epoch (1-based) whose weights were kept (its best held-out loss)."""
    train_loss: list[float]
    """Mean negative log-likelihood per step (standardised units) on training steps, per epoch."""
    validation_loss: list[float]
    """The same on held-out episodes, summed over factors (empty without a held-out split)."""
    train_episodes: int
    """Episodes the factors were fitted on."""
    validation_episodes: int
    """Episodes held out for early stopping."""
    seconds: float
    """Wall-clock time of the fit."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class EpisodePrediction:
    """One-step predictions along an episode (step ``t`` is ``a_t`` taken at ``o_t``)."""

    memory: dict[str, list[int]]
    """``M_t`` for ``t = 0 .. T-1`` per memory unit."""
    reward_support: list[float]
    """Reward values of the categorical reward factor (empty for a Normal reward)."""
    reward_probs: np.ndarray
    """``(T, len(reward_support))`` probabilities of each reward value."""
    reward_mean: np.ndarray
    """``(T,)`` expected reward."""
    reward_scale: np.ndarray | None
    """``(T,)`` standard deviation of a Normal reward; ``None`` for a categorical one."""
    next_mean: dict[str, np.ndarray]
    """Per attribute ``(T, dim)``: mean of ``o_{t+1}``."""
    next_scale: dict[str, np.ndarray]
    """Per attribute ``(T, dim)``: standard deviation of ``o_{t+1}``."""

    def to_json(self) -> dict[str, Any]:
        return {
            "memory": self.memory,
            "reward_support": self.reward_support,
            "reward_probs": self.reward_probs.tolist(),
            "reward_mean": self.reward_mean.tolist(),
            "reward_scale": None if self.reward_scale is None else self.reward_scale.tolist(),
            "next_mean": {k: v.tolist() for k, v in self.next_mean.items()},
            "next_scale": {k: v.tolist() for k, v in self.next_scale.items()},
        }


@dataclass
class Imagination:
    """Sampled futures from one initial observation under one action sequence."""

    observations: dict[str, np.ndarray]
    """Per attribute ``(n_samples, T + 1, dim)``; row 0 is the initial observation."""
    rewards: np.ndarray
    """``(n_samples, T)`` sampled rewards."""
    memory: dict[str, np.ndarray]
    """Per memory unit ``(n_samples, T + 1)`` int8 latch values."""

    def to_json(self) -> dict[str, Any]:
        return {
            "observations": {k: v.tolist() for k, v in self.observations.items()},
            "rewards": self.rewards.tolist(),
            "memory": {k: v.tolist() for k, v in self.memory.items()},
        }


@dataclass
class Evaluation:
    """Held-out quality of a fitted model."""

    n_steps: int
    """Steps scored."""
    log_likelihood_per_step: float
    """Mean over steps of ``log p(o_{t+1}, r_t | o_t, a_t, M_t)`` in the data's own units (nats)."""
    log_likelihood_by_variable: dict[str, float]
    """The same per factor."""
    reward: dict[str, RecallPrecision]
    """Per reward value (as a string key): recall / precision of the argmax prediction (categorical only)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "n_steps": self.n_steps,
            "log_likelihood_per_step": self.log_likelihood_per_step,
            "log_likelihood_by_variable": self.log_likelihood_by_variable,
            "reward": {k: v.to_json() for k, v in self.reward.items()},
        }


@dataclass
class DBNState:
    """World-model state of a batch of rollouts: the current observation and the latch values."""

    observations: dict[str, np.ndarray]
    """Per attribute ``(n, dim)``: ``o_t``."""
    memory: np.ndarray
    """``(n, K)`` int8: ``M_t``."""


@dataclass
class _FlatPrediction:
    reward_probs: np.ndarray
    reward_mean: np.ndarray
    reward_scale: np.ndarray | None
    next_mean: dict[str, np.ndarray]
    next_scale: dict[str, np.ndarray]


# -- the model -------------------------------------------------------------------------------------
class DBNModel:
    """A fitted DBN: graph, factor networks, normalisation, and the cells its data visited."""

    def __init__(self, graph: CausalGraph, layout: _Layout, net: _DBNNet, config: FitConfig,
                 grid: StateGrid, fit_report: FitReport | None = None) -> None:
        self.graph = graph
        self.config = config
        self.grid = grid
        self.fit_report = fit_report
        self._layout = layout
        self._net = net.eval()
        units = {u.id: u for u in graph.memory_units}
        self.memory_units: list[MemoryUnit] = [units[uid] for uid in layout.memory_ids]

    # -- descriptions ------------------------------------------------------------------------------
    @property
    def attributes(self) -> list[AttributeSpec]:
        return list(self._layout.attributes)

    @property
    def action_space(self) -> ActionSpace:
        return self._layout.action_space

    @property
    def n_actions(self) -> int:
        if not self.action_space.discrete:
            raise ModelError("the model's action space is continuous")
        assert self.action_space.n is not None
        return self.action_space.n

    @property
    def reward_support(self) -> list[float] | None:
        """Values of the categorical reward; ``None`` when the reward is Normal."""
        return list(self._layout.reward_support) if self._reward_factor.kind == "reward_categorical" else None

    def attribute_mean(self, name: str) -> np.ndarray:
        """Mean of an attribute over the training observations (a neutral value for unused inputs)."""
        return np.asarray(self._layout.attr_mean[name], dtype=np.float64)

    @property
    def _reward_factor(self) -> _Factor:
        return self._layout.factors[-1]

    # -- tensors -----------------------------------------------------------------------------------
    def _features(self, observations: Mapping[str, torch.Tensor], actions: torch.Tensor,
                  memory: torch.Tensor) -> torch.Tensor:
        """Broadcast ``o_t`` (each ``(..., dim)``), ``a_t`` and ``M_t`` (``(..., K)``) to ``(..., F)`` float32."""
        lay = self._layout
        space = lay.action_space
        if space.discrete:
            assert space.n is not None
            action = nn.functional.one_hot(actions.long(), space.n).float()
        else:
            action = (actions.double() - torch.tensor(lay.action_mean, dtype=torch.float64)) / torch.tensor(
                lay.action_std, dtype=torch.float64)
        parts = []
        for spec in lay.attributes:
            mean = torch.tensor(lay.attr_mean[spec.name], dtype=torch.float64)
            std = torch.tensor(lay.attr_std[spec.name], dtype=torch.float64)
            parts.append((observations[spec.name].double() - mean) / std)
        parts.append(action.double())
        parts.append(memory.double())
        batch = torch.broadcast_shapes(*[p.shape[:-1] for p in parts])
        return torch.cat([p.expand(batch + p.shape[-1:]) for p in parts], dim=-1).float()

    def _step_tensors(self, dataset: Dataset) -> tuple[torch.Tensor, dict[str, torch.Tensor], np.ndarray]:
        """Features and standardised targets of every step; also ``(N, K)`` memory values ``M_t``."""
        rows = dataset.current_obs_rows()
        memory = memory_values(self.memory_units, dataset.observations, dataset.obs_offsets)[rows]
        obs = {n: torch.from_numpy(dataset.observations[n][rows]) for n in dataset.attribute_names}
        feats = self._features(obs, torch.from_numpy(dataset.actions), torch.from_numpy(memory))
        targets: dict[str, torch.Tensor] = {}
        for f in self._layout.factors:
            if f.kind == "attribute":
                values = dataset.observations[f.variable]
                target = values[rows + 1] - (values[rows] if f.delta else 0.0)
                targets[f.site] = torch.from_numpy((target - f.target_mean) / f.target_std).float()
            elif f.kind == "reward_categorical":
                targets[f.site] = torch.from_numpy(self._reward_index(dataset.rewards))
            else:
                targets[f.site] = torch.from_numpy((dataset.rewards - f.target_mean[0]) / f.target_std[0]).float()
        return feats, targets, memory

    def _reward_index(self, rewards: np.ndarray) -> np.ndarray:
        support = np.asarray(self._layout.reward_support)
        idx = np.clip(np.searchsorted(support, rewards), 0, support.size - 1)
        bad = support[idx] != rewards
        if np.any(bad):
            raise ModelError(f"reward value {float(rewards[bad][0])!r} was never seen when the model was fitted "
                             f"(known values {support.tolist()})")
        return idx.astype(np.int64)

    def _check_dataset(self, dataset: Dataset) -> None:
        want = [(a.name, a.dim) for a in self._layout.attributes]
        got = [(a.name, a.dim) for a in dataset.attributes]
        if sorted(want) != sorted(got):
            raise ModelError(f"the dataset's attributes {got} differ from the model's {want}")
        if dataset.action_space != self._layout.action_space:
            raise ModelError(f"the dataset's action space {dataset.action_space.to_json()} differs from the "
                             f"model's {self._layout.action_space.to_json()}")

    # -- one-step predictions ----------------------------------------------------------------------
    @torch.no_grad()
    def _predict_flat(self, observations: Mapping[str, np.ndarray], actions: np.ndarray,
                      memory: np.ndarray) -> _FlatPrediction:
        """Predictions for ``N`` independent steps: ``o_t`` per attribute ``(N, dim)``, ``a_t``, ``M_t (N, K)``."""
        obs = {n: torch.as_tensor(np.asarray(observations[n], dtype=np.float64)) for n in self._obs_names()}
        feats = self._features(obs, torch.as_tensor(np.asarray(actions)), torch.as_tensor(np.asarray(memory)))
        dists = self._net.standardised(feats)
        next_mean, next_scale = {}, {}
        for f in self._layout.factors:
            d = dists[f.site]
            if f.kind == "attribute":
                base_dist = d.base_dist  # type: ignore[attr-defined]
                std = np.asarray(f.target_std)
                base = np.asarray(observations[f.variable], dtype=np.float64) if f.delta else 0.0
                next_mean[f.variable] = base + np.asarray(f.target_mean) + std * base_dist.loc.double().numpy()
                next_scale[f.variable] = std * base_dist.scale.double().numpy()
            elif f.kind == "reward_categorical":
                probs = d.probs.double().numpy()  # type: ignore[attr-defined]
                support = np.asarray(self._layout.reward_support)
                reward = (probs, probs @ support, None)
            else:
                m, s = f.target_mean[0], f.target_std[0]
                loc = m + s * d.loc.double().numpy()  # type: ignore[attr-defined]
                reward = (np.zeros((loc.shape[0], 0)), loc, s * d.scale.double().numpy())  # type: ignore[attr-defined]
        return _FlatPrediction(reward[0], reward[1], reward[2], next_mean, next_scale)

    def _obs_names(self) -> list[str]:
        return [a.name for a in self._layout.attributes]

    def predict(self, episodes: Sequence[Episode | Mapping[str, Any]]) -> list[EpisodePrediction]:
        """One-step predictions along each episode.

        Each episode gives ``observations`` ``{attribute: (T + 1, dim) or (T, dim)}`` and
        ``actions`` ``(T,)`` (an :class:`~model.data.Episode` or a mapping with those keys).
        Memory is tracked by the latch from the observations; step ``t`` predicts ``r_t``
        and ``o_{t+1}`` for ``a_t`` at ``o_t``.
        """
        obs_parts: dict[str, list[np.ndarray]] = {n: [] for n in self._obs_names()}
        act_parts, lengths = [], []
        for i, ep in enumerate(episodes):
            observations, actions = self._episode_input(i, ep)
            lengths.append(actions.shape[0])
            act_parts.append(actions)
            for n in obs_parts:
                obs_parts[n].append(observations[n][: actions.shape[0]])
        if not lengths:
            return []
        obs = {n: np.concatenate(v) for n, v in obs_parts.items()}
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        memory = np.zeros((int(offsets[-1]), len(self.memory_units)), dtype=np.int8)
        for k, unit in enumerate(self.memory_units):
            memory[:, k] = latch_trace(unit.inside(obs[unit.attribute]), offsets)
        flat = self._predict_flat(obs, np.concatenate(act_parts), memory)
        out = []
        for i in range(len(lengths)):
            s, e = int(offsets[i]), int(offsets[i + 1])
            out.append(EpisodePrediction(
                memory={u.id: memory[s:e, k].astype(int).tolist() for k, u in enumerate(self.memory_units)},
                reward_support=list(self._layout.reward_support),
                reward_probs=flat.reward_probs[s:e],
                reward_mean=flat.reward_mean[s:e],
                reward_scale=None if flat.reward_scale is None else flat.reward_scale[s:e],
                next_mean={n: v[s:e] for n, v in flat.next_mean.items()},
                next_scale={n: v[s:e] for n, v in flat.next_scale.items()},
            ))
        return out

    def _episode_input(self, index: int, ep: Episode | Mapping[str, Any]) -> tuple[dict[str, np.ndarray], np.ndarray]:
        if isinstance(ep, Episode):
            raw_obs, raw_actions = ep.observations, ep.actions
        elif isinstance(ep, Mapping) and "observations" in ep and "actions" in ep:
            raw_obs, raw_actions = ep["observations"], ep["actions"]
        else:
            raise DatasetError("an episode needs 'observations' and 'actions'", episode=index)
        space = self._layout.action_space
        try:
            actions = np.asarray(raw_actions, dtype=np.int64 if space.discrete else np.float64)
        except (TypeError, ValueError) as exc:
            raise DatasetError(f"unreadable actions ({exc})", episode=index, field="actions") from None
        steps = actions.shape[0] if actions.ndim >= 1 else -1
        if space.discrete and (actions.ndim != 1 or np.any(actions < 0) or np.any(actions >= (space.n or 0))):
            raise DatasetError(f"actions must be a (T,) list of integers in [0, {space.n})", episode=index,
                               field="actions")
        if not space.discrete and (actions.ndim != 2 or actions.shape[1] != space.dim):
            raise DatasetError(f"actions must have shape (T, {space.dim})", episode=index, field="actions")
        observations = {}
        for spec in self._layout.attributes:
            if spec.name not in raw_obs:
                raise DatasetError("missing attribute", episode=index, field=f"observations.{spec.name}")
            try:
                o = np.asarray(raw_obs[spec.name], dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise DatasetError(f"unreadable ({exc})", episode=index, field=f"observations.{spec.name}") from None
            if o.ndim != 2 or o.shape[1] != spec.dim or o.shape[0] not in (steps, steps + 1):
                raise DatasetError(f"expected shape ({steps} or {steps + 1}, {spec.dim}), got {o.shape}",
                                   episode=index, field=f"observations.{spec.name}")
            if not np.all(np.isfinite(o)):
                raise DatasetError("holds NaN or infinity", episode=index, field=f"observations.{spec.name}")
            observations[spec.name] = o
        return observations, actions

    # -- likelihood and evaluation -----------------------------------------------------------------
    @torch.no_grad()
    def _log_prob_terms(self, dataset: Dataset) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Per factor ``(N,)`` log-probabilities in the data's units, and the ``(N, K)`` logits/probs argmax input."""
        feats, targets, _ = self._step_tensors(dataset)
        dists = self._net.standardised(feats)
        terms: dict[str, np.ndarray] = {}
        probs = np.zeros((feats.shape[0], 0))
        for f in self._layout.factors:
            lp = dists[f.site].log_prob(targets[f.site]).double().numpy()
            if f.kind == "attribute" or f.kind == "reward_normal":
                lp = lp - float(np.log(np.asarray(f.target_std)).sum())  # Jacobian of the standardisation
            if f.kind == "reward_categorical":
                probs = dists[f.site].probs.double().numpy()  # type: ignore[attr-defined]
            terms[f.variable] = lp
        return terms, probs

    def log_likelihood(self, dataset: Dataset) -> np.ndarray:
        """``(N_steps,)``: ``log p(o_{t+1}, r_t | o_t, a_t, M_t)`` of every step, in nats."""
        self._check_dataset(dataset)
        terms, _ = self._log_prob_terms(dataset)
        return np.sum(list(terms.values()), axis=0)

    def evaluate(self, dataset: Dataset) -> Evaluation:
        """Log-likelihood per step and reward recall / precision on (held-out) episodes."""
        self._check_dataset(dataset)
        terms, probs = self._log_prob_terms(dataset)
        total = np.sum(list(terms.values()), axis=0)
        reward: dict[str, RecallPrecision] = {}
        support = self.reward_support
        if support is not None:
            predicted = np.asarray(support)[np.argmax(probs, axis=1)]
            reward = {repr(v): m for v, m in recall_precision(dataset.rewards, predicted, support).items()}
        return Evaluation(
            n_steps=dataset.n_steps,
            log_likelihood_per_step=float(total.mean()),
            log_likelihood_by_variable={k: float(v.mean()) for k, v in terms.items()},
            reward=reward,
        )

    # -- the DBN unrolled in time, for sampling ----------------------------------------------------
    def sequence_model(self, initial: Mapping[str, torch.Tensor], actions: torch.Tensor) -> None:
        """The DBN over ``T = len(actions)`` steps from ``o_0 = initial`` (Pyro program).

        Sites: ``{unit}_{t}`` for ``t = 0..T`` (latches, ``Delta``), ``reward_{t}`` for
        ``t < T`` (the support index when categorical), ``{attribute}_{t}`` for ``t = 1..T``.
        Observations are float64 so that the latch tests the ball exactly as ``model.memory``.
        """
        lay = self._layout
        obs = {n: torch.as_tensor(initial[n], dtype=torch.float64) for n in self._obs_names()}
        centres = [torch.tensor(u.center, dtype=torch.float64) for u in self.memory_units]
        memory = [pyro.sample(f"{u.id}_0", dist.Delta(torch.zeros((), dtype=torch.float64)))
                  for u in self.memory_units]
        for t in pyro.markov(range(int(actions.shape[0]))):
            if memory:
                batch = torch.broadcast_shapes(*[m.shape for m in memory])
                m_t = torch.stack([m.expand(batch) for m in memory], dim=-1)
            else:
                m_t = torch.zeros((0,), dtype=torch.float64)
            feats = self._features(obs, actions[t], m_t)
            dists = self._net.standardised(feats)
            new_obs = {}
            for f in lay.factors:
                d = dists[f.site]
                if f.kind == "attribute":
                    base_dist = d.base_dist  # type: ignore[attr-defined]
                    mean = torch.tensor(f.target_mean, dtype=torch.float64)
                    std = torch.tensor(f.target_std, dtype=torch.float64)
                    loc = mean + std * base_dist.loc.double() + (obs[f.variable] if f.delta else 0.0)
                    new_obs[f.variable] = pyro.sample(
                        f"{f.variable}_{t + 1}", dist.Normal(loc, std * base_dist.scale.double()).to_event(1))
                elif f.kind == "reward_categorical":
                    pyro.sample(f"reward_{t}", d)
                else:
                    m, s = f.target_mean[0], f.target_std[0]
                    pyro.sample(f"reward_{t}", dist.Normal(m + s * d.loc.double(),  # type: ignore[attr-defined]
                                                           s * d.scale.double()))  # type: ignore[attr-defined]
            # Latch factor P(M_{t+1} | M_t, o_t): M_{t+1} = M_t OR ||o_t - c|| <= r  (paper, "Creating memory units").
            memory = [
                pyro.sample(f"{u.id}_{t + 1}", dist.Delta(torch.maximum(
                    memory[k], (torch.linalg.vector_norm(obs[u.attribute] - centres[k], dim=-1) <= u.radius).double())))
                for k, u in enumerate(self.memory_units)
            ]
            obs = new_obs

    def imagine(self, initial_observation: Mapping[str, np.ndarray], actions: Sequence[int] | np.ndarray,
                n_samples: int = 16, seed: int = 0) -> Imagination:
        """Sample ``n_samples`` futures of the action sequence with ``pyro.infer.Predictive``."""
        if n_samples < 1:
            raise ConfigError("must be >= 1", field="n_samples")
        act = torch.as_tensor(np.asarray(actions))
        steps = int(act.shape[0])
        init = {}
        for spec in self._layout.attributes:
            if spec.name not in initial_observation:
                raise DatasetError("missing attribute", field=f"initial_observation.{spec.name}")
            value = np.asarray(initial_observation[spec.name], dtype=np.float64).reshape(-1)
            if value.shape != (spec.dim,):
                raise DatasetError(f"expected {spec.dim} numbers, got {value.shape}",
                                   field=f"initial_observation.{spec.name}")
            init[spec.name] = torch.from_numpy(value)
        sites = [f"{n}_{t}" for n in self._obs_names() for t in range(1, steps + 1)]
        sites += [f"reward_{t}" for t in range(steps)]
        sites += [f"{u.id}_{t}" for u in self.memory_units for t in range(steps + 1)]
        predictive = Predictive(self.sequence_model, num_samples=n_samples, parallel=True, return_sites=sites)
        with torch.random.fork_rng(devices=[]), torch.no_grad():
            torch.manual_seed(seed)
            samples = predictive(init, act)
        observations = {}
        for spec in self._layout.attributes:
            rows = [init[spec.name].expand(n_samples, spec.dim)]
            rows += [samples[f"{spec.name}_{t}"].reshape(n_samples, spec.dim) for t in range(1, steps + 1)]
            observations[spec.name] = torch.stack(rows, dim=1).numpy()
        if steps:
            rewards = torch.stack([samples[f"reward_{t}"].reshape(n_samples) for t in range(steps)], 1).double().numpy()
        else:
            rewards = np.zeros((n_samples, 0))
        if self.reward_support is not None and steps:
            rewards = np.asarray(self.reward_support)[rewards.astype(np.int64)]
        memory = {
            u.id: torch.stack([samples[f"{u.id}_{t}"].reshape(n_samples) for t in range(steps + 1)], 1)
            .numpy().astype(np.int8)
            for u in self.memory_units
        }
        return Imagination(observations, rewards, memory)

    # -- the planning world-model protocol (model.planning.WorldModel) -----------------------------
    def reset(self, observation: Mapping[str, np.ndarray], copies: int = 1) -> DBNState:
        """State at the first observation of an episode (``M_0 = 0``), ``copies`` times."""
        obs = {n: np.repeat(np.asarray(observation[n], dtype=np.float64).reshape(1, -1), copies, axis=0)
               for n in self._obs_names()}
        return DBNState(obs, np.zeros((copies, len(self.memory_units)), dtype=np.int8))

    def reset_batch(self, observations: Mapping[str, np.ndarray]) -> DBNState:
        """States of ``n`` rollouts, each at the first observation of its own episode (``{attr: (n, dim)}``)."""
        obs = {a.name: np.asarray(observations[a.name], dtype=np.float64).reshape(-1, a.dim) for a in self.attributes}
        n = next(iter(obs.values())).shape[0]
        return DBNState(obs, np.zeros((n, len(self.memory_units)), dtype=np.int8))

    def tile(self, state: DBNState, copies: int) -> DBNState:
        """Each rollout of ``state`` repeated ``copies`` times (rollout-major)."""
        return DBNState({n: np.repeat(v, copies, axis=0) for n, v in state.observations.items()},
                        np.repeat(state.memory, copies, axis=0))

    def predict_step(self, state: DBNState, actions: np.ndarray) -> StepPrediction:
        """Reward distribution and next-observation mean for ``actions[i]`` in rollout ``i``."""
        return self.predict_steps(state.observations, actions, state.memory)

    def predict_steps(self, observations: Mapping[str, np.ndarray], actions: np.ndarray,
                      memory: np.ndarray) -> StepPrediction:
        """The same for ``N`` independent steps: ``o_t`` ``{attr: (N, dim)}``, ``a_t`` ``(N,)``, ``M_t`` ``(N, K)``."""
        flat = self._predict_flat(observations, np.asarray(actions), memory)
        support = self.reward_support
        if support is None:
            scale = flat.reward_scale
            assert scale is not None
            positive = 0.5 * (1.0 + np.vectorize(math.erf)(flat.reward_mean / (scale * math.sqrt(2.0))))
            return StepPrediction(np.zeros(0), flat.reward_probs, flat.next_mean,
                                  reward_mean=flat.reward_mean, reward_positive=np.asarray(positive, dtype=np.float64))
        return StepPrediction(np.asarray(support), flat.reward_probs, flat.next_mean)

    def advance(self, state: DBNState, actions: np.ndarray, next_observations: Mapping[str, np.ndarray]) -> DBNState:
        """Move every rollout on to ``o_{t+1}``: latches see ``o_t`` (``M_{t+1} = M_t or o_t in ball``)."""
        memory = state.memory.copy()
        for k, unit in enumerate(self.memory_units):
            memory[:, k] = unit.step(memory[:, k].astype(bool), state.observations[unit.attribute])
        nxt = {n: np.asarray(next_observations[n], dtype=np.float64).reshape(memory.shape[0], -1)
               for n in self._obs_names()}
        return DBNState(nxt, memory)

    # -- files -------------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``weights.safetensors``, ``graph.json`` and ``metadata.json`` into ``directory``."""
        path = Path(directory)
        try:
            path.mkdir(parents=True, exist_ok=True)
            tensors = {k: v.detach().contiguous().clone() for k, v in self._net.state_dict().items()}
            tmp = path / (WEIGHTS_FILE + ".tmp")
            save_file(tensors, str(tmp))
            tmp.replace(path / WEIGHTS_FILE)
            self.graph.save(path / GRAPH_FILE)
            meta = {
                "format": MODEL_FORMAT,
                "version": MODEL_VERSION,
                "config": self.config.to_json(),
                "layout": self._layout.to_json(),
                "grid": self.grid.to_json(),
                "fit_report": None if self.fit_report is None else self.fit_report.to_json(),
            }
            tmp = path / (METADATA_FILE + ".tmp")
            tmp.write_text(json.dumps(meta))
            tmp.replace(path / METADATA_FILE)
        except OSError as exc:
            raise ModelError(f"cannot save the model to {path}: {exc}") from None
        return path

    @classmethod
    def load(cls, directory: str | Path) -> DBNModel:
        """Read a directory written by :meth:`save` (weights via safetensors: no pickles)."""
        path = Path(directory)
        try:
            meta = json.loads((path / METADATA_FILE).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ModelError(f"cannot read {path / METADATA_FILE}: {exc}") from None
        if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
            raise ModelError(f"{path} does not hold a latchgraph DBN (format {meta.get('format')!r})"
                             if isinstance(meta, dict) else f"{path / METADATA_FILE} is not a JSON object")
        version = meta.get("version")
        if not isinstance(version, int) or version > MODEL_VERSION:
            raise ModelError(f"model version {version!r} is not supported (this latchgraph reads <= {MODEL_VERSION})")
        try:
            graph = CausalGraph.load(path / GRAPH_FILE)
            config = FitConfig.from_json(meta["config"])
            layout = _Layout.from_json(meta["layout"])
            grid = StateGrid.from_json(meta["grid"])
            report = FitReport(**meta["fit_report"]) if meta.get("fit_report") else None
        except (GraphError, ConfigError) as exc:
            raise ModelError(f"cannot load the model from {path}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"malformed metadata in {path}: {exc!r}") from None
        net = _DBNNet(layout, config)
        try:
            tensors = load_file(str(path / WEIGHTS_FILE))
            net.load_state_dict(tensors, strict=True)
        except (OSError, SafetensorError, RuntimeError) as exc:
            raise ModelError(f"cannot load the weights in {path}: {exc}") from None
        return cls(graph, layout, net, config, grid, report)


# -- fitting ---------------------------------------------------------------------------------------
@torch.no_grad()
def _set_shared_scales(net: _DBNNet, feats: torch.Tensor, targets: dict[str, torch.Tensor]) -> None:
    """Closed-form M-step for the shared Normal scales: the RMS residual of the mean on the training steps.

    Given the means, this is the scale's maximum-likelihood value (floored at ``min_scale``). Adam moves a
    scale parameter only about ``learning_rate`` per step, far slower than the means converge, so the fit
    ends with this exact step. (Applied every epoch instead, the jumps in the loss scale upset Adam's moment
    estimates and the means converge worse.)
    """
    for factor, sub in zip(net.layout.factors, net.factor_nets(), strict=True):
        if not factor.scale_dim:
            continue
        loc = torch.cat([sub(feats[i:i + 65536]) for i in range(0, feats.shape[0], 65536)])
        target = targets[factor.site].reshape(loc.shape)
        rms = ((target - loc) ** 2).mean(dim=0).sqrt()
        excess = (rms - net.min_scale).clamp_min(1e-6)
        sub.raw_scale.copy_(excess + torch.log(-torch.expm1(-excess)))  # softplus^{-1}


@torch.no_grad()
def _factor_losses(net: _DBNNet, feats: torch.Tensor, targets: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean negative log-likelihood per step of each factor (standardised units)."""
    return {site: -float(d.log_prob(targets[site]).mean()) for site, d in net.standardised(feats).items()}


def split_episodes(n_episodes: int, validation_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Episode-level train / held-out split: ``(train indices, held-out indices)``, both sorted."""
    perm = np.random.default_rng(seed).permutation(n_episodes)
    n_val = 0
    if n_episodes >= 2 and validation_fraction > 0:
        n_val = min(n_episodes - 1, max(1, int(round(validation_fraction * n_episodes))))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def fit_dbn(dataset: Dataset, graph: CausalGraph, config: FitConfig | None = None,
            progress: ProgressCallback = silent) -> DBNModel:
    """Fit every factor of the DBN by maximum likelihood (Pyro SVI, empty guide), early-stopped."""
    config = config or FitConfig()
    started = time.perf_counter()
    _check_graph(dataset, graph)
    train_idx, val_idx = split_episodes(dataset.n_episodes, config.validation_fraction, config.seed)
    train = dataset.subset(train_idx)
    layout = _build_layout(train, dataset, graph, config)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = _DBNNet(layout, config)
    model = DBNModel(graph, layout, net, config, StateGrid.from_dataset(dataset))
    feats, targets, _ = model._step_tensors(train)
    val = model._step_tensors(dataset.subset(val_idx))[:2] if val_idx.size else None

    elbo = Trace_ELBO()(net, _EmptyGuide())
    optim = torch.optim.Adam(elbo.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    n = feats.shape[0]
    sites = [f.site for f in layout.factors]
    # with reward_early_stopping off, the reward factor keeps every epoch's weights (its last)
    exempt_site = None if config.reward_early_stopping else model._reward_factor.site
    train_losses: list[float] = []
    val_losses: list[float] = []
    # The factors have disjoint parameters and the log-likelihood is their sum, so each factor keeps
    # the weights of its own best held-out epoch (early stopping per factor maximises the sum).
    best_loss = dict.fromkeys(sites, math.inf)
    best_epoch = dict.fromkeys(sites, 0)
    best_state = [{k: v.clone() for k, v in sub.state_dict().items()} for sub in net.nets]
    progress("fit", 0.0, f"fitting {len(sites)} factors on {n} steps ({train_idx.size} episodes)")
    for epoch in range(1, config.max_epochs + 1):
        net.train()
        order = torch.from_numpy(rng.permutation(n))
        total = 0.0
        for start in range(0, n, config.batch_size):
            idx = order[start:start + config.batch_size]
            optim.zero_grad()
            loss = elbo(feats[idx], {k: v[idx] for k, v in targets.items()})
            loss.backward()
            optim.step()
            total += float(loss.detach()) * idx.shape[0]
        train_losses.append(total / n)
        net.eval()
        scores = _factor_losses(net, *(val if val is not None else (feats, targets)))
        if val is not None:
            val_losses.append(float(sum(scores.values())))
        for i, site in enumerate(sites):
            if scores[site] < best_loss[site] - 1e-6 or site == exempt_site:
                best_loss[site], best_epoch[site] = scores[site], epoch
                best_state[i] = {k: v.clone() for k, v in net.nets[i].state_dict().items()}
        progress("fit", epoch / config.max_epochs,
                 f"epoch {epoch}: train {train_losses[-1]:.4f}" + (f", held-out {val_losses[-1]:.4f}" if val else ""))
        if all(epoch - best_epoch[site] >= config.patience for site in sites):
            break
    for i, sub in enumerate(net.nets):
        sub.load_state_dict(best_state[i])
    net.eval()
    _set_shared_scales(net, feats, targets)
    model.fit_report = FitReport(
        epochs=len(train_losses), best_epochs=best_epoch, train_loss=train_losses, validation_loss=val_losses,
        train_episodes=int(train_idx.size), validation_episodes=int(val_idx.size),
        seconds=time.perf_counter() - started,
    )
    progress("fit", 1.0, f"done after {len(train_losses)} epochs (best epochs {best_epoch})")
    return model


if TYPE_CHECKING:  # mypy proves that the DBN plugs into the sampling planners

    def _is_a_world_model(model: DBNModel) -> WorldModel:
        return model
