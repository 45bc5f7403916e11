"""A causal Transformer over the episode so far (Vaswani et al. 2017, decoder-only).

Token ``t`` embeds ``[o_t, a_t, r_{t-1}]`` plus a learned position embedding; pre-norm
blocks of causal self-attention and a feed-forward layer; the output at token ``t``
predicts ``o_{t+1} - o_t`` and the reward distribution of ``r_t``::

    x_t = W [o_t, a_t, r_{t-1}] + P_t
    x   = x + Attn(LN(x))   (token t attends to tokens 0..t)
    x   = x + FF(LN(x))                                          (x ``layers``)
    delta_t, logits_t = heads(LN(x_t))

In planning the state is the key/value cache of every layer, so each imagined step
costs one token's attention over the history rather than a pass over the whole episode
(see :class:`TransformerNet` for how candidate rollouts share the cache of their past).
The history is capped at ``context`` tokens (oldest dropped), which covers an episode of
the robot tasks (100 steps) plus the planner's horizon.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from model.baselines.common import (
    Core,
    Normaliser,
    SequenceNet,
    SequenceWorldModel,
    TrainConfig,
    fit_sequence_net,
    mlp,
)
from model.data import Dataset
from model.errors import ConfigError
from model.progress import ProgressCallback, silent


@dataclass(frozen=True)
class TransformerConfig(TrainConfig):
    """Options of the causal Transformer (:func:`train_transformer`); ``hidden`` is the model width."""

    layers: int = 2
    """Transformer blocks."""
    heads: int = 4
    """Attention heads per block (must divide ``hidden``)."""
    context: int = 128
    """Most tokens attended to (and learned positions)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.layers < 1:
            raise ConfigError(f"invalid value {self.layers!r}", field="layers")
        if self.heads < 1 or self.hidden % self.heads:
            raise ConfigError(f"{self.heads} heads do not divide hidden {self.hidden}", field="heads")
        if self.context < 2:
            raise ConfigError(f"invalid value {self.context!r}", field="context")


class _Block(nn.Module):
    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads, self.width = heads, width
        self.ln1, self.ln2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)
        self.ff = mlp([width, 2 * width, width], nn.GELU)

    def _finish(self, x: torch.Tensor, att: torch.Tensor) -> torch.Tensor:
        x = x + self.out(att)
        return x + self.ff(self.ln2(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Whole sequences ``x (B, T, W)``, causal."""
        b, t, _ = x.shape
        q, k, v = self.qkv(self.ln1(x)).view(b, t, 3, self.heads, self.width // self.heads).permute(2, 0, 3, 1, 4)
        att = nn.functional.scaled_dot_product_attention(q, k, v, is_causal=True)
        return self._finish(x, att.transpose(1, 2).reshape(b, t, self.width))

    def step(self, x: torch.Tensor, pk: torch.Tensor, pv: torch.Tensor, sk: torch.Tensor, sv: torch.Tensor,
             tau: int) -> torch.Tensor:
        """One new token per rollout, ``x (n, W)``, attending to its history and itself.

        The history is a prefix ``pk, pv (P, heads, T, d)`` shared by groups of ``g = n / P``
        consecutive rollouts (their common past) and a suffix of their own, the first ``tau``
        positions of ``sk, sv (n, heads, C, d)``. The token's key and value are written at
        position ``tau`` of the suffix (in place).
        """
        n, p, d = x.shape[0], pk.shape[0], self.width // self.heads
        g, t = n // p, pk.shape[2]
        q, k, v = self.qkv(self.ln1(x)).view(n, 3, self.heads, d).unbind(1)  # each (n, heads, d)
        sk[:, :, tau] = k
        sv[:, :, tau] = v
        keys, values = sk[:, :, :tau + 1], sv[:, :, :tau + 1]
        q = q * d ** -0.5
        s_own = (q[:, :, None] @ keys.transpose(-1, -2))[:, :, 0]  # (n, heads, tau + 1)
        qg = q.view(p, g, self.heads, d).transpose(1, 2)  # (P, heads, g, d)
        s_pre = (qg @ pk.transpose(-1, -2)).transpose(1, 2).reshape(n, self.heads, t)
        w = torch.cat([s_pre, s_own], dim=-1).softmax(dim=-1)
        w_pre = w[..., :t].reshape(p, g, self.heads, t).transpose(1, 2)  # (P, heads, g, T)
        att = (w_pre @ pv).transpose(1, 2).reshape(n, self.heads, d) + (w[:, :, None, t:] @ values)[:, :, 0]
        return self._finish(x, att.reshape(n, self.width))


class TransformerNet(SequenceNet):
    """Planning state ``(pk, pv, sk, sv, length, filled)``: a shared prefix and per-rollout suffix buffers.

    ``pk, pv (layers, P, heads, T, d)`` are the keys and values of a history shared by
    groups of ``n / P`` consecutive rollouts; ``sk, sv (layers, n, heads, C, d)`` hold each
    rollout's own later tokens in their first ``length`` positions. :meth:`tile_core` folds
    the suffix into the prefix instead of copying the whole cache ``copies`` times, so the
    planner's hundreds of candidate rollouts read one copy of the real history; a step
    writes its token into the suffix buffer in place, unless another state already wrote
    there (``filled``, shared by the states on one buffer, says how far it is written),
    in which case the buffer is copied first -- states stay values.
    """

    capacity = 16
    """Initial suffix positions (a planning horizon's worth; doubled when full)."""

    def __init__(self, norm: Normaliser, config: TransformerConfig) -> None:
        super().__init__(norm)
        w = config.hidden
        self.width, self.heads, self.context = w, config.heads, config.context
        self.embed = nn.Linear(norm.dim + norm.n_actions + 1, w)
        self.position = nn.Embedding(config.context, w)
        self.blocks = nn.ModuleList([_Block(w, config.heads) for _ in range(config.layers)])
        self.ln = nn.LayerNorm(w)
        self.delta_head = mlp([w, w, norm.dim])
        self.reward_head = mlp([w, w, int(norm.support.size)])

    def _tokens(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor) -> torch.Tensor:
        return self.embed(torch.cat([obs, actions, prev_rewards[..., None]], dim=-1))

    def _zeros(self, n: int, tokens: int) -> torch.Tensor:
        return torch.zeros(len(self.blocks), n, self.heads, tokens, self.width // self.heads)

    def initial_state(self, n: int) -> Core:
        return (self._zeros(n, 0), self._zeros(n, 0), self._zeros(n, self.capacity), self._zeros(n, self.capacity),
                torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long))

    def _fold(self, state: Core) -> tuple[torch.Tensor, torch.Tensor]:
        """The whole history of each rollout as a prefix ``(layers, n, heads, T + length, d)``."""
        pk, pv, sk, sv, length, _ = state
        n, tau = sk.shape[1], int(length[0])
        if tau == 0 and pk.shape[1] == n:
            return pk, pv
        g = n // pk.shape[1]
        return (torch.cat([pk.repeat_interleave(g, dim=1), sk[:, :, :, :tau]], dim=3),
                torch.cat([pv.repeat_interleave(g, dim=1), sv[:, :, :, :tau]], dim=3))

    def tile_core(self, state: Core, copies: int) -> Core:
        pk, pv, sk, _, length, _ = state
        if int(length[0]) > 0:
            pk, pv = self._fold(state)
        n = sk.shape[1] * copies
        return (pk, pv, self._zeros(n, self.capacity), self._zeros(n, self.capacity),
                torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long))

    def step(self, state: Core, obs: torch.Tensor, action: torch.Tensor, prev_reward: torch.Tensor
             ) -> tuple[Core, torch.Tensor, torch.Tensor]:
        pk, pv, sk, sv, length, filled = state
        if pk.shape[3] + int(length[0]) >= self.context:  # cap the history: fold, then drop the oldest token
            pk, pv = self._fold(state)
            pk, pv = pk[:, :, :, 1 - self.context:], pv[:, :, :, 1 - self.context:]
            sk, sv = self._zeros(sk.shape[1], self.capacity), self._zeros(sk.shape[1], self.capacity)
            length, filled = torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long)
        tau = int(length[0])
        if tau == sk.shape[3] or int(filled[0]) != tau:
            # Full, or another state has written position tau: continue on a copy of our part.
            grow = sk.shape[3] * 2 if tau == sk.shape[3] else sk.shape[3]
            new_k, new_v = self._zeros(sk.shape[1], grow), self._zeros(sk.shape[1], grow)
            new_k[:, :, :, :tau], new_v[:, :, :, :tau] = sk[:, :, :, :tau], sv[:, :, :, :tau]
            sk, sv, filled = new_k, new_v, torch.tensor([tau])
        pos = torch.full((obs.shape[0],), pk.shape[3] + tau, dtype=torch.long)
        x = self._tokens(obs, action, prev_reward) + self.position(pos)
        for i, block in enumerate(self.blocks):
            x = cast(_Block, block).step(x, pk[i], pv[i], sk[i], sv[i], tau)
        filled[0] = tau + 1
        h = self.ln(x)
        return (pk, pv, sk, sv, torch.tensor([tau + 1]), filled), self.delta_head(h), self.reward_head(h)

    def sequence(self, obs: torch.Tensor, actions: torch.Tensor, prev_rewards: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        t = obs.shape[1]
        if t > self.context:
            raise ConfigError(f"episodes of {t} steps exceed the context of {self.context} tokens", field="context")
        x = self._tokens(obs, actions, prev_rewards) + self.position(torch.arange(t))
        for block in self.blocks:
            x = block(x)
        h = self.ln(x)
        return self.delta_head(h), self.reward_head(h)


def train_transformer(dataset: Dataset, config: TransformerConfig | None = None, seed: int = 0,
                      progress: ProgressCallback = silent) -> SequenceWorldModel:
    """A causal Transformer over the history, trained teacher-forced on whole episodes."""
    cfg = config or TransformerConfig()
    return fit_sequence_net("transformer", lambda norm: TransformerNet(norm, cfg), dataset, cfg, seed, progress)
