"""CEM planning for history models: batched over episodes, optionally seeded with the optimal path.

The paper planned with the baselines "in a Monte Carlo tree search where the groundtruth
optimal path was always provided intentionally within the set of sampled paths".
:class:`GuidedCEMPolicy` is :class:`model.planning.CEMPolicy` whose candidate sequences,
at every CEM iteration of every decision, also hold the sequences a :class:`Guide`
proposes for the current observation (its ``extra_candidates`` hook). The model still has to *prefer* them: a
model that predicts no reward on the optimal path gains nothing from the help.

:class:`BatchCEM` is the same algorithm for ``B`` episodes run in lockstep: one model
call per imagined step covers every episode's ``samples`` candidates, which is what
makes testing recurrent and attention models on hundreds of episodes affordable.
Per episode it does what :class:`~model.planning.CEMPolicy` does (warm start from the
previous plan, the best sequence so far kept, elites refit with uniform smoothing);
only the random draws differ, as they come from one generator for the batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from model.planning import CEMConfig, CEMPolicy, WorldModel, imagined_returns


class Guide(Protocol):
    """Proposes action sequences from the real observations of an episode (e.g. an oracle's optimal path)."""

    def reset(self) -> None:
        """A new episode starts."""

    def propose(self, observation: dict[str, np.ndarray]) -> list[list[int]]:
        """Sequences to add to the candidates at this observation (any length; fitted to the horizon)."""
        ...


class BatchWorldModel(WorldModel, Protocol):
    """A world model that can also start ``n`` rollouts at ``n`` different observations."""

    def reset_batch(self, observations: Mapping[str, np.ndarray]) -> Any:
        """State of ``n`` rollouts starting episodes at ``observations`` (``{attr: (n, dim)}``)."""
        ...


def fit_horizon(sequence: list[int], horizon: int) -> np.ndarray:
    """``sequence`` cut to ``horizon`` steps, or padded by repeating its last action (its end is the goal)."""
    if not sequence:
        raise ValueError("an empty sequence cannot seed the planner")
    seq = list(sequence[:horizon])
    seq += [seq[-1]] * (horizon - len(seq))
    return np.asarray(seq, dtype=np.int64)


class GuidedCEMPolicy(CEMPolicy):
    """CEM-MPC whose candidates always include the guide's proposals (rows 2, 3, ... of every iteration)."""

    def __init__(self, model: WorldModel, config: CEMConfig, guide: Guide) -> None:
        super().__init__(model, config)
        self.guide = guide
        self.chose_guide = 0
        """Decisions whose executed sequence was one of the guide's proposals (this episode and earlier)."""
        self.decisions = 0
        self._proposals: list[np.ndarray] = []

    def reset(self) -> None:
        super().reset()
        self.guide.reset()

    def extra_candidates(self, observation: dict[str, np.ndarray]) -> list[np.ndarray]:
        self._proposals = [fit_horizon(s, self.config.horizon) for s in self.guide.propose(observation)]
        return self._proposals

    def act(self, observation: dict[str, np.ndarray]) -> int:
        action = super().act(observation)
        executed = self._plan
        assert executed is not None
        self.decisions += 1
        self.chose_guide += int(any(np.array_equal(executed, p) for p in self._proposals))
        return action


class BatchCEM:
    """CEM-MPC for ``B`` episodes in lockstep (episodes that ended keep being fed their last observation)."""

    def __init__(self, model: BatchWorldModel, config: CEMConfig, guides: Sequence[Guide] | None = None) -> None:
        self.model = model
        self.config = config
        self.guides = list(guides) if guides is not None else None
        self.rng = np.random.default_rng(config.seed)
        self._state: Any = None
        self._last: np.ndarray | None = None
        self._plan: np.ndarray | None = None
        self.decisions = 0
        """Decisions taken by episodes still running."""
        self.chose_guide = 0
        """Of those, decisions whose executed sequence was one of the guide's proposals."""

    @property
    def plan(self) -> np.ndarray | None:
        """The sequences ``(B, H)`` the last :meth:`act` chose (their first actions were returned)."""
        return None if self._plan is None else self._plan.copy()

    def reset(self) -> None:
        """New episodes start at the next :meth:`act`."""
        self._state, self._last, self._plan = None, None, None
        for guide in self.guides or []:
            guide.reset()

    def act(self, observations: Mapping[str, np.ndarray], alive: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(B,)`` for observations ``{attr: (B, dim)}``; ``alive`` marks the episodes still running."""
        cfg, model = self.config, self.model
        obs = {k: np.asarray(v, dtype=np.float64) for k, v in observations.items()}
        b = next(iter(obs.values())).shape[0]
        live = np.ones(b, dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
        if self.guides is not None and len(self.guides) != b:
            raise ValueError(f"{len(self.guides)} guides for {b} episodes")
        if self._state is None or self._last is None:
            self._state = model.reset_batch(obs)
        else:
            self._state = model.advance(self._state, self._last, obs)
        s, h, n_act = cfg.samples, cfg.horizon, model.n_actions
        proposals: list[list[np.ndarray]] = [[] for _ in range(b)]
        if self.guides is not None:
            for i in np.flatnonzero(live):
                single = {k: v[i] for k, v in obs.items()}
                proposals[i] = [fit_horizon(p, h) for p in self.guides[i].propose(single)][: max(0, s - 2)]
        probs = np.full((b, h, n_act), 1.0 / n_act)
        best_seq = np.zeros((b, h), dtype=np.int64)
        best_ret = np.full(b, -np.inf)
        rows = np.arange(b)
        for it in range(cfg.iterations):
            # Inverse-CDF draws: seqs[i, j, t] ~ probs[i, t].
            cdf = np.cumsum(probs, axis=2)
            u = self.rng.random((b, s, h))
            seqs = (u[..., None] > cdf[:, None, :, :n_act - 1]).sum(axis=3).astype(np.int64)
            if self._plan is not None:
                seqs[:, 0] = np.concatenate([self._plan[:, 1:], self._plan[:, -1:]], axis=1)
            if it > 0:
                seqs[:, 1 % s] = best_seq
            for row, props in enumerate(proposals):
                for j, p in enumerate(props):
                    seqs[row, 2 + j] = p
            returns = imagined_returns(model, model.tile(self._state, s), seqs.reshape(b * s, h), cfg.discount,
                                       cfg.terminal_on_reward).reshape(b, s)
            order = np.argsort(-returns, axis=1, kind="stable")
            top = returns[rows, order[:, 0]]
            better = top > best_ret
            best_ret = np.where(better, top, best_ret)
            best_seq[better] = seqs[rows[better], order[better, 0]]
            elite = np.take_along_axis(seqs, order[:, : cfg.elites, None], axis=1)  # (B, E, H)
            counts = (elite[..., None] == np.arange(n_act)).sum(axis=1)  # (B, H, A)
            probs = (1 - cfg.smoothing) * counts / cfg.elites + cfg.smoothing / n_act
        self.decisions += int(live.sum())
        self.chose_guide += sum(int(any(np.array_equal(best_seq[i], p) for p in proposals[i]))
                                for i in np.flatnonzero(live))
        self._plan = best_seq
        self._last = best_seq[:, 0].copy()
        return self._last.copy()
