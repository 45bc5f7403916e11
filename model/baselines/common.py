"""What every world-model baseline shares: tensors from a dataset, the loss, the fit loop, the planning adapter.

A baseline is a :class:`SequenceNet`: a torch module that reads an episode one step at a
time, ``(o_t, a_t, r_{t-1})``, keeps a state of its own (an LSTM's ``(h, c)``, a
transformer's key/value cache, a window of past steps, nothing) and predicts, for the
step ``a_t`` taken at ``o_t``::

    delta_t = (o_{t+1} - o_t - mu_delta) / sigma_delta  ~  Normal(net mean, exp(log_scale))   (per coordinate)
    r_t                                                 ~  Categorical(softmax(net logits))   over the reward values

Observations are standardised with the training episodes' mean and deviation; the
reward is categorical over the values seen in the data (as the DBN's reward factor).
The loss per step is ``-log p(delta_t) + w(r_t) * (-log p(r_t))`` with class weights
``w`` set by :attr:`TrainConfig.reward_weighting` (0: plain likelihood; 1: every reward
value weighs as much in total as every other). :func:`fit_sequence_net` trains it with
Adam on whole episodes, early-stopped on held-out episodes -- the same split as the DBN
(:func:`model.dbn.split_episodes` with the same seed and fraction) and the same budget
rule (``max_epochs`` passes, ``patience`` epochs without held-out improvement).

:class:`SequenceWorldModel` wraps a trained net in the :class:`model.planning.WorldModel`
protocol, so the CEM planner rolls it out exactly as it rolls out the DBN.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from model.data import AttributeSpec, Dataset
from model.errors import ModelError, check_options
from model.metrics import RecallPrecision, recall_precision
from model.planning import StepPrediction, WorldModel
from model.progress import ProgressCallback, silent

Core = tuple[torch.Tensor, ...]
"""A net's own state for ``n`` rollouts (by default tensors whose first dimension is the rollout; a net that
lays its state out otherwise overrides :meth:`SequenceNet.tile_core`)."""


@dataclass(frozen=True)
class TrainConfig:
    """Options every baseline shares (the budget rule and the loss); subclasses add the architecture."""

    hidden: int = 64
    """Width of the hidden layers and of the recurrent / attention state."""
    learning_rate: float = 3e-3
    """Adam step size (the DBN's default)."""
    weight_decay: float = 0.0
    """Adam L2 penalty."""
    batch_episodes: int = 16
    """Episodes per minibatch."""
    max_epochs: int = 50
    """Upper bound on passes over the training episodes (the DBN gets the same number in the benchmark)."""
    patience: int = 10
    """Stop when the held-out loss has not improved for this many epochs (as the DBN)."""
    early_stopping: bool = True
    """Keep the weights of the best held-out epoch and stop after ``patience`` epochs without a better one.
    False: run all ``max_epochs`` and keep the last weights (the net's loss is mostly the observations', whose
    held-out minimum can come before a rare reward is learnt; the DBN's ``reward_early_stopping=False``)."""
    validation_fraction: float = 0.2
    """Fraction of episodes held out for early stopping; the split is the DBN's for the same seed."""
    reward_weighting: float = 0.0
    """Exponent ``q`` of the reward class weights ``w_k ~ (1 / n_k) ** q``, normalised to mean 1 over the training
    steps: 0 is the plain likelihood, 1 balances the classes, 0.5 is half-way (in log terms)."""
    min_scale: float = 1e-2
    """Floor on the predicted standard deviation of the standardised displacement."""
    grad_clip: float = 1.0
    """Clip the gradient norm of every update to this (recurrent nets need it over 100-step episodes)."""

    def __post_init__(self) -> None:
        checks = [
            ("hidden", self.hidden >= 1),
            ("learning_rate", self.learning_rate > 0),
            ("weight_decay", self.weight_decay >= 0),
            ("batch_episodes", self.batch_episodes >= 1),
            ("max_epochs", self.max_epochs >= 1),
            ("patience", self.patience >= 1),
            ("validation_fraction", 0 <= self.validation_fraction < 1),
            ("reward_weighting", 0 <= self.reward_weighting <= 1),
            ("min_scale", self.min_scale > 0),
            ("grad_clip", self.grad_clip > 0),
        ]
        check_options(self, checks)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


# -- tensors from a dataset ------------------------------------------------------------------------
@dataclass(frozen=True)
class Normaliser:
    """Standardisation of the concatenated observation ``o`` and of the displacement ``o_{t+1} - o_t``."""

    attributes: tuple[AttributeSpec, ...]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    delta_mean: np.ndarray
    delta_std: np.ndarray
    n_actions: int
    support: np.ndarray
    """``(K,)`` the reward values, sorted."""

    @property
    def dim(self) -> int:
        return int(self.obs_mean.shape[0])

    @staticmethod
    def from_dataset(train: Dataset, everything: Dataset) -> Normaliser:
        """Statistics of ``train``; the reward values of ``everything`` (train and held-out episodes)."""
        if not train.action_space.discrete:
            raise ModelError("the baselines need a discrete action space")
        assert train.action_space.n is not None
        obs = concat_observations(train)
        rows = train.current_obs_rows()
        delta = obs[rows + 1] - obs[rows]

        def std(x: np.ndarray) -> np.ndarray:
            s = x.std(axis=0)
            return np.where(s > 1e-8, s, 1.0)

        return Normaliser(tuple(train.attributes), obs.mean(axis=0), std(obs), delta.mean(axis=0), std(delta),
                          int(train.action_space.n), np.unique(everything.rewards))

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """``(n, D)`` concatenated observations -> ``{attribute: (n, dim)}``."""
        out, start = {}, 0
        for spec in self.attributes:
            out[spec.name] = obs[:, start:start + spec.dim]
            start += spec.dim
        return out

    def join(self, observation: Mapping[str, np.ndarray], n: int | None = None) -> np.ndarray:
        """``{attribute: (dim,) or (n, dim)}`` -> ``(n, D)`` float64."""
        parts = [np.asarray(observation[s.name], dtype=np.float64).reshape(-1, s.dim) for s in self.attributes]
        joined = np.concatenate(parts, axis=1)
        if n is not None and joined.shape[0] != n:
            raise ModelError(f"expected {n} observation rows, got {joined.shape[0]}")
        return joined

    def reward_index(self, rewards: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(self.support, rewards), 0, self.support.size - 1)
        if np.any(self.support[idx] != rewards):
            bad = rewards[self.support[idx] != rewards][0]
            raise ModelError(f"reward value {float(bad)!r} was never seen in training (known {self.support.tolist()})")
        return idx.astype(np.int64)


def concat_observations(dataset: Dataset) -> np.ndarray:
    """Flat ``(N_obs, D)`` observations, attributes in the dataset's order."""
    return np.concatenate([dataset.observations[a.name] for a in dataset.attributes], axis=1)


@dataclass
class Sequences:
    """Episodes padded to a common length ``T`` (padding at the end, ``mask`` False there)."""

    obs: torch.Tensor
    """``(B, T + 1, D)`` standardised observations."""
    actions: torch.Tensor
    """``(B, T, A)`` one-hot actions."""
    prev_rewards: torch.Tensor
    """``(B, T)`` ``r_{t-1}`` (0 at ``t = 0``)."""
    delta: torch.Tensor
    """``(B, T, D)`` standardised displacement targets."""
    reward_index: torch.Tensor
    """``(B, T)`` int64 index of ``r_t`` in the support."""
    mask: torch.Tensor
    """``(B, T)`` bool: the step exists."""

    @staticmethod
    def build(dataset: Dataset, norm: Normaliser, targets: bool = True) -> Sequences:
        """Padded tensors of ``dataset``; ``targets=False`` (prediction only) allows reward values the model
        never saw (their ``reward_index`` is 0)."""
        obs = concat_observations(dataset)
        lengths = dataset.episode_lengths
        b, t_max, d = dataset.n_episodes, int(lengths.max()), norm.dim
        obs_std = np.zeros((b, t_max + 1, d), dtype=np.float32)
        delta = np.zeros((b, t_max, d), dtype=np.float32)
        actions = np.zeros((b, t_max), dtype=np.int64)
        rewards = np.zeros((b, t_max), dtype=np.float64)
        reward_index = np.zeros((b, t_max), dtype=np.int64)
        mask = np.zeros((b, t_max), dtype=bool)
        so, oo = dataset.step_offsets, dataset.obs_offsets
        for i, n in enumerate(lengths):
            o = obs[oo[i]:oo[i + 1]]
            obs_std[i, :n + 1] = (o - norm.obs_mean) / norm.obs_std
            obs_std[i, n + 1:] = obs_std[i, n]
            delta[i, :n] = (np.diff(o, axis=0) - norm.delta_mean) / norm.delta_std
            actions[i, :n] = dataset.actions[so[i]:so[i + 1]]
            rewards[i, :n] = dataset.rewards[so[i]:so[i + 1]]
            if targets:
                reward_index[i, :n] = norm.reward_index(dataset.rewards[so[i]:so[i + 1]])
            mask[i, :n] = True
        prev = np.zeros_like(rewards)
        prev[:, 1:] = rewards[:, :-1]
        return Sequences(
            obs=torch.from_numpy(obs_std),
            actions=nn.functional.one_hot(torch.from_numpy(actions), norm.n_actions).float(),
            prev_rewards=torch.from_numpy(prev).float(),
            delta=torch.from_numpy(delta),
            reward_index=torch.from_numpy(reward_index),
            mask=torch.from_numpy(mask),
        )

    @property
    def n(self) -> int:
        return int(self.mask.shape[0])

    def take(self, idx: torch.Tensor) -> Sequences:
        """The episodes ``idx``, trimmed to their longest."""
        mask = self.mask[idx]
        t = int(mask.sum(dim=1).max())
        return Sequences(self.obs[idx, :t + 1], self.actions[idx, :t], self.prev_rewards[idx, :t],
                         self.delta[idx, :t], self.reward_index[idx, :t], mask[:, :t])


# -- the nets --------------------------------------------------------------------------------------
class SequenceNet(nn.Module):
    """A history model: per step ``(o_t, a_t, r_{t-1})`` in, ``(delta mean, reward logits)`` out.

    Subclasses implement :meth:`initial_state` and :meth:`step`; they may override
    :meth:`sequence` (teacher-forced, for speed) and :meth:`training_outputs` (what the
    loss sees during training; the Chiappa simulator feeds back its own predictions).
    """

    delta_scale: torch.Tensor
    delta_shift: torch.Tensor

    def __init__(self, norm: Normaliser) -> None:
        super().__init__()
        self.obs_dim, self.n_actions, self.n_rewards = norm.dim, norm.n_actions, int(norm.support.size)
        self.log_scale = nn.Parameter(torch.zeros(norm.dim))
        # o_{t+1} (standardised) = o_t + shift + scale * delta (standardised): for feeding predictions back.
        scale, shift = norm.delta_std / norm.obs_std, norm.delta_mean / norm.obs_std
        self.register_buffer("delta_scale", torch.as_tensor(scale, dtype=torch.float32))
        self.register_buffer("delta_shift", torch.as_tensor(shift, dtype=torch.float32))

    def initial_state(self, n: int) -> Core:
        raise NotImplementedError

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        """``obs (n, D)``, ``action (n, A)`` one-hot, ``prev_reward (n,)`` -> (next state, delta ``(n, D)``, logits
        ``(n, K)``)."""
        raise NotImplementedError

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced outputs over ``(B, T)`` steps: ``obs (B, T, D)`` are the true ``o_t``."""
        state = self.initial_state(obs.shape[0])
        deltas, logits = [], []
        for t in range(obs.shape[1]):
            state, d, r = self.step(state, obs[:, t], actions[:, t], prev_rewards[:, t])
            deltas.append(d)
            logits.append(r)
        return torch.stack(deltas, dim=1), torch.stack(logits, dim=1)

    def tile_core(self, state: Core, copies: int) -> Core:
        """Every rollout's state repeated ``copies`` times, rollout-major (``i * copies + j``)."""
        return tuple(c.repeat_interleave(copies, dim=0) for c in state)

    def training_outputs(self, batch: Sequences) -> tuple[torch.Tensor, torch.Tensor]:
        """What the loss sees in training (default: teacher forcing)."""
        return self.sequence(batch.obs[:, :-1], batch.actions, batch.prev_rewards)

    def next_obs(self, obs: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Standardised ``o_{t+1}`` from standardised ``o_t`` and a predicted standardised displacement."""
        return obs + self.delta_shift + self.delta_scale * delta

    def scale(self, min_scale: float) -> torch.Tensor:
        return self.log_scale.exp().clamp_min(min_scale)


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers with ``activation`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def class_weights(reward_index: np.ndarray, n_rewards: int, exponent: float) -> np.ndarray:
    """``w_k ~ (1 / n_k) ** exponent`` over the classes seen, normalised so that the mean weight per step is 1."""
    counts = np.bincount(reward_index, minlength=n_rewards).astype(np.float64)
    w = np.zeros(n_rewards)
    seen = counts > 0
    w[seen] = (1.0 / counts[seen]) ** exponent
    w *= counts.sum() / max((w * counts).sum(), 1e-12)
    w[~seen] = 1.0
    return w


def step_losses(net: SequenceNet, delta: torch.Tensor, logits: torch.Tensor, batch: Sequences,
                weights: torch.Tensor, min_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-step ``(observation NLL, weighted reward NLL)``, each ``(B, T)`` (padding included; mask outside)."""
    scale = net.scale(min_scale)
    z = (batch.delta - delta) / scale
    obs_nll = (0.5 * z ** 2 + scale.log() + 0.5 * math.log(2 * math.pi)).sum(dim=-1)
    ce = nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]), batch.reward_index.reshape(-1),
                                     reduction="none").reshape(batch.reward_index.shape)
    return obs_nll, weights[batch.reward_index] * ce


# -- fitting ---------------------------------------------------------------------------------------
@dataclass
class TrainReport:
    """How a baseline's training went."""

    epochs: int
    """Epochs run."""
    best_epoch: int
    """The epoch (1-based) whose weights were kept (best held-out loss; the last without early stopping)."""
    train_loss: list[float]
    """Mean loss per training step, per epoch."""
    validation_loss: list[float]
    """Mean loss per held-out step, per epoch (the training loss when nothing is held out)."""
    train_episodes: int
    validation_episodes: int
    reward_weights: list[float]
    """The class weight of each reward value."""
    seconds: float
    """Wall-clock time of the fit."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


NetFactory = Callable[[Normaliser], SequenceNet]


def _mean_loss(net: SequenceNet, batch: Sequences, weights: torch.Tensor, min_scale: float) -> torch.Tensor:
    delta, logits = net.training_outputs(batch)
    obs_nll, rew_nll = step_losses(net, delta, logits, batch, weights, min_scale)
    m = batch.mask.float()
    return ((obs_nll + rew_nll) * m).sum() / m.sum().clamp_min(1.0)


def fit_sequence_net(name: str, factory: NetFactory, dataset: Dataset, config: TrainConfig, seed: int,
                     progress: ProgressCallback = silent) -> SequenceWorldModel:
    """Train the net ``factory`` builds on ``dataset``: Adam on whole episodes, early stopping on held-out ones."""
    from model.dbn import split_episodes  # the DBN's split, so both see the same held-out episodes

    started = time.perf_counter()
    train_idx, val_idx = split_episodes(dataset.n_episodes, config.validation_fraction, seed)
    train = dataset.subset(train_idx)
    norm = Normaliser.from_dataset(train, dataset)
    seqs = Sequences.build(train, norm)
    val = Sequences.build(dataset.subset(val_idx), norm) if val_idx.size else None
    train_index = norm.reward_index(train.rewards)
    weights_np = class_weights(train_index, norm.support.size, config.reward_weighting)
    weights = torch.as_tensor(weights_np, dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = factory(norm)
    optim = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    rng = np.random.default_rng(seed)
    best, best_epoch = math.inf, 0
    best_state = {k: v.clone() for k, v in net.state_dict().items()}
    train_losses: list[float] = []
    val_losses: list[float] = []
    progress("fit", 0.0, f"{name}: {seqs.n} training episodes, {0 if val is None else val.n} held out")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)  # dropout-free nets, but keep any torch sampling inside the fit seeded
        for epoch in range(1, config.max_epochs + 1):
            net.train()
            order = torch.from_numpy(rng.permutation(seqs.n))
            total, steps = 0.0, 0.0
            for start in range(0, seqs.n, config.batch_episodes):
                batch = seqs.take(order[start:start + config.batch_episodes])
                optim.zero_grad()
                loss = _mean_loss(net, batch, weights, config.min_scale)
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), config.grad_clip)
                optim.step()
                n_steps = float(batch.mask.sum())
                total += float(loss.detach()) * n_steps
                steps += n_steps
            train_losses.append(total / max(steps, 1.0))
            net.eval()
            with torch.no_grad():
                score = float(_mean_loss(net, val, weights, config.min_scale)) if val is not None else train_losses[-1]
            val_losses.append(score)
            improved = score < best - 1e-6
            if improved:
                best = score
            if improved or not config.early_stopping:  # without early stopping the last epoch's weights are kept
                best_epoch = epoch
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            progress("fit", epoch / config.max_epochs, f"{name} epoch {epoch}: train {train_losses[-1]:.4f}, "
                                                        f"held-out {score:.4f}")
            if config.early_stopping and epoch - best_epoch >= config.patience:
                break
    net.load_state_dict(best_state)
    net.eval()
    report = TrainReport(len(train_losses), best_epoch, train_losses, val_losses, int(train_idx.size),
                         int(val_idx.size), weights_np.tolist(), time.perf_counter() - started)
    return SequenceWorldModel(name, net, norm, config, report)


# -- evaluation and planning -----------------------------------------------------------------------
@dataclass
class BaselineEvaluation:
    """One-step predictions of a baseline on (held-out) episodes, the true history given."""

    n_steps: int
    reward: dict[str, RecallPrecision]
    """Per reward value (``repr(float)`` key, as the DBN's): recall / precision of the most probable value."""
    observation_rmse: float
    """Root mean squared error of the predicted next observation, in the data's units."""

    def to_json(self) -> dict[str, Any]:
        return {"n_steps": self.n_steps, "reward": {k: v.to_json() for k, v in self.reward.items()},
                "observation_rmse": self.observation_rmse}


@dataclass
class HistoryState:
    """World-model state of ``n`` rollouts: the net's own state, ``o_t`` and ``r_{t-1}``."""

    core: Core
    observation: np.ndarray
    """``(n, D)`` the current observation ``o_t`` (data units, attributes concatenated)."""
    prev_reward: np.ndarray
    """``(n,)`` the reward of the previous step (the protocol passes none: the model's own expectation)."""
    pending: tuple[np.ndarray, Core, np.ndarray] | None = field(default=None, repr=False)
    """Cache of the last :meth:`SequenceWorldModel.predict_step`: its actions, next core and expected reward."""

    @property
    def n(self) -> int:
        return int(self.observation.shape[0])


class SequenceWorldModel:
    """A trained baseline: one-step predictions, evaluation, and the :class:`~model.planning.WorldModel` protocol."""

    def __init__(self, name: str, net: SequenceNet, norm: Normaliser, config: TrainConfig,
                 report: TrainReport | None = None) -> None:
        self.name = name
        self.net = net.eval()
        self.norm = norm
        self.config = config
        self.report = report

    @property
    def n_actions(self) -> int:
        return self.norm.n_actions

    @property
    def reward_support(self) -> list[float]:
        return [float(v) for v in self.norm.support]

    # -- one-step predictions along episodes -------------------------------------------------------
    @torch.no_grad()
    def predict_dataset(self, dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
        """Teacher-forced predictions at every flat step: ``(reward probs (N, K), next observation (N, D))``."""
        if [(a.name, a.dim) for a in dataset.attributes] != [(a.name, a.dim) for a in self.norm.attributes]:
            raise ModelError(f"the dataset's attributes differ from the model's {self.norm.attributes}")
        seqs = Sequences.build(dataset, self.norm, targets=False)
        delta, logits = self.net.sequence(seqs.obs[:, :-1], seqs.actions, seqs.prev_rewards)
        mask = seqs.mask.numpy()
        probs = torch.softmax(logits, dim=-1).double().numpy()[mask]
        obs = concat_observations(dataset)[dataset.current_obs_rows()]
        d = delta.double().numpy()[mask]
        return probs, obs + self.norm.delta_mean + self.norm.delta_std * d

    def evaluate(self, dataset: Dataset) -> BaselineEvaluation:
        """Reward recall / precision (every value of the support and of the data) and next-observation error."""
        probs, nxt = self.predict_dataset(dataset)
        predicted = self.norm.support[np.argmax(probs, axis=1)]
        values = sorted(set(self.reward_support) | set(np.unique(dataset.rewards).tolist()))
        reward = {repr(float(v)): m for v, m in recall_precision(dataset.rewards, predicted, values).items()}
        truth = concat_observations(dataset)[dataset.current_obs_rows() + 1]
        return BaselineEvaluation(dataset.n_steps, reward, float(np.sqrt(np.mean((nxt - truth) ** 2))))

    # -- the WorldModel protocol -------------------------------------------------------------------
    def reset(self, observation: Mapping[str, np.ndarray], copies: int = 1) -> HistoryState:
        obs = np.repeat(self.norm.join(observation, 1), copies, axis=0)
        return HistoryState(self.net.initial_state(copies), obs, np.zeros(copies))

    def reset_batch(self, observations: Mapping[str, np.ndarray]) -> HistoryState:
        """State of ``n`` rollouts that start episodes at ``observations`` (``{attr: (n, dim)}``), one each."""
        obs = self.norm.join(observations)
        return HistoryState(self.net.initial_state(obs.shape[0]), obs, np.zeros(obs.shape[0]))

    def tile(self, state: HistoryState, copies: int) -> HistoryState:
        return HistoryState(self.net.tile_core(state.core, copies), np.repeat(state.observation, copies, axis=0),
                            np.repeat(state.prev_reward, copies))

    @torch.no_grad()
    def _step(self, state: HistoryState, actions: np.ndarray) -> tuple[Core, np.ndarray, np.ndarray]:
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if a.shape[0] != state.n:
            raise ModelError(f"expected {state.n} actions, got {a.shape[0]}")
        obs = torch.as_tensor((state.observation - self.norm.obs_mean) / self.norm.obs_std, dtype=torch.float32)
        onehot = nn.functional.one_hot(torch.as_tensor(a), self.n_actions).float()
        core, delta, logits = self.net.step(state.core, obs, onehot,
                                            torch.as_tensor(state.prev_reward, dtype=torch.float32))
        probs = torch.softmax(logits, dim=-1).double().numpy()
        nxt = state.observation + self.norm.delta_mean + self.norm.delta_std * delta.double().numpy()
        state.pending = (a.copy(), core, probs @ self.norm.support)
        return core, probs, nxt

    def predict_step(self, state: HistoryState, actions: np.ndarray) -> StepPrediction:
        _, probs, nxt = self._step(state, actions)
        return StepPrediction(self.norm.support.astype(np.float64), probs, self.norm.split(nxt))

    def advance(self, state: HistoryState, actions: np.ndarray,
                next_observations: Mapping[str, np.ndarray]) -> HistoryState:
        a = np.asarray(actions, dtype=np.int64).reshape(-1)
        if state.pending is None or not np.array_equal(state.pending[0], a):
            self._step(state, a)
        assert state.pending is not None
        _, core, expected = state.pending
        return HistoryState(core, self.norm.join(next_observations, state.n), expected)


if TYPE_CHECKING:  # mypy proves that the baselines plug into the sampling planner

    def _is_a_world_model(model: SequenceWorldModel) -> WorldModel:
        return model
