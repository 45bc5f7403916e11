"""MLP baselines: the Markov MLP (no memory) and "Stacking History" (a long window of past steps).

Both use the same kind of networks as the DBN's factors (``model.dbn``): one MLP for the
displacement ``o_{t+1} - o_t`` and one for the reward, ``layers`` hidden ReLU layers of
``hidden`` units each. They differ only in what they read at step ``t``::

    Markov MLP:       [o_t, a_t]
    Stacking History: [o_t, a_t, e_{t-1}, e_{t-2}, ..., e_{t-W}]   e_k = [o_k, a_k, r_k, 1]  (zeros before t = 0)

"Stacking History" is the paper's variant of its own architecture "where the hidden
variables are replaced with a long history of actions, observations and rewards".
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from model.baselines.common import Core, Normaliser, SequenceNet, SequenceWorldModel, TrainConfig, fit_sequence_net, mlp
from model.data import Dataset
from model.errors import ConfigError
from model.progress import ProgressCallback, silent


@dataclass(frozen=True)
class MLPConfig(TrainConfig):
    """Options of the Markov MLP (:func:`train_markov_mlp`); ``batch_episodes`` as the other baselines."""

    layers: int = 2
    """Hidden layers of each MLP (the DBN's factor networks have 2)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.layers < 0:
            raise ConfigError(f"invalid value {self.layers!r}", field="layers")


@dataclass(frozen=True)
class StackedConfig(MLPConfig):
    """Options of "Stacking History" (:func:`train_stacked_history`)."""

    window: int = 50
    """Past steps ``W`` stacked into the input (observation, action, reward and a 'step exists' flag each)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window < 1:
            raise ConfigError(f"invalid value {self.window!r}", field="window")


class _TwoHeads(SequenceNet):
    """Separate displacement and reward MLPs over the same input, as the DBN's factors."""

    def __init__(self, norm: Normaliser, inputs: int, config: MLPConfig) -> None:
        super().__init__(norm)
        hidden = [config.hidden] * config.layers
        self.delta_net = mlp([inputs, *hidden, norm.dim])
        self.reward_net = mlp([inputs, *hidden, int(norm.support.size)])

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.delta_net(x), self.reward_net(x)


class MarkovNet(_TwoHeads):
    def __init__(self, norm: Normaliser, config: MLPConfig) -> None:
        super().__init__(norm, norm.dim + norm.n_actions, config)

    def initial_state(self, n: int) -> Core:
        return ()

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        return (), *self.heads(torch.cat([obs, action], dim=-1))

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(torch.cat([obs, actions], dim=-1))


class StackedNet(_TwoHeads):
    """State: the window ``(n, W, F)`` (most recent first) and the last step's ``[o, a, exists]``."""

    def __init__(self, norm: Normaliser, config: StackedConfig) -> None:
        entry = norm.dim + norm.n_actions + 2
        super().__init__(norm, norm.dim + norm.n_actions + config.window * entry, config)
        self.entry, self.window = entry, config.window

    def initial_state(self, n: int) -> Core:
        return torch.zeros(n, self.window, self.entry), torch.zeros(n, self.entry - 1)

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        window, last = state
        # The previous step's entry is complete now that its reward r_{t-1} is known.
        entry = torch.cat([last[:, :-1], prev_reward[:, None], last[:, -1:]], dim=-1)
        window = torch.cat([entry[:, None], window[:, :-1]], dim=1)
        x = torch.cat([obs, action, window.flatten(1)], dim=-1)
        now = torch.cat([obs, action, torch.ones_like(obs[:, :1])], dim=-1)
        return (window, now), *self.heads(x)

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        b, t, _ = obs.shape
        rewards = torch.cat([prev_rewards[:, 1:], torch.zeros(b, 1)], dim=1)  # r_k = prev_rewards[k + 1]
        entries = torch.cat([obs, actions, rewards[..., None], torch.ones(b, t, 1)], dim=-1)  # e_k, (B, T, F)
        padded = torch.cat([torch.zeros(b, self.window, self.entry), entries], dim=1)  # e_{-W} .. e_{T-1}
        # windows[:, t] = padded[:, t : t + W] = e_{t-W} .. e_{t-1}; flip to most recent first.
        windows = padded.unfold(1, self.window, 1)[:, :t].flip(-1).transpose(2, 3)  # (B, T, W, F)
        return self.heads(torch.cat([obs, actions, windows.flatten(2)], dim=-1))


def train_markov_mlp(dataset: Dataset, config: MLPConfig | None = None, seed: int = 0,
                     progress: ProgressCallback = silent) -> SequenceWorldModel:
    """The Markov MLP: next observation and reward from ``(o_t, a_t)`` alone."""
    cfg = config or MLPConfig()
    return fit_sequence_net("markov_mlp", lambda norm: MarkovNet(norm, cfg), dataset, cfg, seed, progress)


def train_stacked_history(dataset: Dataset, config: StackedConfig | None = None, seed: int = 0,
                          progress: ProgressCallback = silent) -> SequenceWorldModel:
    """"Stacking History": the MLP reads a window of the last ``config.window`` steps."""
    cfg = config or StackedConfig()
    return fit_sequence_net("stacked_history", lambda norm: StackedNet(norm, cfg), dataset, cfg, seed, progress)
