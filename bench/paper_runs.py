"""The paper benchmark's runs: one function per kind of method, each returning a cell's result (a dict).

* :func:`run_proposed` -- discover memory units, fit the DBN, plan by value iteration (as
  ``service/demo.py``); optionally also through the CEM planner the baselines use.
* :func:`run_baseline_rules` -- train a world-model baseline (``model.baselines``) for each
  candidate reward weighting, keep, for each selection rule, the one that scores best on its own
  early-stopping episodes (average precision of the rewarded steps, macro-F1 of the most probable
  value, or planning success in validation episodes), plan with batched CEM, with and without the
  optimal path seeded; :func:`run_baseline` is its one-rule case.
* :func:`run_modelfree` -- RecurrentPPO (LSTM) or A2C in the MuJoCo task, evaluated at the
  step counts of the data sizes (one training run per task, layout and seed).

Test episodes start where :func:`simulator.rollout.run_policy` would start them for the
same seed (:func:`start_cells`), so every method meets the same start cells.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.paper_metrics import (
    SELECTIONS,
    average_precision,
    macro_f1,
    predicted_values,
    reward_table,
    success_summary,
)
from model.baselines import BatchCEM, TrainConfig, make_config, train_baseline
from model.baselines.common import SequenceWorldModel
from model.data import Dataset, load_dataset, save_dataset
from model.dbn import FitConfig, fit_dbn, split_episodes
from model.discovery import DiscoveryConfig, discover
from model.planning import CEMConfig, ValueIterationPlanner
from simulator.collect import collect_dataset
from simulator.rollout import run_policy
from simulator.scripted import ScriptedPolicy, shortest_plan
from simulator.tasks import get_task

REWARD_VALUES = (0.0, 1.0)
"""The reward values of both tasks; the table reports each."""


@dataclass(frozen=True)
class Setup:
    """What every run of one benchmark configuration shares."""

    test_episodes: int
    held_out_episodes: int
    max_epochs: int
    """Epoch budget of the DBN and of every baseline (early stopping as each does it, patience 10)."""
    cem: CEMConfig
    """The sampling planner of every world model (its seed is replaced by the cell's)."""
    weightings: tuple[float, ...]
    """Reward-weighting exponents tried for each baseline (``TrainConfig.reward_weighting``)."""
    selection: str = "average_precision"
    """What picks a baseline's weighting: on its early-stopping episodes, ``average_precision`` of the
    probability of the highest reward value (a planner ranks plans by expected reward) or
    ``macro_f1`` of the most probable value (the first runs'); or ``planning``: CEM's success in
    ``validation_episodes`` simulator episodes of their own seed (ties: average precision)."""
    validation_episodes: int = 20
    """Episodes planned per candidate weighting when ``selection`` is ``planning``."""
    oracle: bool = True
    """Also plan with the ground-truth optimal path among the candidates."""
    proposed_cem: bool = True
    """Also plan the DBN with CEM (the baselines' planner), besides value iteration."""
    batch: int = 50
    """Test episodes run in lockstep by the batched planner."""
    ppo: Mapping[str, Any] = field(default_factory=dict)
    """Overrides of the RecurrentPPO settings (:func:`ppo_settings`)."""
    a2c: Mapping[str, Any] = field(default_factory=dict)
    """Overrides of the A2C settings (:func:`a2c_settings`)."""
    discovery: Mapping[str, Any] = field(default_factory=dict)
    """Options of the proposed method's :class:`DiscoveryConfig` (the seed is the cell's)."""
    fit: Mapping[str, Any] = field(default_factory=dict)
    """Options of the proposed method's :class:`FitConfig` (``max_epochs`` and the seed are set here)."""
    baseline: Mapping[str, Any] = field(default_factory=dict)
    """Options of every world-model baseline's :class:`TrainConfig` (``max_epochs`` and ``reward_weighting``
    are set here)."""

    def __post_init__(self) -> None:
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, got {self.selection!r}")


def seeds_of(seed: int) -> dict[str, int]:
    """The streams of one benchmark seed: exploration data, held-out episodes, test episodes, and the
    simulator episodes that may choose a baseline's weighting (never the test episodes)."""
    return {"train": seed, "held_out": 100_000 + seed, "test": 200_000 + seed, "validation": 300_000 + seed}


# -- data ------------------------------------------------------------------------------------------
def _cache_name(task: str, layout: int, episodes: int | str, seed: int) -> str:
    return f"{task}-l{layout}-n{episodes}-s{seed}.npz"


def cached_sizes(cache: Path, task: str, layout: int, seed: int) -> list[int]:
    """The episode counts :func:`cached_dataset` has kept under ``cache`` for ``(task, layout, seed)``."""
    head, tail = _cache_name(task, layout, "*", seed).split("*")
    return sorted(int(p.name.removeprefix(head).removesuffix(tail)) for p in cache.glob(head + "*" + tail))


def cached_dataset(cache: Path, task: str, layout: int, episodes: int, seed: int) -> Dataset:
    """``collect_dataset(task, episodes, layout, seed)``, kept as NPZ under ``cache`` for restarts."""
    path = cache / _cache_name(task, layout, episodes, seed)
    if path.exists():
        return load_dataset(path)
    ds = collect_dataset(task, episodes, layout, seed)
    cache.mkdir(parents=True, exist_ok=True)
    save_dataset(ds, path)
    return ds


def prefix(dataset: Dataset, episodes: int) -> Dataset:
    """The first ``episodes`` episodes (collection is prefix-consistent: smaller sizes are nested in larger)."""
    return dataset.subset(np.arange(min(episodes, dataset.n_episodes)))


# -- rollouts --------------------------------------------------------------------------------------
def start_cells(task: str, layout: int, episodes: int, seed: int) -> list[tuple[int, int, int]]:
    """The start cells :func:`simulator.rollout.run_policy` draws for ``(task, layout, episodes, seed)``."""
    info = get_task(task)
    env_seq, _ = np.random.SeedSequence(seed).spawn(2)
    env = info.make(layout)
    try:
        cells = []
        for i in range(episodes):
            first = int(env_seq.generate_state(1)[0]) if i == 0 else None
            _, reset_info = env.reset(seed=first)
            cells.append(tuple(int(c) for c in reset_info["cell"]))
    finally:
        env.close()
    return cells  # type: ignore[return-value]


def run_lockstep(task: str, layout: int, make_controller: Callable[[int], Any], episodes: int, seed: int,
                 batch: int = 50) -> dict[str, Any]:
    """Run ``episodes`` test episodes, ``batch`` at a time in lockstep; the controller is made per batch.

    ``make_controller(B)`` returns an object with ``act(observations {attr: (B, dim)}, alive (B,)) -> (B,)``
    actions; episodes that ended keep their last observation and their actions are ignored.
    """
    info = get_task(task)
    starts = start_cells(task, layout, episodes, seed)
    successes: list[bool] = []
    lengths: list[int] = []
    for lo in range(0, episodes, batch):
        chunk = starts[lo:lo + batch]
        envs = [info.make(layout) for _ in chunk]
        try:
            obs = np.stack([env.reset(options={"start": c})[0] for env, c in zip(envs, chunk, strict=True)])
            controller = make_controller(len(chunk))
            alive = np.ones(len(chunk), dtype=bool)
            won = np.zeros(len(chunk), dtype=bool)
            steps = np.zeros(len(chunk), dtype=np.int64)
            while alive.any():
                actions = controller.act({info.attribute: obs.copy()}, alive.copy())
                for i in np.flatnonzero(alive):
                    o, _, terminated, truncated, step_info = envs[i].step(int(actions[i]))
                    obs[i] = o
                    steps[i] += 1
                    if terminated or truncated:
                        alive[i] = False
                        won[i] = bool(step_info["success"])
        finally:
            for env in envs:
                env.close()
        successes += won.tolist()
        lengths += steps.tolist()
    return success_summary(successes, lengths)


class OptimalPathGuide:
    """Proposes the ground-truth shortest plan from the true state (tracked as the scripted policy tracks it).

    ``plans`` memoises plans by true state ``(cell, hidden)``; guides of one task layout may share it.
    """

    def __init__(self, task: str, layout: int, plans: dict[Any, list[int]] | None = None) -> None:
        self.oracle = ScriptedPolicy(task, layout)
        self.plans = {} if plans is None else plans

    def reset(self) -> None:
        self.oracle.reset()

    def propose(self, observation: dict[str, np.ndarray]) -> list[list[int]]:
        state = self.oracle.observe(observation)  # the true state, without the policy's own search
        if state not in self.plans:
            self.plans[state] = shortest_plan(self.oracle.spec, self.oracle.shape, state)
        return [list(self.plans[state])]


def cem_success(model: Any, task: str, layout: int, setup: Setup, seed: int, test_seed: int,
                oracle: bool) -> dict[str, Any]:
    """Success of batched CEM over ``model`` on the test episodes (with the optimal path seeded if ``oracle``)."""
    config = CEMConfig(**{**setup.cem.__dict__, "seed": seed})

    plans: dict[Any, list[int]] = {}

    def make(b: int) -> BatchCEM:
        guides = [OptimalPathGuide(task, layout, plans) for _ in range(b)] if oracle else None
        controller = BatchCEM(model, config, guides)
        made.append(controller)
        return controller

    made: list[BatchCEM] = []
    started = time.perf_counter()
    summary = run_lockstep(task, layout, make, setup.test_episodes, test_seed, setup.batch)
    summary["seconds"] = time.perf_counter() - started
    if oracle:
        decisions = sum(c.decisions for c in made)
        summary["chose_optimal_path"] = sum(c.chose_guide for c in made) / decisions if decisions else None
    return summary


# -- the proposed method ---------------------------------------------------------------------------
def discovery_config(setup: Setup, seed: int) -> DiscoveryConfig:
    """The proposed method's discovery config in a cell of ``setup`` with ``seed``."""
    return DiscoveryConfig.from_json({**setup.discovery, "seed": seed})


def fit_config(setup: Setup, seed: int) -> FitConfig:
    """The proposed method's DBN fit config in a cell of ``setup`` with ``seed``."""
    return FitConfig.from_json({**setup.fit, "max_epochs": setup.max_epochs, "seed": seed})


def run_proposed(task: str, layout: int, train: Dataset, held_out: Dataset, setup: Setup, seed: int) -> dict:
    """Discover, fit, plan by value iteration (and CEM), test; reward recall / precision on ``held_out``."""
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    graph = discover(train, discovery_config(setup, seed))
    seconds["discover"] = time.perf_counter() - t
    t = time.perf_counter()
    model = fit_dbn(train, graph, fit_config(setup, seed))
    seconds["fit"] = time.perf_counter() - t
    preds = model.predict(list(held_out.episodes()))
    probs = np.concatenate([p.reward_probs for p in preds])
    support = model.reward_support or [0.0]
    table = reward_table(held_out.rewards, predicted_values(probs, support), REWARD_VALUES)
    t = time.perf_counter()
    policy = ValueIterationPlanner().plan(model)
    seconds["plan"] = time.perf_counter() - t
    t = time.perf_counter()
    rollout = run_policy(task, layout, policy, setup.test_episodes, seeds_of(seed)["test"])
    seconds["test"] = time.perf_counter() - t
    success = {"default": success_summary([e.success for e in rollout.episodes], [e.length for e in rollout.episodes])}
    if setup.proposed_cem:
        success["cem"] = cem_success(model, task, layout, setup, seed, seeds_of(seed)["test"], False)
    return {
        "steps": train.n_steps,
        "reward": table,
        "success": success,
        "train_seconds": seconds["discover"] + seconds["fit"],
        "seconds": seconds,
        "details": {
            "memory_units": [{"attribute": u.attribute, "center": list(u.center), "radius": u.radius}
                             for u in graph.memory_units],
            "reward_parents": list(graph.parents("reward")),
            "epochs": model.fit_report.epochs if model.fit_report else None,
        },
    }


# -- the world-model baselines ---------------------------------------------------------------------
def selection_scores(probs: np.ndarray, support: Sequence[float], rewards: np.ndarray) -> dict[str, float | None]:
    """Both scores a weighting can be chosen by, on one set of steps (``probs (N, K)`` over ``support``)."""
    top = int(np.argmax(np.asarray(support)))
    return {
        "macro_f1": macro_f1(reward_table(rewards, predicted_values(probs, support), REWARD_VALUES)),
        "average_precision": average_precision(probs[:, top], np.isclose(rewards, support[top])),
    }


def baseline_config(name: str, setup: Setup, q: float) -> TrainConfig:
    """Baseline ``name``'s training config in a cell of ``setup``, with reward weighting ``q``."""
    return make_config(name, **{**setup.baseline, "max_epochs": setup.max_epochs, "reward_weighting": q})


def selection_score(scores: Mapping[str, float | None], selection: str) -> tuple[float, ...]:
    """What ``selection`` ranks a candidate weighting by, from its validation ``scores`` (higher is better;
    a score of None ranks last): ``planning`` is the validation success, ties broken by average precision."""
    order = ("planning", "average_precision") if selection == "planning" else (selection,)
    return tuple(-math.inf if scores[k] is None else float(scores[k]) for k in order)  # type: ignore[arg-type]


def validation_scores(model: SequenceWorldModel, train: Dataset, seed: int) -> dict[str, float | None]:
    """:func:`selection_scores` on the early-stopping episodes ``model`` was trained with (all of ``train``
    if there were none)."""
    _, val_idx = split_episodes(train.n_episodes, model.config.validation_fraction, seed)
    check = train.subset(val_idx) if val_idx.size else train
    probs, _ = model.predict_dataset(check)
    return selection_scores(probs, model.reward_support, check.rewards)


def run_baseline(name: str, task: str, layout: int, train: Dataset, held_out: Dataset, setup: Setup,
                 seed: int) -> dict:
    """Train ``name`` per candidate weighting, keep the best (``setup.selection``) on its early-stopping
    episodes (the first on ties), test it."""
    return run_baseline_rules(name, task, layout, train, held_out, setup, seed, (setup.selection,))[setup.selection]


def run_baseline_rules(name: str, task: str, layout: int, train: Dataset, held_out: Dataset, setup: Setup,
                       seed: int, selections: Sequence[str]) -> dict[str, dict]:
    """The cell each rule of ``selections`` gives from one training of the candidates: ``{rule: cell}``.

    Every candidate weighting is trained once (and planned on the validation episodes if a rule is
    ``planning``); each rule keeps its best (the first on ties) and that model is tested. Training and
    planning are seeded apart from each other, so a rule's cell is the one a run of that rule alone
    gives. A model two rules choose is tested once: the later rule's cell is the earlier one's, marked
    ``"shared_test": earlier rule``.
    """
    if not selections or len(set(selections)) != len(selections):
        raise ValueError(f"selections must be distinct and at least one, got {list(selections)!r}")
    trials: list[dict[str, Any]] = []
    scored: list[tuple[dict[str, float | None], SequenceWorldModel]] = []
    for q in setup.weightings:
        config = baseline_config(name, setup, q)
        t = time.perf_counter()
        model = train_baseline(name, train, config, seed)
        seconds = time.perf_counter() - t
        scores = validation_scores(model, train, seed)
        trial: dict[str, Any] = {"reward_weighting": q}
        if "planning" in selections:
            planned = cem_success(model, task, layout, replace(setup, test_episodes=setup.validation_episodes),
                                  seed, seeds_of(seed)["validation"], False)
            scores["planning"] = planned["rate"]
            trial["validation_planning_seconds"] = planned["seconds"]
        trials.append({**trial, **{f"validation_{k}": v for k, v in scores.items()},
                       "train_seconds": seconds, "epochs": model.report.epochs if model.report else None,
                       "best_epoch": model.report.best_epoch if model.report else None})
        scored.append((scores, model))
    cells: dict[str, dict] = {}
    tested: dict[int, str] = {}  # candidate index -> the first rule that tested it
    for rule in selections:
        # max() keeps the first of equal scores: the first weighting on ties.
        best = max(range(len(scored)), key=lambda i: selection_score(scored[i][0], rule))
        if best in tested:
            cells[rule] = {**cells[tested[best]], "shared_test": tested[best]}
            continue
        tested[best] = rule
        cells[rule] = evaluate_choice(scored[best][1], task, layout, train, held_out, setup, seed, trials, trials[best])
    return cells


def evaluate_choice(model: SequenceWorldModel, task: str, layout: int, train: Dataset, held_out: Dataset,
                    setup: Setup, seed: int, trials: list[dict[str, Any]], chosen: dict[str, Any]) -> dict:
    """The cell of a chosen candidate: reward recall / precision on ``held_out``, CEM success (and with the
    optimal path if ``setup.oracle``) on the test episodes."""
    probs, _ = model.predict_dataset(held_out)
    table = reward_table(held_out.rewards, predicted_values(probs, model.reward_support), REWARD_VALUES)
    test_seed = seeds_of(seed)["test"]
    success = {"cem": cem_success(model, task, layout, setup, seed, test_seed, False)}
    if setup.oracle:
        success["cem_oracle"] = cem_success(model, task, layout, setup, seed, test_seed, True)
    return {
        "steps": train.n_steps,
        "reward": table,
        "success": success,
        "train_seconds": chosen["train_seconds"],
        "seconds": {"train_all_weightings": sum(t["train_seconds"] for t in trials),
                    **{f"test_{k}": v["seconds"] for k, v in success.items()}},
        "details": {"trials": trials, "config": model.config.to_json()},
    }


# -- model-free ------------------------------------------------------------------------------------
def ppo_settings(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The paper's PPO: dense 128 and 256, LSTM 256, lr 1e-4, 2 epochs, 4 minibatches, discount 0.99, 8 workers."""
    settings: dict[str, Any] = {"n_envs": 8, "n_steps": 128, "n_minibatches": 4, "n_epochs": 2,
                                "learning_rate": 1e-4, "gamma": 0.99, "dense": (128, 256), "lstm": 256}
    settings.update(overrides or {})
    return settings


def a2c_settings(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A2C "with the same setting as PPO" where it applies: dense 128 and 256, lr 1e-4, discount 0.99, 8 workers."""
    settings: dict[str, Any] = {"n_envs": 8, "n_steps": 5, "learning_rate": 1e-4, "gamma": 0.99,
                                "dense": (128, 256)}
    settings.update(overrides or {})
    return settings


class SB3Policy:
    """A Stable-Baselines3 model as a :class:`model.planning.Policy` (samples from its action distribution)."""

    def __init__(self, model: Any, attribute: str, recurrent: bool) -> None:
        self.model, self.attribute, self.recurrent = model, attribute, recurrent
        self._state: Any = None
        self._start = True

    def reset(self) -> None:
        self._state, self._start = None, True

    def act(self, observation: Mapping[str, np.ndarray]) -> int:
        obs = np.asarray(observation[self.attribute], dtype=np.float64)[None]
        if self.recurrent:
            action, self._state = self.model.predict(obs, state=self._state, episode_start=np.array([self._start]),
                                                     deterministic=False)
        else:
            action, _ = self.model.predict(obs, deterministic=False)
        self._start = False
        return int(np.asarray(action).reshape(-1)[0])


def run_modelfree(algo: str, task: str, layout: int, seed: int, checkpoints: Mapping[int, int], setup: Setup
                  ) -> dict[int, dict]:
    """Train ``algo`` (``ppo_lstm`` or ``a2c``) for ``max(checkpoints.values())`` steps; evaluate it when it has
    taken each checkpoint's steps (``{size: steps}``). Returns ``{size: cell result}``."""
    import gymnasium as gym
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import A2C
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    info = get_task(task)
    recurrent = algo == "ppo_lstm"
    settings = ppo_settings(setup.ppo) if recurrent else a2c_settings(setup.a2c)

    class Dense(BaseFeaturesExtractor):
        """The paper's input layers: dense 128 then 256 (ReLU), ahead of the LSTM."""

        def __init__(self, observation_space: gym.spaces.Box, sizes: Sequence[int] = (128, 256)) -> None:
            super().__init__(observation_space, features_dim=int(sizes[-1]))
            layers: list[torch.nn.Module] = []
            width = int(np.prod(observation_space.shape))
            for s in sizes:
                layers += [torch.nn.Linear(width, s), torch.nn.ReLU()]
                width = s
            self.net = torch.nn.Sequential(*layers)

        def forward(self, observations: torch.Tensor) -> torch.Tensor:
            return self.net(observations)  # type: ignore[no-any-return]

    venv = make_vec_env(info.env_id, n_envs=settings["n_envs"], seed=seed, env_kwargs={"layout": layout})
    extractor = {"features_extractor_class": Dense, "features_extractor_kwargs": {"sizes": tuple(settings["dense"])}}
    if recurrent:
        batch = settings["n_envs"] * settings["n_steps"] // settings["n_minibatches"]
        model: Any = RecurrentPPO(
            "MlpLstmPolicy", venv, learning_rate=settings["learning_rate"], gamma=settings["gamma"],
            n_steps=settings["n_steps"], batch_size=batch, n_epochs=settings["n_epochs"], seed=seed, device="cpu",
            policy_kwargs={**extractor, "net_arch": [], "lstm_hidden_size": settings["lstm"], "shared_lstm": True,
                           "enable_critic_lstm": False})
    else:
        model = A2C("MlpPolicy", venv, learning_rate=settings["learning_rate"], gamma=settings["gamma"],
                    n_steps=settings["n_steps"], seed=seed, device="cpu", policy_kwargs={**extractor, "net_arch": []})
    # Without a logger of its own, learn() makes an empty SB3-<time> folder in the temp dir per run.
    model.set_logger(Logger(folder=None, output_formats=[]))
    pending = sorted(checkpoints.items(), key=lambda kv: kv[1])
    results: dict[int, dict] = {}
    clock = {"train": 0.0, "since": time.perf_counter()}
    test_seed = seeds_of(seed)["test"]

    def evaluate(size: int, steps: int, taken: int) -> None:
        clock["train"] += time.perf_counter() - clock["since"]
        t = time.perf_counter()
        with torch.random.fork_rng(devices=[]):  # evaluation draws must not disturb training's
            torch.manual_seed(test_seed)
            rollout = run_policy(task, layout, SB3Policy(model, info.attribute, recurrent), setup.test_episodes,
                                 test_seed)
        results[size] = {
            "steps": steps,
            "steps_taken": taken,
            "reward": None,
            "success": {"default": success_summary([e.success for e in rollout.episodes],
                                                   [e.length for e in rollout.episodes])},
            "train_seconds": clock["train"],
            "seconds": {"test": time.perf_counter() - t},
            "details": {"algo": "RecurrentPPO" if recurrent else "A2C", "settings": dict(settings)},
        }
        clock["since"] = time.perf_counter()

    class Checkpoints(BaseCallback):
        def _on_step(self) -> bool:
            while pending and self.num_timesteps >= pending[0][1]:
                size, steps = pending.pop(0)
                evaluate(size, steps, int(self.num_timesteps))
            return bool(pending)

    total = max(checkpoints.values())
    model.learn(total_timesteps=total + settings["n_envs"], callback=Checkpoints())
    for size, steps in list(pending):  # learn() may stop a rollout short of the last step count
        evaluate(size, steps, int(model.num_timesteps))
    venv.close()
    return results
