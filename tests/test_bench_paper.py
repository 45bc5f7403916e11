"""``bench/paper.py``: its metric code on hand-made cases, resuming, and its rollouts against the simulator's."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench import paper  # noqa: E402
from bench import paper_runs as runs  # noqa: E402
from bench.guard import DEFAULT_GUARDS, GUARDS  # noqa: E402
from bench.paper_metrics import (  # noqa: E402
    CellKey,
    CellStore,
    average_precision,
    cell_cpu,
    curves,
    first_reaching,
    macro_f1,
    mean_table,
    predicted_values,
    reward_table,
    success_summary,
)
from model.synthetic import GridTask, generate  # noqa: E402


def test_recall_precision_of_a_confusion_counted_by_hand() -> None:
    true = np.array([0, 0, 0, 1, 1, 0, 1, 0], dtype=float)
    pred = np.array([0, 1, 1, 1, 0, 0, 1, 0], dtype=float)
    # reward 1: 3 true, 4 predicted, 2 both -> recall 2/3, precision 2/4
    # reward 0: 5 true, 4 predicted, 3 both -> recall 3/5, precision 3/4
    table = reward_table(true, pred)
    assert table["1.0"]["recall"] == pytest.approx(2 / 3) and table["1.0"]["precision"] == pytest.approx(0.5)
    assert table["0.0"]["recall"] == pytest.approx(0.6) and table["0.0"]["precision"] == pytest.approx(0.75)
    assert (table["1.0"]["n_true"], table["1.0"]["n_predicted"], table["1.0"]["n_correct"]) == (3, 4, 2)
    # A model that never predicts 1: recall 0, precision undefined.
    never = reward_table(true, np.zeros(8))
    assert never["1.0"]["recall"] == 0.0 and never["1.0"]["precision"] is None
    assert never["0.0"]["recall"] == 1.0 and never["0.0"]["precision"] == pytest.approx(5 / 8)
    # F1: reward 1 -> 2 (1/2)(2/3) / (7/6) = 4/7; reward 0 -> 2 (3/4)(3/5) / (27/20) = 2/3
    assert macro_f1(table) == pytest.approx((4 / 7 + 2 / 3) / 2)
    assert macro_f1(never) == pytest.approx((0 + 2 * (5 / 8) / (1 + 5 / 8)) / 2)


def test_average_precision_by_hand_and_against_brute_force() -> None:
    # ranks 1..4 hold positive, negative, positive, negative:
    # precision at the two hits 1/1 and 2/3, each a rise of 1/2 in recall
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0])) == pytest.approx(5 / 6)
    # a tie enters as one threshold: precision 1/2 at recall 1
    assert average_precision(np.array([0.5, 0.5]), np.array([1, 0])) == pytest.approx(0.5)
    assert average_precision(np.array([0.5, 0.5]), np.array([0, 1])) == pytest.approx(0.5)
    assert average_precision(np.array([0.2, 0.1]), np.array([1, 0])) == 1.0
    assert average_precision(np.array([0.2, 0.1]), np.array([0, 0])) is None
    with pytest.raises(ValueError):
        average_precision(np.zeros(3), np.zeros(2))
    rng = np.random.default_rng(0)
    for _ in range(20):  # brute force: every distinct score as a threshold
        scores = rng.integers(0, 6, size=30).astype(float)
        positive = rng.random(30) < 0.3
        if not positive.any():
            continue
        total, previous_recall = 0.0, 0.0
        for threshold in sorted(set(scores), reverse=True):
            chosen = scores >= threshold
            recall = (chosen & positive).sum() / positive.sum()
            total += (recall - previous_recall) * (chosen & positive).sum() / chosen.sum()
            previous_recall = recall
        assert average_precision(scores, positive) == pytest.approx(total)


def test_predicted_values_take_the_most_probable_reward() -> None:
    probs = np.array([[0.9, 0.1], [0.4, 0.6], [0.5, 0.5]])
    assert predicted_values(probs, [0.0, 1.0]).tolist() == [0.0, 1.0, 0.0]
    with pytest.raises(ValueError):
        predicted_values(probs, [0.0])


def test_success_summary() -> None:
    s = success_summary([True, False, True, True], [5, 100, 7, 8])
    assert s == {"episodes": 4, "successes": 3, "rate": 0.75, "mean_length": 30.0}
    with pytest.raises(ValueError):
        success_summary([True], [1, 2])


def cell(method: str, layout: int, size: int, seed: int, rate: float, steps: int, variant: str = "default",
         reward: dict | None = None) -> dict[str, Any]:
    return {"method": method, "task": "painting", "layout": layout, "size": size, "seed": seed, "steps": steps,
            "success": {variant: {"rate": rate}}, "reward": reward}


def test_curves_average_layouts_then_seeds() -> None:
    cells = [
        # size 50: seed 0 layouts (0.2, 0.4) -> 0.3; seed 1 layouts (0.5, 0.7) -> 0.6; mean 0.45, std 0.15
        cell("a", 0, 50, 0, 0.2, 4000), cell("a", 1, 50, 0, 0.4, 5000),
        cell("a", 0, 50, 1, 0.5, 4200), cell("a", 1, 50, 1, 0.7, 4800),
        # size 100: everyone at 0.95 or 1 -> mean 0.975 reaches 95 %
        cell("a", 0, 100, 0, 1.0, 9000), cell("a", 1, 100, 0, 0.9, 9400),
        cell("a", 0, 100, 1, 1.0, 9100), cell("a", 1, 100, 1, 1.0, 9500),
        cell("b", 0, 50, 0, 0.1, 4000, "cem"), cell("b", 0, 100, 0, 0.94, 9000, "cem"),
    ]
    out = curves(cells)["painting"]
    a50, a100 = out["a"]
    assert a50["mean"] == pytest.approx(0.45) and a50["std"] == pytest.approx(0.15)
    assert a50["steps"] == pytest.approx(4500) and a50["seeds"] == 2 and a50["layouts"] == 2
    assert a100["mean"] == pytest.approx(0.975)
    assert first_reaching(out["a"]) == pytest.approx(9250)
    assert first_reaching(out["b+cem"]) is None  # 0.94 < 0.95
    assert first_reaching(out["b+cem"], threshold=0.9) == pytest.approx(9000)


def test_mean_table_pools_the_counts() -> None:
    one = {"1.0": {"n_true": 2, "n_predicted": 0, "n_correct": 0}}
    two = {"1.0": {"n_true": 8, "n_predicted": 10, "n_correct": 6}}
    table = mean_table([cell("m", 0, 50, 0, 0, 1, reward=one), cell("m", 1, 50, 0, 0, 1, reward=two)])
    row = table["painting"]["m"][50]["1.0"]
    assert row["recall"] == pytest.approx(6 / 10) and row["precision"] == pytest.approx(6 / 10)
    assert row["cells"] == 2


def test_store_writes_whole_files(tmp_path: Path) -> None:
    store = CellStore(tmp_path)
    key = CellKey("lstm", "tire", 3, 200, 1)
    assert not store.done(key)
    store.write(key, {"steps": np.int64(7), "success": {"cem": {"rate": np.float64(0.5)}}})
    assert store.done(key) and store.read(key)["steps"] == 7 and store.read(key)["layout"] == 3
    assert [p.name for p in (tmp_path / "cells").iterdir()] == [key.filename]


def fake_result(steps: int) -> dict[str, Any]:
    return {"steps": steps, "reward": reward_table(np.array([0.0, 1.0]), np.array([0.0, 1.0])),
            "success": {"default": {"rate": 1.0}}, "train_seconds": 0.0}


def test_resume_skips_finished_cells(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple] = []
    monkeypatch.setattr(runs, "cached_dataset",
                        lambda cache, task, layout, n, seed: generate(GridTask.painting(), n, seed=seed))
    monkeypatch.setattr(runs, "run_proposed", lambda task, layout, train, held, setup, seed: (
        calls.append(("proposed", layout, train.n_episodes, seed)) or fake_result(train.n_steps)))
    monkeypatch.setattr(runs, "run_baseline_rules", lambda name, task, layout, train, held, setup, seed, rules: (
        calls.append((name, layout, train.n_episodes, seed)) or {rule: fake_result(train.n_steps) for rule in rules}))
    monkeypatch.setattr(runs, "run_modelfree", lambda algo, task, layout, seed, checkpoints, setup: (
        calls.append((algo, layout, tuple(sorted(checkpoints)), seed))
        or {n: fake_result(s) for n, s in checkpoints.items()}))
    config = paper.PaperConfig(tasks=("painting",), layouts=(0, 1), sizes=(3, 5), seeds=(0,), test_episodes=2,
                               held_out_episodes=2, methods=("proposed", "lstm", "a2c"))
    assert paper.run_grid(config, tmp_path) == {"run": 12, "skipped": 0}
    assert ("proposed", 1, 5, 0) in calls and ("a2c", 0, (3, 5), 0) in calls and len(calls) == 10
    calls.clear()
    assert paper.run_grid(config, tmp_path) == {"run": 0, "skipped": 12}
    assert calls == []
    # Lose two cells: only those run again (the model-free run only for its missing size).
    store = CellStore(tmp_path)
    store.path(CellKey("lstm", "painting", 1, 5, 0)).unlink()
    store.path(CellKey("a2c", "painting", 0, 3, 0)).unlink()
    assert paper.run_grid(config, tmp_path) == {"run": 2, "skipped": 10}
    assert sorted(calls) == [("a2c", 0, (3,), 0), ("lstm", 1, 5, 0)]
    # Every cell names the CPU it ran on; one written before cells did counts as unrecorded.
    legacy = store.read(CellKey("proposed", "painting", 0, 3, 0))
    assert legacy.pop("cpu") == paper.cpu_name() and legacy.pop("cpu_id") == paper.cpu_id()
    store.write(CellKey("proposed", "painting", 0, 3, 0), legacy)
    summary = paper.aggregate(config, tmp_path)
    assert summary["cells"] == {"expected": 12, "found": 12}
    this_cpu = cell_cpu(paper.cpu_record())
    assert summary["cell_cpus"] == {this_cpu: 11, "unrecorded": 1}
    assert summary["first_95"]["painting"]["proposed"] is not None
    text = paper.markdown(summary)
    assert "| painting r=1 | 1.00 / 1.00 | 1.00 / 1.00 |" in text
    assert "| painting | proposed | " in text
    # The report of a summary read back from its JSON (sizes become string keys) is the same report.
    assert paper.markdown(json.loads(json.dumps(summary))) == text
    assert f"Cells by CPU: {this_cpu} 11; unrecorded 1." in text
    written = paper.plot(summary, lambda task: tmp_path / f"{task}.png")
    assert Path(written[0]).read_bytes()[:4] == b"\x89PNG"


def test_a_model_free_run_reports_no_reward_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runs, "run_modelfree", lambda algo, task, layout, seed, checkpoints, setup: (
        {n: fake_result(s) for n, s in checkpoints.items()}))
    config = paper.PaperConfig(tasks=("painting",), layouts=(0,), sizes=(3,), seeds=(0,), test_episodes=2,
                               held_out_episodes=2, methods=("a2c",))
    assert paper.run_grid(config, tmp_path) == {"run": 1, "skipped": 0}
    text = paper.markdown(paper.aggregate(config, tmp_path))
    assert "None: the model-free methods of this run predict no rewards." in text
    assert "| task, reward |" not in text and "| painting r=1 |" not in text
    assert "| A2C | 1.00 (" in text


class StandInBaseline:
    """A trained baseline of weighting q on the early-stopping episodes: q = 0 never puts reward 1 above 1/2
    and ranks one rewarded step first; q > 0 ranks every rewarded step first but puts 1 above 1/2 everywhere."""

    reward_support = [0.0, 1.0]
    report = None

    def __init__(self, q: float) -> None:
        self.config = runs.make_config("gru", max_epochs=1, reward_weighting=q)

    def predict_dataset(self, ds: Any) -> tuple[np.ndarray, None]:
        positive = ds.rewards == 1.0
        if self.config.reward_weighting == 0.0:
            p1 = np.full(positive.size, 0.1)
            p1[np.flatnonzero(positive)[:1]] = 0.3
        else:
            p1 = np.where(positive, 0.95, 0.6)
        return np.stack([1 - p1, p1], axis=1), None


def stand_in_baselines(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, int, int]]:
    """Stand-in training (:class:`StandInBaseline`) and planning (q = 0 succeeds in half the episodes,
    others in a quarter); returns the list the planner appends ``(q, episodes, episode seed)`` to."""
    monkeypatch.setattr(runs, "train_baseline", lambda name, train, cfg, seed: StandInBaseline(cfg.reward_weighting))
    planned: list[tuple[float, int, int]] = []

    def planner(model, task, layout, setup, seed, episode_seed, oracle):
        planned.append((model.config.reward_weighting, setup.test_episodes, episode_seed))
        return {"rate": 0.5 if model.config.reward_weighting == 0.0 else 0.25, "seconds": 0.0}

    monkeypatch.setattr(runs, "cem_success", planner)
    return planned


@pytest.mark.parametrize(("selection", "chosen"), [("average_precision", 1.0), ("macro_f1", 0.0), ("planning", 0.0)])
def test_a_baseline_weighting_is_chosen_by_the_selection_score(selection, chosen, monkeypatch) -> None:
    """Stand-in models on the early-stopping episodes (P rewarded steps, N others). q = 0 never puts
    reward 1 above 1/2 and ranks one rewarded step first, the rest tied with every other step:
    macro-F1 N / (2N + P), average precision 1/P + (P - 1)/(N + P). q = 1 ranks every rewarded
    step first but puts 1 above 1/2 everywhere: macro-F1 P / (N + 2P), average precision 1.
    Planned in the simulator (a stand-in planner), q = 0 succeeds more often."""
    data = generate(GridTask.painting(), 40, seed=0)
    config = runs.make_config("gru", max_epochs=1)
    _, val_idx = runs.split_episodes(data.n_episodes, config.validation_fraction, 0)
    rewards = data.subset(val_idx).rewards
    n_pos, n_neg = int((rewards == 1).sum()), int((rewards != 1).sum())
    assert n_pos >= 2 and n_neg > n_pos

    planned = stand_in_baselines(monkeypatch)
    setup = runs.Setup(test_episodes=7, held_out_episodes=1, max_epochs=1, cem=paper.CEMConfig(),
                       weightings=(0.0, 1.0), selection=selection, validation_episodes=3, oracle=False)
    result = runs.run_baseline("gru", "painting", 0, data, data, setup, 0)
    trials = {t["reward_weighting"]: t for t in result["details"]["trials"]}
    validation_seed, test_seed = runs.seeds_of(0)["validation"], runs.seeds_of(0)["test"]
    if selection == "planning":  # each candidate planned on 3 validation episodes, then the chosen one tested
        assert planned == [(0.0, 3, validation_seed), (1.0, 3, validation_seed), (0.0, 7, test_seed)]
        assert (trials[0.0]["validation_planning"], trials[1.0]["validation_planning"]) == (0.5, 0.25)
    else:
        assert planned == [(chosen, 7, test_seed)]
    assert trials[0.0]["validation_macro_f1"] == pytest.approx(n_neg / (2 * n_neg + n_pos))
    assert trials[1.0]["validation_macro_f1"] == pytest.approx(n_pos / (n_neg + 2 * n_pos))
    assert trials[0.0]["validation_average_precision"] == pytest.approx(1 / n_pos + (n_pos - 1) / (n_neg + n_pos))
    assert trials[1.0]["validation_average_precision"] == 1.0
    assert result["details"]["config"]["reward_weighting"] == chosen


def test_rules_share_one_training_and_each_gets_the_cell_a_run_of_it_alone_gives(monkeypatch) -> None:
    data = generate(GridTask.painting(), 40, seed=0)
    planned = stand_in_baselines(monkeypatch)

    def setup(selection: str) -> runs.Setup:
        return runs.Setup(test_episodes=7, held_out_episodes=1, max_epochs=1, cem=paper.CEMConfig(),
                          weightings=(0.0, 1.0), selection=selection, validation_episodes=3, oracle=False)

    rules = ("planning", "average_precision", "macro_f1")  # choose q = 0, 1 and 0 (the test above)
    cells = runs.run_baseline_rules("gru", "painting", 0, data, data, setup("planning"), 0, rules)
    validation_seed, test_seed = runs.seeds_of(0)["validation"], runs.seeds_of(0)["test"]
    # Each candidate planned once on the validation episodes; q = 0 and q = 1 tested once each.
    assert planned == [(0.0, 3, validation_seed), (1.0, 3, validation_seed), (0.0, 7, test_seed), (1.0, 7, test_seed)]
    assert cells["macro_f1"]["shared_test"] == "planning"
    assert "shared_test" not in cells["planning"] and "shared_test" not in cells["average_precision"]

    def scores(cell: dict[str, Any]) -> list[dict[str, Any]]:
        return [{k: v for k, v in t.items() if "planning" not in k and k != "train_seconds"}
                for t in cell["details"]["trials"]]

    for rule in rules:
        alone = runs.run_baseline("gru", "painting", 0, data, data, setup(rule), 0)
        got = cells[rule]
        assert got["details"]["config"] == alone["details"]["config"]
        assert (got["success"], got["reward"], got["steps"]) == (alone["success"], alone["reward"], alone["steps"])
        assert scores(got) == scores(alone)
    with pytest.raises(ValueError, match="distinct"):
        runs.run_baseline_rules("gru", "painting", 0, data, data, setup("planning"), 0, ("planning", "planning"))


def test_a_run_also_writes_another_rules_cells_and_resumes_either(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(runs, "cached_dataset",
                        lambda cache, task, layout, n, seed: generate(GridTask.painting(), n, seed=seed))
    planned = stand_in_baselines(monkeypatch)
    primary, other = tmp_path / "planning", tmp_path / "ap"
    argv = ["--out", str(primary), "--plots", str(tmp_path), "--tasks", "painting", "--layouts", "0", "--sizes", "40",
            "--seeds", "0", "--methods", "gru", "--test-episodes", "7", "--held-out-episodes", "3",
            "--weightings", "0", "1", "--selection", "planning", "--validation-episodes", "3",
            "--also-selection", f"average_precision={other}"]
    assert paper.main(argv) == 0
    key = CellKey("gru", "painting", 0, 40, 0)
    chosen = {d.name: CellStore(d).read(key)["details"]["config"]["reward_weighting"] for d in (primary, other)}
    assert chosen == {"planning": 0.0, "ap": 1.0}
    assert json.loads((other / "config.json").read_text())["selection"] == "average_precision"
    assert json.loads((primary / "config.json").read_text())["selection"] == "planning"
    summary = json.loads((tmp_path / "ap.json").read_text())
    assert summary["cells"] == {"expected": 1, "found": 1} and summary["run"]["also_of"] == str(primary)
    assert json.loads((tmp_path / "planning.json").read_text())["run"]["also_selection"] == {
        "average_precision": str(other)}
    # Nothing missing: nothing trained or planned. A cell lost from the other directory alone is
    # made again there; the primary cell is left as it was.
    planned.clear()
    assert paper.main(argv) == 0 and planned == []
    kept = CellStore(primary).path(key).read_bytes()
    lost = CellStore(other).read(key)
    CellStore(other).path(key).unlink()
    assert paper.main(argv) == 0 and planned
    again = CellStore(other).read(key)
    assert CellStore(primary).path(key).read_bytes() == kept
    assert (again["success"], again["reward"]) == (lost["success"], lost["reward"])


@pytest.mark.parametrize(("extra", "message"), [
    (["--also-selection", "average_precision"], "is not RULE=DIR"),
    (["--also-selection", "best=elsewhere"], "is not one of"),
    (["--also-selection", "planning=elsewhere"], "already this run's selection"),
    (["--also-selection", "macro_f1=a", "--also-selection", "macro_f1=b"], "given twice"),
    (["--also-selection", "macro_f1=here"], "already this run's --out"),
    (["--also-selection", "macro_f1=a", "--also-selection", "average_precision=a"], "another rule's"),
    (["--also-selection", "macro_f1=a", "--methods", "gru", "proposed"], "only world-model baselines"),
])
def test_an_also_selection_that_cannot_be_run_is_a_usage_error(extra, message, capsys) -> None:
    argv = ["--out", "here", "--methods", "gru", "--selection", "planning"]
    with pytest.raises(SystemExit):
        paper.parse([*argv, *extra])
    assert message in capsys.readouterr().err


def test_an_unknown_selection_is_refused() -> None:
    with pytest.raises(ValueError, match="selection must be one of"):
        runs.Setup(test_episodes=1, held_out_episodes=1, max_epochs=1, cem=paper.CEMConfig(), weightings=(1.0,),
                   selection="best")


def test_a_directory_keeps_one_configuration(tmp_path: Path) -> None:
    paper.check_directory(paper.QUICK, tmp_path)
    paper.check_directory(paper.QUICK, tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["sizes"] == list(paper.QUICK.sizes)
    with pytest.raises(SystemExit, match="another configuration"):
        paper.check_directory(paper.FULL, tmp_path)


def test_a_directory_of_the_first_runs_resumes_with_their_selection(tmp_path: Path) -> None:
    doc = paper.FULL.to_json()
    del doc["selection"]  # written before the option existed: those runs chose by macro-F1
    (tmp_path / "config.json").write_text(json.dumps(doc))
    paper.check_directory(dataclasses.replace(paper.FULL, selection="macro_f1"), tmp_path)
    with pytest.raises(SystemExit, match="differs in selection"):
        paper.check_directory(paper.FULL, tmp_path)


def test_runs_of_other_seeds_and_methods_merge_into_one_grid(tmp_path: Path) -> None:
    from bench import paper_merge

    base = dataclasses.replace(paper.FULL, tasks=("painting",), layouts=(0,), sizes=(3,), test_episodes=2)
    first = dataclasses.replace(base, seeds=(0,), methods=("proposed", "gru"))
    second = dataclasses.replace(base, seeds=(1,), methods=("gru",))
    # Two machines of one CPU name but other families (as two "AMD EPYC" sessions were): counted apart.
    for name, config, rates, cpu_id in (("a", first, {"proposed": 1.0, "gru": 0.5}, "family 25 model 17 stepping 0"),
                                        ("b", second, {"gru": 0.25}, "family 26 model 2 stepping 1")):
        paper.check_directory(config, tmp_path / name)
        for method, rate in rates.items():
            CellStore(tmp_path / name).write(CellKey(method, "painting", 0, 3, config.seeds[0]),
                                             {**fake_result(300), "success": {"cem": {"rate": rate}},
                                              "cpu": "AMD EPYC", "cpu_id": cpu_id})
        (tmp_path / f"{name}.json").write_text(json.dumps({"machine": {"cpu": f"cpu of {name}"}, "run": {}}))
    out = tmp_path / "merged"
    paper_merge.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out), "--methods", "gru",
                      "--plots", str(tmp_path / "img")])
    summary = json.loads((tmp_path / "merged.json").read_text())
    assert summary["cells"] == {"expected": 2, "found": 2}
    assert list(summary["curves"]["painting"]) == ["gru+cem"]
    (point,) = summary["curves"]["painting"]["gru+cem"]
    assert (point["mean"], point["seeds"]) == (pytest.approx(0.375), 2)
    assert summary["cell_cpus"] == {"AMD EPYC (family 25 model 17 stepping 0)": 1,
                                    "AMD EPYC (family 26 model 2 stepping 1)": 1}
    assert summary["machines"] == [{"cpu": "cpu of a"}, {"cpu": "cpu of b"}]
    # A merge merges again: its runs and machines are those it lists.
    paper_merge.main([str(out), str(tmp_path / "a"), "--out", str(tmp_path / "again"),
                      "--plots", str(tmp_path / "img")])
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["cells"] == {"expected": 4, "found": 3}  # a's proposed cell; the merge kept gru only
    assert again["machines"] == [{"cpu": "cpu of a"}, {"cpu": "cpu of b"}, {"cpu": "cpu of a"}]
    assert sorted(p.name for p in (out / "cells").iterdir()) == [
        "gru__painting__l0__n3__s0.json", "gru__painting__l0__n3__s1.json"]
    assert json.loads((out / "config.json").read_text())["seeds"] == [0, 1]
    # --methods takes every word after it: a run written there is refused, not merged as a method.
    with pytest.raises(SystemExit) as refused:
        paper_merge.main(["--out", str(tmp_path / "bad"), "--methods", "gru", str(tmp_path / "a")])
    assert refused.value.code == 2 and not (tmp_path / "bad").exists()
    paper.check_directory(dataclasses.replace(base, test_episodes=5, seeds=(2,)), tmp_path / "c")
    with pytest.raises(SystemExit, match="not one configuration"):
        paper_merge.main([str(tmp_path / "a"), str(tmp_path / "c"), "--out", str(tmp_path / "bad")])
    # With one weighting there is nothing to select: runs that would select differently merge.
    one = dataclasses.replace(base, weightings=(1.0,), methods=("gru",))
    paper.check_directory(dataclasses.replace(one, seeds=(0,), selection="macro_f1"), tmp_path / "d")
    paper.check_directory(dataclasses.replace(one, seeds=(1,)), tmp_path / "e")
    paper_merge.main([str(tmp_path / "d"), str(tmp_path / "e"), "--out", str(tmp_path / "de"),
                      "--plots", str(tmp_path / "img")])
    assert json.loads((tmp_path / "de" / "config.json").read_text())["seeds"] == [0, 1]
    paper.check_directory(dataclasses.replace(base, seeds=(1,), selection="macro_f1"), tmp_path / "f")
    with pytest.raises(SystemExit, match="differs from .* in selection"):
        paper_merge.main([str(tmp_path / "a"), str(tmp_path / "f"), "--out", str(tmp_path / "bad")])


def test_discovery_options_reach_the_proposed_method(monkeypatch: pytest.MonkeyPatch) -> None:
    config, *_ = paper.parse(["--quick", "--discovery", '{"guard": "crossfit", "guard_folds": 3}'])
    assert config.discovery == {"guard": "crossfit", "guard_folds": 3}
    seen = []

    class Stop(Exception):
        pass

    def discover(train, discovery_config):
        seen.append(discovery_config)
        raise Stop

    monkeypatch.setattr(runs, "discover", discover)
    with pytest.raises(Stop):
        runs.run_proposed("painting", 0, None, None, paper.setup_of(config), seed=5)  # type: ignore[arg-type]
    assert (seen[0].guard, seen[0].guard_folds, seen[0].seed) == ("crossfit", 3, 5)
    for bad in ('{"guard": "sometimes"}', '{"seed": 1}'):  # the seed is the cell's, not silently replaced
        with pytest.raises(SystemExit):
            paper.parse(["--discovery", bad])


def test_fit_options_reach_the_proposed_method(monkeypatch: pytest.MonkeyPatch) -> None:
    config, *_ = paper.parse(["--quick", "--max-epochs", "7", "--fit", '{"reward_early_stopping": false}'])
    assert config.fit == {"reward_early_stopping": False}
    seen = []

    class Stop(Exception):
        pass

    def fit_dbn(train, graph, fit_config):
        seen.append(fit_config)
        raise Stop

    monkeypatch.setattr(runs, "discover", lambda train, discovery_config: None)
    monkeypatch.setattr(runs, "fit_dbn", fit_dbn)
    with pytest.raises(Stop):
        runs.run_proposed("painting", 0, None, None, paper.setup_of(config), seed=5)  # type: ignore[arg-type]
    assert (seen[0].reward_early_stopping, seen[0].max_epochs, seen[0].seed) == (False, 7, 5)
    for bad in ('{"patience_of_job": 3}', '{"seed": 1}', '{"max_epochs": 9}'):
        with pytest.raises(SystemExit):
            paper.parse(["--fit", bad])


def test_baseline_options_reach_every_world_model_baseline(monkeypatch: pytest.MonkeyPatch) -> None:
    config, *_ = paper.parse(["--quick", "--max-epochs", "7", "--weightings", "0.5",
                              "--baseline", '{"early_stopping": false, "patience": 3}'])
    assert config.baseline == {"early_stopping": False, "patience": 3}
    seen = []

    class Stop(Exception):
        pass

    def train_baseline(name, train, train_config, seed):
        seen.append((name, train_config))
        raise Stop

    monkeypatch.setattr(runs, "train_baseline", train_baseline)
    for name in ("gru", "transformer"):
        with pytest.raises(Stop):
            runs.run_baseline(name, "painting", 0, None, None, paper.setup_of(config), seed=5)  # type: ignore[arg-type]
    assert [name for name, _ in seen] == ["gru", "transformer"]
    for _, train_config in seen:
        assert (train_config.early_stopping, train_config.patience) == (False, 3)
        assert (train_config.max_epochs, train_config.reward_weighting) == (7, 0.5)
    assert type(seen[1][1]).__name__ == "TransformerConfig"
    # Fields of one baseline only, misspelt ones, and those the grid sets are usage errors.
    for bad in ('{"layers": 3}', '{"early_stoping": false}', '{"max_epochs": 9}', '{"reward_weighting": 1}'):
        with pytest.raises(SystemExit):
            paper.parse(["--baseline", bad])
    # Runs from before the option read as runs without it.
    assert paper.LEGACY_DEFAULTS["baseline"] == {} == paper.FULL.baseline


def test_quick_is_smaller_than_full_in_every_dimension() -> None:
    quick, full = paper.QUICK, paper.FULL
    assert len(quick.layouts) < len(full.layouts) and len(quick.sizes) < len(full.sizes)
    assert len(quick.seeds) < len(full.seeds) and quick.test_episodes < full.test_episodes
    assert set(quick.methods) == set(full.methods) == set(paper.METHODS)
    config, out, _, workers, also = paper.parse(["--quick", "--sizes", "7", "9", "--methods", "lstm"])
    assert config.sizes == (7, 9) and config.methods == ("lstm",) and out.name == "paper-quick" and workers == 2
    assert also == {}


class BatchScripted:
    def __init__(self, task: str, layout: int, b: int) -> None:
        from simulator.scripted import ScriptedPolicy

        self.policies = [ScriptedPolicy(task, layout) for _ in range(b)]
        self.attribute = self.policies[0].attribute

    def act(self, observations: dict[str, np.ndarray], alive: np.ndarray) -> np.ndarray:
        return np.array([p.act({self.attribute: observations[self.attribute][i]})
                         for i, p in enumerate(self.policies)])


def test_lockstep_rollouts_meet_the_start_cells_of_run_policy() -> None:
    """The scripted optimal policy run in lockstep takes exactly the steps it takes under ``run_policy``."""
    from simulator.rollout import run_policy

    for task, layout in (("painting", 4), ("tire", 2)):
        lockstep = runs.run_lockstep(task, layout, lambda b, t=task, la=layout: BatchScripted(t, la, b), 7, 11, 3)
        reference = run_policy(task, layout, "scripted", 7, 11)
        assert lockstep["rate"] == reference.success_rate == 1.0
        assert lockstep["mean_length"] == pytest.approx(np.mean([e.length for e in reference.episodes]))


def test_the_optimal_path_guide_proposes_the_scripted_path() -> None:
    from simulator.scripted import ScriptedPolicy
    from simulator.tasks import get_task

    info = get_task("tire")
    env = info.make(1)
    try:
        obs, _ = env.reset(seed=3)
        guide, oracle = runs.OptimalPathGuide("tire", 1), ScriptedPolicy("tire", 1)
        guide.reset()
        (plan,) = guide.propose({info.attribute: obs})
        taken = []
        done = False
        while not done:
            taken.append(oracle.act({info.attribute: obs}))
            obs, _, terminated, truncated, step_info = env.step(taken[-1])
            done = terminated or truncated
    finally:
        env.close()
    assert step_info["success"] and plan == taken


def test_a_figure_puts_runs_of_other_configurations_side_by_side(tmp_path: Path) -> None:
    from bench import paper_figure

    def run(curves: dict, test_episodes: int) -> dict:
        return {"config": {"test_episodes": test_episodes}, "curves": {"painting": curves}}

    point = {"size": 3, "steps": 300.0, "mean": 0.5, "std": 0.1, "seeds": 3, "layouts": 5}
    first = run({"proposed": [point]}, 200)
    second = run({"gru+cem_oracle": [dict(point, seeds=1)], "gru+cem": [dict(point, seeds=1), dict(point, seeds=2)],
                  "proposed": [point]}, 50)
    curves = paper_figure.curves_of([(first, "default"), (second, "")], "painting")
    assert [c["label"] for c in curves] == [
        "proposed (VI), default (3 seeds, 200 test ep.)", "proposed (VI) (3 seeds, 50 test ep.)",
        "GRU (Oh et al.) (1–2 seeds, 50 test ep.)", "GRU (Oh et al.) + optimal path (1 seed, 50 test ep.)"]
    assert [c["oracle"] for c in curves] == [False, False, False, True]
    assert len({c["color_key"] for c in curves}) == 3  # a colour per method and run; the optimal path: dashed
    paths = []
    for name, doc in (("a.json", first), ("b.json", second)):
        (tmp_path / name).write_text(json.dumps(doc))
        paths.append(str(tmp_path / name))
    out = tmp_path / "img" / "all.png"
    assert paper_figure.main([f"{paths[0]}=default", paths[1], "--task", "painting", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [c["method"] for c in paper_figure.curves_of([(second, "", ["gru"])], "painting")] == ["gru+cem"] * 2
    with pytest.raises(SystemExit):
        paper_figure.main([paths[0], "--task", "tire", "--out", str(out)])
    by_method = tmp_path / "img" / "by_method.png"
    assert paper_figure.main([paths[1], "--task", "painting", "--out", str(out), "--by-method", str(by_method)]) == 0
    assert by_method.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):  # only the proposed method: no baseline panel to draw, and nothing written
        paper_figure.main([paths[0], "--task", "painting", "--out", str(tmp_path / "not.png"),
                           "--by-method", str(tmp_path / "not_by_method.png")])
    assert not (tmp_path / "not.png").exists() and not (tmp_path / "not_by_method.png").exists()


def test_a_figure_draws_the_proposed_method_and_the_baselines_in_panels_of_their_own_colours() -> None:
    from bench import paper_figure

    point = {"size": 3, "steps": 300.0, "mean": 0.5, "std": 0.0, "seeds": 1, "layouts": 5}

    def run(*methods: str) -> dict:
        return {"config": {"test_episodes": 50}, "curves": {"tire": {m: [point] for m in methods}}}

    # 7 proposed runs and 14 of the GRU: 21 colour keys, one more than tab20 has.
    runs = [(run("proposed"), f"guard {i}") for i in range(7)]
    runs += [(run("gru+cem", "gru+cem_oracle"), f"run {i}") for i in range(14)]
    curves = paper_figure.curves_of(runs, "tire")
    panels = paper_figure.panels_of(curves)
    assert [kind for kind, _ in panels] == ["the proposed method", "baselines"]
    assert [len(group) for _, group in panels] == [7, 28]
    many = paper_figure.curves_of([(run("proposed"), f"guard {i}") for i in range(21)], "tire")
    assert len(set(paper_figure.styles_of(many).values())) == 20  # one method, 21 runs: tab20 repeats one colour
    for _, group in panels:
        styles = paper_figure.styles_of(group)
        assert len(set(styles.values())) == len(styles) == len({c["color_key"] for c in group})
    assert [kind for kind, _ in paper_figure.panels_of(curves[7:])] == ["baselines"]  # no empty panel

    # Several methods: grouped by method, a hue per method, its runs told apart by shade and marker.
    mixed = paper_figure.curves_of([(run("lstm+cem", "gru+cem"), ""), (run("gru+cem"), "q by planning"),
                                    (run("lstm+cem"), "q by planning")], "tire")
    ((_, group),) = paper_figure.panels_of(mixed)
    assert [c["label"] for c in group] == ["LSTM (Oh et al.) (1 seed, 50 test ep.)",
                                           "LSTM (Oh et al.), q by planning (1 seed, 50 test ep.)",
                                           "GRU (Oh et al.) (1 seed, 50 test ep.)",
                                           "GRU (Oh et al.), q by planning (1 seed, 50 test ep.)"]
    styles = paper_figure.styles_of(group)
    (lstm, lstm_planned, gru, gru_planned) = (styles[c["color_key"]] for c in group)
    assert lstm[1] == gru[1] == "o" and lstm_planned[1] == gru_planned[1] == "s"
    assert len({lstm[0], lstm_planned[0], gru[0], gru_planned[0]}) == 4
    assert np.argmax(lstm[0]) == np.argmax(lstm_planned[0]) != np.argmax(gru[0])  # one hue per method


def test_a_figure_by_method_gives_each_baseline_a_panel_of_its_runs() -> None:
    from bench import paper_figure

    point = {"size": 3, "steps": 300.0, "mean": 0.5, "std": 0.0, "seeds": 1, "layouts": 5}

    def run(*methods: str) -> dict:
        return {"config": {"test_episodes": 50}, "curves": {"tire": {m: [point] for m in methods}}}

    curves = paper_figure.curves_of([(run("proposed", "gru+cem", "gru+cem_oracle"), ""),
                                     (run("lstm+cem", "gru+cem"), "q by planning")], "tire")
    panels = paper_figure.method_panels(curves)
    assert [title for title, _ in panels] == ["LSTM (Oh et al.)", "GRU (Oh et al.)"]  # the methods' order
    (_, lstm), (_, gru) = panels
    assert [c["label"] for c in lstm] == ["LSTM (Oh et al.), q by planning (1 seed, 50 test ep.)"]
    assert [(c["label"], c["oracle"]) for c in gru] == [
        ("GRU (Oh et al.) (1 seed, 50 test ep.)", False),
        ("GRU (Oh et al.) + optimal path (1 seed, 50 test ep.)", True),
        ("GRU (Oh et al.), q by planning (1 seed, 50 test ep.)", False)]
    styles = paper_figure.styles_of(gru)  # one method: a colour per run, its optimal path sharing it
    assert len(set(styles.values())) == 2
    assert paper_figure.method_panels([c for c in curves if c["method"] == "proposed"]) == []


def test_the_scoreboard_keeps_runs_apart_and_names_the_fewest_steps_to_95_percent(tmp_path: Path) -> None:
    from bench import paper_summary

    def point(size: int, mean: float, seeds: int = 1) -> dict:
        return {"size": size, "steps": size * 100.0, "mean": mean, "std": 0.0, "seeds": seeds, "layouts": 5}

    slow = {"config": {"test_episodes": 200}, "first_95": {"painting": {"proposed": 300.0}},
            "curves": {"painting": {"proposed": [point(3, 1.0, 3), point(1, 0.2, 3)]}}}
    fast = {"config": {"test_episodes": 50}, "first_95": {"painting": {"proposed": 100.0, "gru+cem": None}},
            "curves": {"painting": {"proposed": [point(1, 0.96)], "gru+cem": [point(1, 0.5), point(3, 0.9)]}}}
    paths = []
    for name, doc in (("slow.json", slow), ("fast.json", fast)):
        (tmp_path / name).write_text(json.dumps(doc))
        paths.append(str(tmp_path / name))
    out = tmp_path / "board"
    assert paper_summary.main([f"{paths[0]}=default", paths[1], "--out", str(out), "--tasks", "painting", "tire"]) == 0
    board = json.loads(out.with_suffix(".json").read_text())
    assert list(board["tasks"]) == ["painting"]  # no run has tire
    rows = board["tasks"]["painting"]
    assert [(r["run"], r["label"]) for r in rows] == [
        ("slow", "proposed (VI), default"), ("fast", "proposed (VI)"), ("fast", "GRU (Oh et al.)")]
    assert sorted(rows[0]["points"]) == ["1", "3"] and rows[0]["seeds"] == [3]  # sizes sorted, JSON keys
    assert board["best"]["painting"]["proposed"] == {"first_95": 100.0, "run": "fast", "max_steps": 300.0}
    assert board["best"]["painting"]["gru+cem"]["first_95"] is None
    text = out.with_suffix(".md").read_text()
    assert "| GRU (Oh et al.) | not within 300 steps |" in text
    assert "| GRU (Oh et al.) | fast | 5 × 1, 50 | 0.50 | 0.90 | not within 300 steps |" in text
    assert "n=1: 100, n=3: 300" in text
    only = paper_summary.rows_of(fast, "fast", "", ["gru"], "painting")
    assert [r["variant"] for r in only] == ["gru+cem"]
    with pytest.raises(SystemExit):
        paper_summary.main([paths[0], "--out", str(out), "--tasks", "tire"])


def test_results_name_plots_relative_to_the_checkout(tmp_path: Path) -> None:
    assert paper.shown_path(paper.REPO / "docs" / "img" / "x.png") == "docs/img/x.png"
    assert paper.shown_path(tmp_path / "x.png") == str(tmp_path / "x.png")  # outside the checkout: as given


def test_the_per_layout_table_averages_seeds_within_a_layout_only(tmp_path: Path, capsys) -> None:
    from bench import paper_layouts

    store = CellStore(tmp_path / "run")
    for layout, seed, rate in ((0, 0, 1.0), (0, 1, 0.5), (2, 0, 0.0)):
        store.write(CellKey("gru", "tire", layout, 3, seed),
                    {**fake_result(300), "success": {"cem": {"rate": rate}, "cem_oracle": None}})
    table = paper_layouts.by_layout(json.loads(p.read_text()) for p in (tmp_path / "run" / "cells").glob("*.json"))
    assert table == {"tire": {("gru+cem", 3): {0: 0.75, 2: 0.0}}}
    assert paper_layouts.main([str(tmp_path / "run")]) == 0
    assert "| GRU (Oh et al.) | 3 | 0.75 | 0.00 | 0.38 |" in capsys.readouterr().out
    assert paper_layouts.main([str(tmp_path / "run"), "--seeds", "1"]) == 0
    assert "| GRU (Oh et al.) | 3 | 0.50 | 0.50 |" in capsys.readouterr().out  # seed 1 has layout 0 only
    lines = paper_layouts.cell_lines([{**fake_result(300), "method": "gru", "task": "tire", "layout": 0, "size": 3,
                                       "seed": 0, "details": {"config": {"reward_weighting": 0.5}},
                                       "success": {"cem": {"rate": 0.25},
                                                   "cem_oracle": {"rate": 0.5, "chose_optimal_path": 0.01}}},
                                      {**fake_result(300), "method": "proposed", "task": "tire", "layout": 0,
                                       "size": 3, "seed": 0, "details": {}}]).splitlines()
    assert lines[2:] == ["| gru | tire | 0 | 3 | 0 | 0.5 | 1 | 0.25 | 0.50 | 1.00% |"]  # the proposed cell: no q
    with pytest.raises(SystemExit):
        paper_layouts.main([str(tmp_path / "empty")])


def test_the_trials_table_says_where_planning_and_average_precision_part() -> None:
    from bench import paper_layouts

    def cell(layout: int, chosen: float, trials: list[tuple[float, float, float | None]]) -> dict[str, Any]:
        return {**fake_result(300), "method": "gru", "task": "painting", "layout": layout, "size": 3, "seed": 0,
                "cpu": "X", "details": {"config": {"reward_weighting": chosen}, "trials": [
                    {"reward_weighting": q, "validation_planning": v, "validation_average_precision": ap}
                    for q, v, ap in trials]}}

    cells = [cell(0, 1.0, [(0.0, 0.0, 0.5), (0.5, 0.6, 1.0), (1.0, 0.9, 1.0)]),   # planning parts from AP (0.5)
             cell(1, 0.5, [(0.0, 0.0, 0.1), (0.5, 0.0, 0.3), (1.0, 0.0, None)]),  # nothing planned: AP decides
             {**cell(2, 0.0, [(0.0, 0.2, 0.1), (0.5, 0.2, 0.1), (1.0, 0.1, 0.1)]),  # ties: the first
              "cpu_id": "family 26 model 2 stepping 1"},
             {**fake_result(300), "method": "lstm", "task": "painting", "layout": 0, "size": 3, "seed": 0,
              "details": {"config": {"reward_weighting": 1.0}, "trials": [{"reward_weighting": 1.0}]}}]  # AP-selected
    lines = paper_layouts.trial_lines(cells).splitlines()
    assert lines[2] == ("| gru | painting | 0 | 3 | 0 | 0: 0.00 / 0.500, 0.5: 0.60 / 1.000, 1: 0.90 / 1.000 "
                        "| 1 | 0.5 | X |")
    assert lines[3].endswith("| 0.5 | 0.5 | X |") and "1: 0.00 / —" in lines[3]
    assert lines[4].endswith("| 0 | 0 | X (family 26 model 2 stepping 1) |")  # the CPU as paper_compare names it
    assert lines[-1] == ("3 planning-selected cells: average precision alone would have chosen another weighting "
                         "in 1; no candidate planned a validation episode in 1 (average precision decided).")
    with pytest.raises(AssertionError):  # a chosen weighting the recorded trials do not explain
        paper_layouts.trial_lines([cell(0, 0.0, [(0.0, 0.0, 0.5), (0.5, 0.6, 1.0)])])


def _tire_episode(cells: list[tuple[int, int, int]], rewarded: bool) -> Any:
    from model.data import Episode

    origin, pitch = np.array([0.0, 0.0, 0.3]), 0.1  # a made-up frame; the test hands cell_of the same one
    obs = origin + pitch * np.array(cells, dtype=np.float64)
    rewards = np.zeros(len(cells) - 1)
    rewards[-1] = float(rewarded)
    return Episode({"drill": obs}, np.zeros(len(cells) - 1, dtype=np.int64), rewards)


def test_the_delay_is_counted_from_the_longest_unvisited_event_cell() -> None:
    from bench import paper_delays
    from model.data import ActionSpace, AttributeSpec, Dataset

    nuts = [(0, 1, 1), (0, 3, 1), (0, 1, 3), (0, 3, 3)]
    x, hub, start = (1, 0, 0), (0, 2, 2), (1, 4, 4)
    # steps 0..10 move the tip to: nut0 x nut1 x x nut2 nut3 x nut0 x hub (reward at step 10);
    # last visits 8, 2, 5, 6 -> nut1 is the oldest: 10 - 2 = 8 steps
    full = [start, nuts[0], x, nuts[1], x, x, nuts[2], nuts[3], x, nuts[0], x, hub]
    missing = [start, nuts[0], nuts[1], nuts[2], hub]  # nut3 never visited
    unrewarded = [start, nuts[0], x]
    data = Dataset.from_episodes("t", [AttributeSpec("drill", 3)], ActionSpace("discrete", n=6),
                                 [_tire_episode(full, True), _tire_episode(unrewarded, False),
                                  _tire_episode(missing, True)])
    cell_of = lambda p: tuple(int(v) for v in np.rint((p - np.array([0.0, 0.0, 0.3])) / 0.1))  # noqa: E731
    lags = paper_delays.reward_lags(data, "drill", nuts, cell_of)
    assert lags.tolist() == [8, paper_delays.NEVER]
    summary = paper_delays.summarize(lags, [7, 8])
    assert summary["rewarded_episodes"] == 2 and summary["never"] == 1
    assert summary["within"] == {"7": 0.0, "8": 0.5}  # the never-seen cause counts as outside every window
    assert paper_delays.lag(np.array([nuts[0]]), np.array([nuts[0]])) == 0  # the rewarded step itself


def test_the_shortest_tire_plan_bridges_eight_steps_from_every_start() -> None:
    """Four nuts on the hub's diagonals: first nut -> last nut is 2 + 2 + 2 moves, last nut -> hub 2."""
    from bench import paper_delays

    lags = paper_delays.optimal_lags("tire", 0)
    assert len(lags) == 2 * 5 * 5 - 5 and set(lags.tolist()) == {8}
    assert paper_delays.event_cells("painting", 0) == ((1, 2, 0),)  # the bucket of layout 0


def test_cached_sizes_lists_only_the_task_layout_and_seed_asked_for(tmp_path: Path) -> None:
    from bench.paper_runs import cached_sizes

    for name in ("tire-l0-n600-s0.npz", "tire-l0-n1000-s0.npz", "tire-l0-n100-s100000.npz",
                 "tire-l1-n300-s0.npz", "painting-l0-n150-s0.npz"):
        (tmp_path / name).touch()
    assert cached_sizes(tmp_path, "tire", 0, 0) == [600, 1000]
    assert cached_sizes(tmp_path, "tire", 0, 100000) == [100]
    assert cached_sizes(tmp_path / "absent", "tire", 0, 0) == []


def test_discovery_power_counts_event_cells_and_units_elsewhere() -> None:
    from bench import discovery_power
    from model.memory import MemoryUnit

    nuts = [(0, 1, 1), (0, 3, 1), (0, 1, 3), (0, 3, 3)]
    origin = np.array([0.0, 0.0, 0.3])
    cell_of = lambda p: tuple(int(v) for v in np.rint((p - origin) / 0.1))  # noqa: E731

    def unit(cell, target="reward"):
        return MemoryUnit("M", "drill", tuple(origin + 0.1 * np.array(cell)), 0.05, target)

    three_and_hub = [unit(nuts[0]), unit(nuts[1]), unit(nuts[2]), unit((0, 2, 2)), unit(nuts[3], target="drill")]
    score = discovery_power.score_units(three_and_hub, nuts, cell_of)
    assert score == {"events": 4, "found": 3, "extra": 1}  # a unit of another variable does not count
    assert not discovery_power.has_causes(score)
    assert discovery_power.has_causes(discovery_power.score_units([unit(c) for c in nuts], nuts, cell_of))
    rows = [{"task": "tire", "guard": g, "episodes": 300, "seconds": 1.0, "events": 4, "found": f, "extra": e}
            for g, f, e in [("prequential", 4, 0), ("holdout", 4, 1), ("holdout", 2, 0)]]
    summary = discovery_power.summarize(rows)
    assert [(r["guard"], r["datasets"], r["with_causes"], r["extra_units"]) for r in summary] == [
        ("holdout", 2, 0, 1), ("prequential", 1, 1, 0)]  # in bench/guard.py's order of guards


@pytest.mark.parametrize("name", list(GUARDS))
def test_every_named_guard_is_a_valid_discovery_config(name: str) -> None:
    from model.discovery import DiscoveryConfig

    options = GUARDS[name]
    config = DiscoveryConfig(**options)  # an option misspelt or out of range raises
    assert all(getattr(config, key) == value for key, value in options.items())
    # The name says what differs from the defaults: "-b<N>" blocks, "-geometric", "-swap", "-refit".
    parts = name.split("-")
    blocks = [int(part[1:]) for part in parts if part[:1] == "b" and part[1:].isdigit()]
    assert config.prequential_blocks == (blocks[0] if blocks else DiscoveryConfig().prequential_blocks)
    assert (config.ball_prior == "geometric") == ("geometric" in parts)
    assert config.swap_units == ("swap" in parts)
    assert config.refit_units == ("refit" in parts)


def test_a_bare_guard_run_compares_the_guards_of_guard_json() -> None:
    committed = json.loads((REPO / "bench" / "results" / "guard.json").read_text())
    assert {row["guard"] for row in committed["null"] + committed["power"]} == set(DEFAULT_GUARDS)
    assert set(DEFAULT_GUARDS) <= set(GUARDS)


def test_discovery_power_runs_on_a_tiny_dataset(tmp_path: Path) -> None:
    from bench import discovery_power

    out = tmp_path / "power.json"
    assert discovery_power.main(["--tasks", "painting", "--layouts", "0", "--sizes", "2", "4", "--seeds", "0",
                                 "--guards", "holdout", "prequential", "--cache", str(tmp_path / "data"),
                                 "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["command"].startswith("python bench/discovery_power.py --tasks painting")
    assert [(r["guard"], r["episodes"]) for r in doc["rows"]] == [
        ("holdout", 2), ("prequential", 2), ("holdout", 4), ("prequential", 4)]
    assert all(r["events"] == 1 and 0 <= r["found"] <= 1 for r in doc["rows"])
    assert [(r["guard"], r["episodes"], r["datasets"]) for r in doc["summary"]] == [
        ("holdout", 2, 1), ("holdout", 4, 1), ("prequential", 2, 1), ("prequential", 4, 1)]


CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
stepping\t: 1

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC 9004
stepping\t: 0
"""


def test_the_cpu_is_named_and_identified_from_the_first_processor() -> None:
    assert paper.cpu_name(CPUINFO) == "AMD EPYC"
    assert paper.cpu_id(CPUINFO) == "family 26 model 2 stepping 1"
    assert paper.cpu_id("processor\t: 0\nmodel\t\t: 85\n") == "model 85"  # the fields it lacks are left out
    assert paper.cpu_name("") == "" and paper.cpu_id("") == ""
    assert paper.cpu_id() == paper.cpu_id(Path("/proc/cpuinfo").read_text())


def test_cells_of_one_cpu_name_but_another_family_are_not_the_same_cpu(tmp_path: Path, capsys) -> None:
    from bench import paper_compare

    def cell(cpu_id: str | None) -> dict:
        result = {**fake_result(300), "cpu": "AMD EPYC",
                  "success": {"cem": {"successes": 3, "episodes": 50, "rate": 0.06}}}
        return {**result, "cpu_id": cpu_id} if cpu_id else result

    a, b = CellStore(tmp_path / "a"), CellStore(tmp_path / "b")
    ids = [("family 26 model 2 stepping 1", "family 26 model 2 stepping 1"),
           ("family 25 model 17 stepping 0", "family 26 model 2 stepping 1"), (None, "family 26 model 2 stepping 1"),
           (None, None)]
    for layout, (left, right) in enumerate(ids):
        a.write(CellKey("chiappa", "painting", layout, 300, 0), cell(left))
        b.write(CellKey("chiappa", "painting", layout, 300, 0), cell(right))
    result = paper_compare.compare(tmp_path / "a", tmp_path / "b")
    assert result["summary"]["same_cpu_cells"] == 2  # the same id, and two cells that both name only "AMD EPYC"
    assert result["rows"][1]["cpu"] == ["AMD EPYC (family 25 model 17 stepping 0)",
                                        "AMD EPYC (family 26 model 2 stepping 1)"]
    assert paper_compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "| chiappa__painting__l2__n300__s0 | AMD EPYC / AMD EPYC (family 26 model 2 stepping 1) |" \
        in capsys.readouterr().out


def test_two_runs_are_compared_cell_by_cell(tmp_path: Path, capsys) -> None:
    from bench import paper_compare

    def cell(successes: int, cpu: str | None) -> dict:
        result = {**fake_result(300), "success": {"cem": {"successes": successes, "episodes": 50,
                                                          "rate": successes / 50}, "cem_oracle": None}}
        return {**result, "cpu": cpu} if cpu else result

    a, b = CellStore(tmp_path / "a"), CellStore(tmp_path / "b")
    for layout, (left, right) in enumerate(((7, 7), (7, 2), (0, 0))):
        a.write(CellKey("markov_mlp", "painting", layout, 300, 0), cell(left, None))
        b.write(CellKey("markov_mlp", "painting", layout, 300, 0), cell(right, "AMD EPYC"))
    a.write(CellKey("gru", "painting", 0, 300, 0), cell(1, None))  # in one directory only: not compared
    result = paper_compare.compare(tmp_path / "a", tmp_path / "b")
    assert [row["same"] for row in result["rows"]] == [True, False, True]
    assert result["summary"] == {"cells": 3, "same_cells": 2, "variants": 3, "differing_variants": 1,
                                 "mean_abs_rate_difference": pytest.approx(0.1 / 3),
                                 "unequal_episode_variants": 0, "same_reward_1_cells": 3,
                                 "same_reward_1_blind_cells": 0, "same_cpu_cells": 0,
                                 "same_cpu_same_reward_1_cells": 0}
    assert paper_compare.main([str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "| markov_mlp__painting__l1__n300__s0 | unrecorded / AMD EPYC | cem 7/50 → 2/50 | 1.00/1.00 / 1.00/1.00 |" \
        in out
    assert "2 of 3 cells the same to the episode in every variant; 1 of 3 variants differ; mean |difference| " \
        "of the success rate 0.033; 3 of 3 cells with the same reward-1 recall and precision." in out
    assert json.loads((tmp_path / "c.json").read_text())["summary"]["cells"] == 3
    assert paper_compare.compare(tmp_path / "a", tmp_path / "b", ["gru"])["rows"] == []
    with pytest.raises(SystemExit):
        paper_compare.main([str(tmp_path / "a"), str(tmp_path / "b"), "--methods", "gru"])  # nothing shared


def test_runs_tested_on_different_episode_counts_are_compared_by_rate(tmp_path: Path, capsys) -> None:
    from bench import paper_compare

    def cell(successes: int, episodes: int, recall: float) -> dict:
        result = fake_result(300)
        reward = {**result["reward"], "1.0": {**result["reward"]["1.0"], "recall": recall}}
        return {**result, "reward": reward,
                "success": {"cem": {"successes": successes, "episodes": episodes, "rate": successes / episodes}}}

    a, b = CellStore(tmp_path / "a"), CellStore(tmp_path / "b")
    for layout, (left, right, recall) in enumerate(((10, 40, 0.5), (0, 0, 0.25))):
        a.write(CellKey("chiappa", "painting", layout, 300, 0), cell(left, 50, recall))
        b.write(CellKey("chiappa", "painting", layout, 300, 0), cell(right, 200, recall if layout == 0 else 0.75))
    result = paper_compare.compare(tmp_path / "a", tmp_path / "b")
    # 10/50 and 40/200 are the same rate; 0/50 and 0/200 too, yet no pair is "the same to the episode"
    assert result["summary"]["same_cells"] == 0 and result["summary"]["unequal_episode_variants"] == 2
    assert result["summary"]["mean_abs_rate_difference"] == pytest.approx(0.0)
    assert [row["same_reward_1"] for row in result["rows"]] == [True, False]
    assert paper_compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "the test-episode counts differ in every variant, so no cell can agree to the episode; mean " \
        "|difference| of the success rate 0.000; 1 of 2 cells with the same reward-1 recall and precision." \
        in capsys.readouterr().out


def test_the_reward_1_match_counts_blind_models_and_same_cpu_cells_apart(tmp_path: Path, capsys) -> None:
    from bench import paper_compare

    def cell(recall: float, precision: float | None, cpu: str | None) -> dict:
        result = fake_result(300)
        reward = {**result["reward"], "1.0": {**result["reward"]["1.0"], "recall": recall, "precision": precision}}
        out = {**result, "reward": reward, "success": {"cem": {"successes": 0, "episodes": 50, "rate": 0.0}}}
        return {**out, "cpu": cpu} if cpu else out

    # (A, B) per layout: same model on one CPU; a model predicting reward 1 nowhere on both (A's CPU
    # unrecorded); another model on the same CPU; the same numbers, A's CPU unrecorded
    pairs = [((0.5, 0.25, "AMD EPYC"), (0.5, 0.25, "AMD EPYC")), ((0.0, None, None), (0.0, None, "AMD EPYC")),
             ((0.5, 0.25, "AMD EPYC"), (0.75, 0.5, "AMD EPYC")), ((1.0, 0.1, None), (1.0, 0.1, "AMD EPYC"))]
    a, b = CellStore(tmp_path / "a"), CellStore(tmp_path / "b")
    for layout, (left, right) in enumerate(pairs):
        a.write(CellKey("chiappa", "painting", layout, 300, 0), cell(*left))
        b.write(CellKey("chiappa", "painting", layout, 300, 0), cell(*right))
    summary = paper_compare.compare(tmp_path / "a", tmp_path / "b")["summary"]
    assert (summary["same_reward_1_cells"], summary["same_reward_1_blind_cells"]) == (3, 1)
    assert (summary["same_cpu_cells"], summary["same_cpu_same_reward_1_cells"]) == (2, 1)
    assert paper_compare.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert "3 of 4 cells with the same reward-1 recall and precision (1 of them predict reward 1 nowhere: there " \
        "the match says nothing); of the 2 cells that ran on the same recorded CPU in both, 1." \
        in capsys.readouterr().out


@pytest.mark.parametrize("algo", ["ppo_lstm", "a2c"])
def test_a_model_free_baseline_trains_and_is_tested_at_each_checkpoint(
        algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where SB3 would make its log folders
    small: dict[str, Any] = {"n_envs": 2, "n_steps": 8, "dense": (8, 8)}
    if algo == "ppo_lstm":
        small |= {"lstm": 8, "n_minibatches": 2}
    setup = runs.Setup(test_episodes=2, held_out_episodes=1, max_epochs=1, cem=paper.CEMConfig(), weightings=(1.0,),
                       ppo=small, a2c=small)
    results = runs.run_modelfree(algo, "painting", 0, 0, {3: 16, 5: 40}, setup)
    assert sorted(results) == [3, 5]
    assert results[3]["steps_taken"] >= 16 and results[5]["steps_taken"] >= 40
    assert results[3]["train_seconds"] <= results[5]["train_seconds"]
    for cell in results.values():
        assert 0.0 <= cell["success"]["default"]["rate"] <= 1.0
    assert not list(tmp_path.glob("SB3-*"))


def test_an_earlier_runs_new_plot_does_not_mark_the_code_changed() -> None:
    assert not paper.code_changed("")
    assert not paper.code_changed("?? docs/img/results_x_tire.png\n?? bench/results/run/cells/a.json\n")
    assert paper.code_changed(" M model/discovery.py\n")
    assert paper.code_changed("?? model/new_module.py\n")
    assert paper.code_changed(" M docs/img/results_x_tire.png\n")  # a committed figure changed


def test_the_benchmark_gives_an_in_process_caller_its_torch_threads_back() -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(SystemExit):  # --help exits once the grid would have run on one thread
            paper.main(["--help"])
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


def test_a_run_records_the_code_it_started_with_and_says_when_the_tree_changed_after() -> None:
    now = paper.git_state()
    assert len(now["git_commit"]) == 40 and isinstance(now["git_dirty"], bool)
    unchanged = paper.machine(now)
    assert unchanged["git_commit"] == now["git_commit"] and "git_at_end" not in unchanged
    assert unchanged["cpu"] == paper.cpu_name() and unchanged["cpu_id"] == paper.cpu_id()
    # A commit made while the run was going (here: a start at another commit) is kept apart from the run's.
    started_elsewhere = {"git_commit": "0" * 40, "git_dirty": False}
    changed = paper.machine(started_elsewhere)
    assert changed["git_commit"] == "0" * 40 and changed["git_dirty"] is False
    assert changed["git_at_end"] == now


@pytest.mark.parametrize("task, layout", [("painting", 0), ("painting", 3), ("tire", 0), ("tire", 4)])
def test_the_probe_plans_take_the_cause_or_skip_it(task: str, layout: int) -> None:
    """The optimal plan succeeds in the true task; the shortcut reaches the rewarding step without the cause."""
    from bench import paper_probe
    from simulator.scripted import ScriptedPolicy, successor

    starts = runs.start_cells(task, layout, 12, 5)
    plans = paper_probe.probe_plans(task, layout, starts, 15)
    oracle = ScriptedPolicy(task, layout)
    assert plans.optimal.shape == plans.shortcut.shape == (12, 15) and plans.n_actions == 6
    assert (plans.optimal_reward_step < 15).all() and (plans.shortcut_reward_step <= plans.optimal_reward_step).all()
    assert next(iter(plans.observations.values())).shape == (12, 3)
    for i, cell in enumerate(starts):
        oracle.reset()
        start = (cell, oracle.hidden)
        assert paper_probe._succeeds(oracle, start, plans.optimal[i])
        assert paper_probe._succeeds(oracle, start, plans.shortcut[i]) == plans.shortcut_pays[i]
        # as if the cause were done, the shortcut reaches the rewarding step, at its reward step exactly
        assert paper_probe._succeeds(oracle, (cell, (True,) * len(oracle.hidden)), plans.shortcut[i])
        assert not paper_probe._succeeds(oracle, (cell, (True,) * len(oracle.hidden)),
                                         plans.shortcut[i][:plans.shortcut_reward_step[i]])
        assert not paper_probe._succeeds(oracle, start, plans.optimal[i][:plans.optimal_reward_step[i]])
        state = start
        for action in plans.shortcut[i]:
            state, _ = successor(oracle.spec, oracle.shape, state, int(action))
        if not plans.shortcut_pays[i]:  # it never completes the cause on its way
            assert not all(state[1])
        # both plans end on the same step: the same cell, then the same last action
        ends = []
        for plan, step in ((plans.optimal[i], plans.optimal_reward_step[i]),
                           (plans.shortcut[i], plans.shortcut_reward_step[i])):
            at = start
            for action in plan[:step]:
                at, _ = successor(oracle.spec, oracle.shape, at, int(action))
            ends.append((at[0], int(plan[step])))
        assert ends[0] == ends[1]
    assert not plans.shortcut_pays.any()  # on these grids a way round the cause always exists
    with pytest.raises(ValueError, match="longer than the horizon"):
        paper_probe.probe_plans(task, layout, starts, 1)


def test_the_probe_reads_what_a_cell_kept_from_the_first_run_holding_it(tmp_path: Path) -> None:
    from bench import paper_probe

    key = CellKey("gru", "tire", 2, 150, 1)
    trials = [{"reward_weighting": q, "validation_planning": 0.1 * i} for i, q in enumerate((0.0, 0.5))]
    for run, cpu_id in (("first", "family 26 model 2 stepping 1"), ("second", None)):
        cell = {**fake_result(300), "cpu": "AMD EPYC", "success": {"cem": {"rate": 0.5}, "cem_oracle": None},
                "details": {"config": {"reward_weighting": 0.5}, "trials": trials}}
        CellStore(tmp_path / run).write(key, {**cell, "cpu_id": cpu_id} if cpu_id else cell)
    runs_in_order = [tmp_path / "missing", tmp_path / "first", tmp_path / "second"]
    outcome = paper_probe.cell_outcome(runs_in_order, "gru", "tire", 2, 150, 1)
    assert outcome is not None
    assert (outcome["run"], outcome["reward_weighting"], outcome["success"]) == ("first", 0.5, {"cem": 0.5})
    assert outcome["trials"][0.5]["validation_planning"] == pytest.approx(0.1)
    assert outcome["cpu"] == "AMD EPYC (family 26 model 2 stepping 1)"  # named as paper_compare names it
    assert paper_probe.cell_outcome(runs_in_order[2:], "gru", "tire", 2, 150, 1)["cpu"] == "AMD EPYC"
    assert paper_probe.cell_outcome(runs_in_order, "gru", "tire", 2, 150, 2) is None


def test_the_probe_compares_plans_by_hand() -> None:
    from bench import paper_probe

    # columns: optimal, shortcut, two random sequences; the last start's shortcut pays: not compared
    returns = np.array([[0.9, 0.1, 0.2, 0.3],
                        [0.2, 0.5, 0.6, 0.1],
                        [0.4, 0.4, 0.0, 0.0],
                        [0.0, 1.0, 0.0, 0.0]])
    out = paper_probe.compare(returns, np.array([False, False, False, True]))
    assert (out["starts"], out["compared"], out["shortcut_pays"]) == (4, 3, 1)
    assert out["prefers_optimal"] == pytest.approx(1 / 3) and out["prefers_shortcut"] == pytest.approx(1 / 3)
    assert out["return_optimal"] == pytest.approx(0.5) and out["return_shortcut"] == pytest.approx(1 / 3)
    assert out["return_best_random"] == pytest.approx(0.3)
    assert out["optimal_beats_random"] == pytest.approx(2 / 3)  # 0.9 > 0.3, 0.4 > 0.0; 0.2 < 0.6
    assert out["shortcut_beats_random"] == pytest.approx(1 / 3)
    assert paper_probe.compare(returns[3:], np.array([True])) == {"starts": 1, "compared": 0, "shortcut_pays": 1}
    # the probability of the reward at each plan's rewarding step, over the three compared starts
    probability = np.array([[0.8, 0.1], [0.3, 0.3], [0.5, 0.2], [0.0, 0.9]])
    told = paper_probe.compare(returns, np.array([False, False, False, True]), probability)
    assert told["reward_probability_optimal"] == pytest.approx(1.6 / 3)
    assert told["reward_probability_shortcut"] == pytest.approx(0.6 / 3)


def test_the_probe_imagines_each_start_as_the_planner_does(tmp_path: Path) -> None:
    """Batched imagination equals one start at a time (brute force), on a real trained baseline."""
    from bench import paper_probe
    from model.baselines import make_config, train_baseline
    from model.planning import CEMConfig, imagined_returns

    data = runs.cached_dataset(tmp_path, "painting", 1, 4, 0)
    model = train_baseline("markov_mlp", data, make_config("markov_mlp", max_epochs=2), 0)
    plans = paper_probe.probe_plans("painting", 1, runs.start_cells("painting", 1, 3, 9), 15)
    rng = np.random.default_rng(0)
    sequences = np.concatenate([plans.optimal[:, None], plans.shortcut[:, None],
                                rng.integers(0, 6, size=(3, 2, 15))], axis=1)  # (3, 4, 15)
    cem = CEMConfig(horizon=15)
    batched, positive = paper_probe.imagine(model, plans.observations, sequences, cem)
    assert batched.shape == (3, 4) and positive.shape == (3, 4, 15)
    for i in range(3):
        single = {k: v[i] for k, v in plans.observations.items()}
        expected = imagined_returns(model, model.reset(single, copies=4), sequences[i], cem.discount,
                                    cem.terminal_on_reward)
        np.testing.assert_allclose(batched[i], expected, rtol=1e-6, atol=1e-9)
        # the shortcut's rewarding step, stepped by hand through the same model
        state = model.reset(single)
        for t in range(plans.shortcut_reward_step[i] + 1):
            pred = model.predict_step(state, sequences[i, 1, t:t + 1])
            state = model.advance(state, sequences[i, 1, t:t + 1], pred.next_observations)
        probability = paper_probe.reward_probabilities(plans, positive)
        assert probability[i, 1] == pytest.approx(float(pred.positive_probability()[0]))
    # CEM handed the optimal path keeps the best sequence it imagined: never worse than that path; seeded
    search = CEMConfig(horizon=15, samples=8, elites=2, iterations=2, seed=3)
    chosen = paper_probe.first_decision(model, "painting", 1, plans.observations, search)
    assert chosen.shape == (3, 15)
    np.testing.assert_array_equal(chosen, paper_probe.first_decision(model, "painting", 1, plans.observations, search))
    chosen_returns, _ = paper_probe.imagine(model, plans.observations, chosen[:, None], search)
    assert (chosen_returns[:, 0] >= batched[:, 0] - 1e-9).all()
    # fed the real history instead of its own imagination, step by step by hand
    histories = paper_probe.real_histories("painting", 1, plans)
    real = paper_probe.real_reward_probabilities(model, "brush", plans, histories)
    assert real.shape == (3, 2) and ((0 <= real) & (real <= 1)).all()
    for i in range(3):
        seen = histories[i][1]
        assert len(seen) == plans.shortcut_reward_step[i] + 1
        np.testing.assert_allclose(seen[0], plans.observations["brush"][i])
        state = model.reset({"brush": seen[0]})
        for t in range(len(seen) - 1):
            state = model.advance(state, plans.shortcut[i][t:t + 1], {"brush": seen[t + 1][None]})
        last = plans.shortcut[i][len(seen) - 1:len(seen)]
        assert real[i, 1] == pytest.approx(float(model.predict_step(state, last).positive_probability()[0]))
    assert plans.truly_pays(plans.optimal).all()
    assert plans.truly_pays(plans.shortcut).tolist() == plans.shortcut_pays.tolist()


def test_the_probe_runs_and_attaches_the_cells_kept_weighting(tmp_path: Path) -> None:
    from bench import paper_probe
    from model.baselines import make_config, train_baseline

    run = tmp_path / "run"
    # the cell's recorded validation score of q = 1 is the one a model trained as paper.py trains it has
    data = runs.cached_dataset(tmp_path / "data", "painting", 0, 4, 0)
    model = train_baseline("markov_mlp", data, make_config("markov_mlp", max_epochs=2, reward_weighting=1.0), 0)
    scores = runs.validation_scores(model, data, 0)
    trials = [{"reward_weighting": 1.0, **{f"validation_{k}": v for k, v in scores.items()}},
              {"reward_weighting": 0.0, "validation_macro_f1": -1.0}]  # not the model q = 0 gives
    CellStore(run).write(CellKey("markov_mlp", "painting", 0, 4, 0),
                         {**fake_result(4), "details": {"config": {"reward_weighting": 1.0}, "trials": trials},
                          "success": {"cem": {"rate": 0.25}, "cem_oracle": None}})
    out = tmp_path / "probe.json"
    argv = ["--tasks", "painting", "--layouts", "0", "--sizes", "4", "--methods", "markov_mlp",
            "--weightings", "0", "1", "--test-episodes", "3", "--samples", "4", "--max-epochs", "2",
            "--cache", str(tmp_path / "data"), "--cells", str(run), "--out", str(out)]
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # a fresh process on a 2-core machine has two
    try:
        assert paper_probe.main(argv) == 0
        assert torch.get_num_threads() == 2  # given back; the probe trained on one, as the cells (same model, below)
    finally:
        torch.set_num_threads(threads)
    doc = json.loads(out.read_text())
    assert doc["command"].startswith("python bench/paper_probe.py --tasks painting")
    assert [(r["reward_weighting"], r.get("cell_success")) for r in doc["rows"]] == [(0.0, None), (1.0, 0.25)]
    assert [r["same_model_as_cell"] for r in doc["rows"]] == [False, True]
    assert all(r["starts"] == 3 and 0 <= r["prefers_optimal"] + r["prefers_shortcut"] <= 1
               and 0 <= r["reward_probability_shortcut"] <= 1 for r in doc["rows"] if r["compared"])
    assert all(0 <= r["cem_takes_optimal"] <= 1 and 0 <= r["cem_choice_pays"] <= 1
               and 0 <= r["real_reward_probability_shortcut"] <= 1 for r in doc["rows"])
    kept = [e for e in doc["summary"] if e["reward_weighting"] == "kept"]
    assert len(kept) == 1 and kept[0]["cell_success"] == 0.25
    assert paper_probe.main(argv) == 0 and json.loads(out.read_text())["rows"] == doc["rows"]  # seeded
    first = tmp_path / "first.json"
    first.write_text(out.read_text())
    assert paper_probe.main([*argv, "--kept-only"]) == 0
    assert json.loads(out.read_text())["rows"] == doc["rows"][1:]  # the kept weighting alone, the same model
    with pytest.raises(SystemExit):
        paper_probe.main([a for a in argv if a != str(run) and a != "--cells"] + ["--kept-only"])
    # pooled from earlier outputs, nothing trained: the same rows, and a picture
    pooled, png = tmp_path / "pooled.json", tmp_path / "probe.png"
    assert paper_probe.main(["--load", str(first), str(out), "--out", str(pooled), "--plot", str(png)]) == 0
    # the kept weighting's row of the later file replaces the earlier one; the other row stays
    assert json.loads(pooled.read_text())["rows"] == doc["rows"] and png.stat().st_size > 0


def test_the_probe_knows_the_proposed_cells_model_by_its_memory_units() -> None:
    from types import SimpleNamespace

    from bench import paper_probe
    from model.memory import MemoryUnit

    unit = MemoryUnit("M1", "drill", (0.1, 0.2, 0.3), 0.05, "reward")
    model = SimpleNamespace(graph=SimpleNamespace(memory_units=[unit]))
    recorded = {"memory_units": [{"attribute": "drill", "center": [0.1, 0.2, 0.3], "radius": 0.05}]}
    assert paper_probe.same_as_cell("proposed", model, None, 0, None, recorded) is True
    moved = {"memory_units": [{"attribute": "drill", "center": [0.1, 0.3, 0.3], "radius": 0.05}]}
    assert paper_probe.same_as_cell("proposed", model, None, 0, None, moved) is False
    assert paper_probe.same_as_cell("proposed", model, None, 0, None, {"memory_units": []}) is False
    assert paper_probe.same_as_cell("proposed", model, None, 0, None, None) is None


def test_the_proposed_method_is_told_from_the_baselines_by_one_rule_in_the_plot_and_the_figure() -> None:
    from bench import paper, paper_figure

    proposed = ["proposed", "proposed+cem", "proposed+cem_oracle"]
    baselines = ["stacked_history+cem", "markov_mlp+cem_oracle", "gru+cem", "ppo_lstm", "a2c"]
    assert [paper.is_proposed_method(name) for name in proposed + baselines] == [True] * 3 + [False] * 5
    for name in proposed + baselines:
        assert paper_figure.is_proposed({"method": name}) == paper.is_proposed_method(name)
