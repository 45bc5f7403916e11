"""World-model baselines: they train and predict on tiny data, their step-wise and whole-sequence forms agree,
they are world models the CEM planner can roll out, and the batched / guided planners do what they say."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from model.baselines import (
    BASELINES,
    BatchCEM,
    ChiappaConfig,
    GuidedCEMPolicy,
    RecurrentConfig,
    TransformerConfig,
    fit_horizon,
    make_config,
    train_baseline,
)
from model.baselines.common import Sequences, class_weights
from model.baselines.recurrent import ChiappaNet
from model.errors import ConfigError
from model.planning import CEMConfig, CEMPlanner, StepPrediction
from model.planning_synthetic import run_grid_policy
from model.synthetic import GridTask, generate

TINY = {"hidden": 16, "max_epochs": 4, "patience": 4, "batch_episodes": 4}


def tiny_config(name: str, **extra: Any) -> Any:
    overrides = dict(TINY, **extra)
    if name == "transformer":
        overrides.setdefault("heads", 2)
    if name == "stacked_history":
        overrides.setdefault("window", 8)
    return make_config(name, **overrides)


@pytest.fixture(scope="module")
def data() -> Any:
    return generate(GridTask.painting(), 16, seed=3)


@pytest.fixture(scope="module")
def trained(data: Any) -> dict[str, Any]:
    return {name: train_baseline(name, data, tiny_config(name, reward_weighting=0.5), seed=1) for name in BASELINES}


@pytest.mark.parametrize("name", list(BASELINES))
def test_trains_and_predicts_on_tiny_data(name: str, trained: dict[str, Any], data: Any) -> None:
    model = trained[name]
    report = model.report
    assert report.epochs >= 2 and 1 <= report.best_epoch <= report.epochs
    assert report.train_loss[-1] < report.train_loss[0], "the training loss should go down"
    assert report.train_episodes + report.validation_episodes == data.n_episodes
    probs, nxt = model.predict_dataset(data)
    assert probs.shape == (data.n_steps, len(model.reward_support)) and nxt.shape == (data.n_steps, 3)
    assert np.all(np.isfinite(probs)) and np.all(np.isfinite(nxt))
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-6)
    evaluation = model.evaluate(data)
    assert set(evaluation.reward) == {"0.0", "1.0"} and evaluation.n_steps == data.n_steps
    assert np.isfinite(evaluation.observation_rmse)


def test_same_seed_same_model_and_the_split_is_the_dbns(data: Any) -> None:
    from model.dbn import split_episodes

    a = train_baseline("gru", data, tiny_config("gru"), seed=5)
    b = train_baseline("gru", data, tiny_config("gru"), seed=5)
    assert a.report.train_loss == b.report.train_loss
    np.testing.assert_array_equal(a.predict_dataset(data)[0], b.predict_dataset(data)[0])
    _, val = split_episodes(data.n_episodes, 0.2, 5)
    assert a.report.validation_episodes == val.size


def test_without_early_stopping_every_epoch_runs_and_the_last_weights_are_kept(data: Any) -> None:
    last = train_baseline("gru", data, tiny_config("gru", max_epochs=5, patience=1, early_stopping=False), seed=2)
    assert last.report.epochs == last.report.best_epoch == 5  # patience 1 would have stopped it otherwise
    # The same run with early stopping that never triggers: the same epochs, the best one's weights.
    best = train_baseline("gru", data, tiny_config("gru", max_epochs=5, patience=5), seed=2)
    assert best.report.train_loss == last.report.train_loss
    assert best.report.best_epoch == int(np.argmin(best.report.validation_loss)) + 1
    same = np.array_equal(last.predict_dataset(data)[0], best.predict_dataset(data)[0])
    assert same == (best.report.best_epoch == 5)


@pytest.mark.parametrize("name", list(BASELINES))
def test_step_by_step_equals_the_whole_sequence(name: str, trained: dict[str, Any], data: Any) -> None:
    """What planning computes one step at a time (with a tile half-way) is what training computed at once."""
    model = trained[name]
    seqs = Sequences.build(data, model.norm)
    with torch.no_grad():
        whole_delta, whole_logits = model.net.sequence(seqs.obs[:, :-1], seqs.actions, seqs.prev_rewards)
        state = model.net.initial_state(seqs.n)
        deltas, logits = [], []
        for t in range(seqs.actions.shape[1]):
            if t == 23:
                state = model.net.tile_core(state, 1)
            state, d, r = model.net.step(state, seqs.obs[:, t], seqs.actions[:, t], seqs.prev_rewards[:, t])
            deltas.append(d)
            logits.append(r)
    mask = seqs.mask
    torch.testing.assert_close(torch.stack(deltas, 1)[mask], whole_delta[mask], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.stack(logits, 1)[mask], whole_logits[mask], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("name", list(BASELINES))
def test_world_model_protocol(name: str, trained: dict[str, Any], data: Any) -> None:
    model = trained[name]
    ep = data.episode(0)
    state = model.reset({"tool": ep.observations["tool"][0]})
    for t in range(6):
        state = model.advance(state, np.array([ep.actions[t]]), {"tool": ep.observations["tool"][t + 1][None]})
    many = model.tile(state, 3)
    one = model.predict_step(state, np.array([4]))
    three = model.predict_step(many, np.array([1, 4, 0]))
    assert isinstance(three, StepPrediction)
    assert three.reward_probs.shape == (3, len(model.reward_support))
    assert three.next_observations["tool"].shape == (3, 3)
    np.testing.assert_allclose(three.reward_probs[1], one.reward_probs[0], atol=1e-6)
    np.testing.assert_allclose(three.next_observations["tool"][1], one.next_observations["tool"][0], atol=1e-6)
    # Branching: two different actions from one state, each advanced, match separate computations.
    left = model.advance(many, np.array([1, 4, 0]), three.next_observations)
    right = model.advance(many, np.array([2, 2, 2]), three.next_observations)
    again = model.advance(model.tile(state, 3), np.array([1, 4, 0]), three.next_observations)
    np.testing.assert_allclose(model.predict_step(left, np.array([3, 3, 3])).reward_probs,
                               model.predict_step(again, np.array([3, 3, 3])).reward_probs, atol=1e-6)
    assert model.predict_step(right, np.array([3, 3, 3])).reward_probs.shape == (3, len(model.reward_support))


@pytest.mark.parametrize("name", ["lstm", "transformer"])
def test_the_cem_planner_runs_a_baseline(name: str, trained: dict[str, Any]) -> None:
    task = GridTask.painting()
    policy = CEMPlanner(CEMConfig(horizon=4, samples=8, elites=2, iterations=1, seed=0)).plan(trained[name])
    result = run_grid_policy(replace(task, horizon=5), policy, 2, seed=0)
    assert result.episodes == 2 and all(1 <= n <= 5 for n in result.lengths)


def test_chiappa_feeds_back_its_own_predictions(data: Any) -> None:
    model = train_baseline("chiappa", data, tiny_config("chiappa"), seed=0)
    seqs = Sequences.build(data, model.norm)
    teacher = ChiappaNet(model.norm, ChiappaConfig(hidden=16, observe=5, imagine=0))
    teacher.load_state_dict(model.net.state_dict())
    with torch.no_grad():
        forced = model.net.sequence(seqs.obs[:, :-1], seqs.actions, seqs.prev_rewards)[0]
        same = teacher.training_outputs(seqs)[0]
        mixed = model.net.training_outputs(seqs)[0]
    torch.testing.assert_close(same, forced, atol=1e-5, rtol=1e-4)
    observe = model.config.observe
    torch.testing.assert_close(mixed[:, :observe], forced[:, :observe], atol=1e-5, rtol=1e-4)
    assert not torch.allclose(mixed[:, observe + 1:], forced[:, observe + 1:], atol=1e-4)


def test_class_weights_by_hand() -> None:
    index = np.array([0] * 90 + [1] * 10)
    np.testing.assert_allclose(class_weights(index, 2, 0.0), [1.0, 1.0])
    # w ~ (1/90, 1/10), scaled so that 90 w0 + 10 w1 = 100 -> (50/90, 5)
    np.testing.assert_allclose(class_weights(index, 2, 1.0), [50 / 90, 5.0])
    half = class_weights(index, 2, 0.5)
    assert half[1] / half[0] == pytest.approx(3.0) and 90 * half[0] + 10 * half[1] == pytest.approx(100)
    np.testing.assert_allclose(class_weights(np.zeros(5, dtype=int), 2, 1.0), [1.0, 1.0])


@pytest.mark.parametrize("cls, field, value", [
    (RecurrentConfig, "reward_weighting", 1.5), (RecurrentConfig, "max_epochs", 0),
    (TransformerConfig, "heads", 3), (ChiappaConfig, "observe", 0),
])
def test_configs_refuse_bad_values(cls: Any, field: str, value: Any) -> None:
    with pytest.raises(ConfigError) as err:
        cls(**{field: value})
    assert err.value.field == field


def test_unknown_baseline_and_field() -> None:
    with pytest.raises(ConfigError):
        make_config("nope")
    with pytest.raises(ConfigError):
        make_config("lstm", window=3)
    with pytest.raises(ConfigError):
        train_baseline("lstm", generate(GridTask.painting(), 2, seed=0), TransformerConfig())


class KeyModel:
    """A toy world model: reward 1 exactly when the imagined actions so far spell ``key``."""

    n_actions = 6

    def __init__(self, key: list[int]) -> None:
        self.key = key

    def reset(self, observation: Any, copies: int = 1) -> np.ndarray:
        return np.zeros((copies, 0), dtype=np.int64)

    def reset_batch(self, observations: Any) -> np.ndarray:
        return np.zeros((next(iter(observations.values())).shape[0], 0), dtype=np.int64)

    def tile(self, state: np.ndarray, copies: int) -> np.ndarray:
        return np.repeat(state, copies, axis=0)

    def predict_step(self, state: np.ndarray, actions: np.ndarray) -> StepPrediction:
        full = np.concatenate([state, actions[:, None]], axis=1)
        if full.shape[1] == len(self.key):
            hit = (full == np.asarray(self.key)).all(axis=1)
        else:
            hit = np.zeros(len(full), dtype=bool)
        probs = np.stack([1.0 - hit, hit.astype(float)], axis=1)
        return StepPrediction(np.array([0.0, 1.0]), probs, {"tool": np.zeros((len(full), 3))})

    def advance(self, state: np.ndarray, actions: np.ndarray, next_observations: Any) -> np.ndarray:
        return np.concatenate([state, np.asarray(actions).reshape(-1, 1)], axis=1)


class KeyGuide:
    def __init__(self, key: list[int]) -> None:
        self.key, self.resets = key, 0

    def reset(self) -> None:
        self.resets += 1

    def propose(self, observation: Any) -> list[list[int]]:
        return [self.key]


def test_the_guide_seeds_the_candidates() -> None:
    """A 5-step key among 6^5 sequences: 8 random samples miss it, the guided planner takes it."""
    key = [3, 1, 4, 1, 5]
    config = CEMConfig(horizon=5, samples=8, elites=2, iterations=1, seed=0)
    obs = {"tool": np.zeros(3)}
    plain = CEMPlanner(config).plan(KeyModel(key))
    plain.act(obs)
    assert plain._plan is not None and list(plain._plan) != key
    guide = KeyGuide(key)
    guided = GuidedCEMPolicy(KeyModel(key), config, guide)
    guided.reset()
    assert guided.act(obs) == key[0] and list(guided._plan) == key
    assert guided.chose_guide == 1 and guided.decisions == 1 and guide.resets == 1


def test_batch_cem_plans_each_episode() -> None:
    key = [2, 2, 5]
    config = CEMConfig(horizon=3, samples=6, elites=2, iterations=2, seed=1)
    guides = [KeyGuide(key), KeyGuide([0, 0, 0])]
    batch = BatchCEM(KeyModel(key), config, guides)
    batch.reset()
    actions = batch.act({"tool": np.zeros((2, 3))}, np.array([True, True]))
    assert actions.shape == (2,) and actions[0] == key[0]
    assert batch.decisions == 2 and batch.chose_guide == 1  # episode 0 took its proposal, episode 1's scores 0
    with pytest.raises(ValueError):
        batch.act({"tool": np.zeros((3, 3))})


def test_fit_horizon() -> None:
    assert fit_horizon([1, 2], 4).tolist() == [1, 2, 2, 2]
    assert fit_horizon([1, 2, 3, 4, 5], 3).tolist() == [1, 2, 3]
    with pytest.raises(ValueError):
        fit_horizon([], 3)


def test_held_out_rewards_the_model_never_saw() -> None:
    """Training data without a success: the model knows only reward 0, yet scores episodes that have one."""
    task = GridTask.painting()
    quiet = generate(task, 40, seed=0)
    idx = [i for i in range(quiet.n_episodes) if quiet.episode(i).rewards.max() == 0][:6]
    model = train_baseline("markov_mlp", quiet.subset(idx), tiny_config("markov_mlp"), seed=0)
    assert model.reward_support == [0.0]
    evaluation = model.evaluate(quiet)
    assert evaluation.reward["1.0"].n_true > 0 and evaluation.reward["1.0"].recall == 0.0
    assert evaluation.reward["1.0"].precision is None
