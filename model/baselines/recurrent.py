"""Recurrent action-conditional predictors: Oh et al. (2015) with an LSTM or a GRU core, and Chiappa et al. (2017).

Oh et al., "Action-Conditional Video Prediction using Deep Networks in Atari Games"
(recurrent encoding), on low-dimensional observations instead of frames::

    e_t = enc(o_t)                                   MLP
    h_t = core(h_{t-1}, [e_t, a_t])                  LSTM or GRU
    z_t = (W_h h_t) * (W_a a_t)                      multiplicative action transformation
    delta_t, logits_t = heads(z_t)                   o_{t+1} - o_t and the reward distribution

Chiappa et al., "Recurrent Environment Simulators": the action enters the state
transition multiplicatively, ``h_t = LSTM(h_{t-1}, (W_e enc(o_t)) * (W_a a_t))``, and training
mixes *observation-dependent* steps (the true ``o_t`` is fed) with *prediction-dependent*
ones (the model's own predicted ``o_t`` is fed, gradients flowing through it): each episode
is cut into chunks of ``observe`` true steps followed by ``imagine`` predicted ones, so the
simulator learns to stay accurate over its own multi-step rollouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from model.baselines.common import (
    Core,
    Normaliser,
    SequenceNet,
    Sequences,
    SequenceWorldModel,
    TrainConfig,
    fit_sequence_net,
    mlp,
)
from model.data import Dataset
from model.errors import ConfigError
from model.progress import ProgressCallback, silent


@dataclass(frozen=True)
class RecurrentConfig(TrainConfig):
    """Options of the Oh et al. recurrent predictor (:func:`train_lstm`, :func:`train_gru`)."""

    layers: int = 1
    """Stacked recurrent layers."""


class OhNet(SequenceNet):
    """Encoder, LSTM / GRU core over ``[enc(o_t), a_t]``, multiplicative action transformation, two heads."""

    def __init__(self, norm: Normaliser, config: RecurrentConfig, cell: Literal["lstm", "gru"]) -> None:
        super().__init__(norm)
        h = config.hidden
        self.cell, self.layers, self.hidden = cell, config.layers, h
        self.encoder = nn.Sequential(mlp([norm.dim, h, h]), nn.ReLU())
        rnn = nn.LSTM if cell == "lstm" else nn.GRU
        self.core = rnn(h + norm.n_actions, h, num_layers=config.layers, batch_first=True)
        self.w_h = nn.Linear(h, h)
        self.w_a = nn.Linear(norm.n_actions, h)
        self.delta_head = mlp([h, h, norm.dim])
        self.reward_head = mlp([h, h, norm.support.size])

    def initial_state(self, n: int) -> Core:
        zeros = torch.zeros(n, self.layers, self.hidden)
        return (zeros, zeros.clone()) if self.cell == "lstm" else (zeros,)

    def _heads(self, h: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.relu(self.w_h(h) * self.w_a(action))
        return self.delta_head(z), self.reward_head(z)

    def _run(self, x: torch.Tensor, state: Core) -> tuple[torch.Tensor, Core]:
        hx = tuple(s.transpose(0, 1).contiguous() for s in state)  # (layers, n, h) as torch wants
        out, new = self.core(x, hx if self.cell == "lstm" else hx[0])
        new_t = new if isinstance(new, tuple) else (new,)
        return out, tuple(s.transpose(0, 1) for s in new_t)

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        x = torch.cat([self.encoder(obs), action], dim=-1)[:, None]
        out, new = self._run(x, state)
        delta, logits = self._heads(out[:, 0], action)
        return new, delta, logits

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.encoder(obs), actions], dim=-1)
        out, _ = self._run(x, self.initial_state(obs.shape[0]))
        return self._heads(out, actions)


def train_lstm(dataset: Dataset, config: RecurrentConfig | None = None, seed: int = 0,
               progress: ProgressCallback = silent) -> SequenceWorldModel:
    """Oh et al. (2015) with an LSTM core."""
    cfg = config or RecurrentConfig()
    return fit_sequence_net("lstm", lambda norm: OhNet(norm, cfg, "lstm"), dataset, cfg, seed, progress)


def train_gru(dataset: Dataset, config: RecurrentConfig | None = None, seed: int = 0,
              progress: ProgressCallback = silent) -> SequenceWorldModel:
    """Oh et al. (2015) with a GRU core."""
    cfg = config or RecurrentConfig()
    return fit_sequence_net("gru", lambda norm: OhNet(norm, cfg, "gru"), dataset, cfg, seed, progress)


@dataclass(frozen=True)
class ChiappaConfig(TrainConfig):
    """Options of the Chiappa et al. recurrent simulator (:func:`train_chiappa`)."""

    observe: int = 10
    """Steps per chunk that are fed the true observation (observation-dependent transitions)."""
    imagine: int = 10
    """Steps per chunk, after those, that are fed the model's own predicted observation."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.observe < 1:
            raise ConfigError(f"invalid value {self.observe!r}", field="observe")
        if self.imagine < 0:
            raise ConfigError(f"invalid value {self.imagine!r}", field="imagine")


class ChiappaNet(SequenceNet):
    """LSTM whose input is ``(W_e enc(o_t)) * (W_a a_t)``; trained on prediction-dependent rollouts."""

    def __init__(self, norm: Normaliser, config: ChiappaConfig) -> None:
        super().__init__(norm)
        h = config.hidden
        self.hidden, self.observe, self.imagine = h, config.observe, config.imagine
        self.encoder = nn.Sequential(mlp([norm.dim, h, h]), nn.ReLU())
        self.w_e = nn.Linear(h, h)
        self.w_a = nn.Linear(norm.n_actions, h)
        self.core = nn.LSTM(h, h, batch_first=True)
        self.delta_head = mlp([h, h, norm.dim])
        self.reward_head = mlp([h, h, int(norm.support.size)])

    def initial_state(self, n: int) -> Core:
        return torch.zeros(n, self.hidden), torch.zeros(n, self.hidden)

    def _run(self, obs: torch.Tensor, actions: torch.Tensor, state: Core) -> tuple[torch.Tensor, Core]:
        """``obs (n, T, D)``, ``actions (n, T, A)`` -> hidden outputs ``(n, T, h)`` and the last ``(h, c)``."""
        x = self.w_e(self.encoder(obs)) * self.w_a(actions)
        out, (h, c) = self.core(x, (state[0][None].contiguous(), state[1][None].contiguous()))
        return out, (h[0], c[0])

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        out, new = self._run(obs[:, None], action[:, None], state)
        return new, self.delta_head(out[:, 0]), self.reward_head(out[:, 0])

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        out, _ = self._run(obs, actions, self.initial_state(obs.shape[0]))
        return self.delta_head(out), self.reward_head(out)

    def training_outputs(self, batch: Sequences) -> tuple[torch.Tensor, torch.Tensor]:
        state = self.initial_state(batch.n)
        steps = batch.actions.shape[1]
        outs = []
        for start in range(0, steps, self.observe + self.imagine):
            # Observation-dependent: the true o_t for ``observe`` steps (one pass of the LSTM) ...
            stop = min(start + self.observe, steps)
            out, state = self._run(batch.obs[:, start:stop], batch.actions[:, start:stop], state)
            outs.append(out)
            obs = self.next_obs(batch.obs[:, stop - 1], self.delta_head(out[:, -1]))
            # ... then prediction-dependent: the model's own o_t, gradients flowing through it.
            for t in range(stop, min(start + self.observe + self.imagine, steps)):
                out, state = self._run(obs[:, None], batch.actions[:, t:t + 1], state)
                outs.append(out)
                obs = self.next_obs(obs, self.delta_head(out[:, 0]))
        h = torch.cat(outs, dim=1)
        return self.delta_head(h), self.reward_head(h)


def train_chiappa(dataset: Dataset, config: ChiappaConfig | None = None, seed: int = 0,
                  progress: ProgressCallback = silent) -> SequenceWorldModel:
    """Chiappa et al. (2017): a recurrent simulator trained on prediction-dependent multi-step rollouts."""
    cfg = config or ChiappaConfig()
    return fit_sequence_net("chiappa", lambda norm: ChiappaNet(norm, cfg), dataset, cfg, seed, progress)
