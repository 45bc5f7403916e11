"""``service.demo.run_demo``: the pipeline's plumbing on a stand-in simulator, and once for real in MuJoCo."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from model.dbn import DBNModel, FitConfig
from model.planning_synthetic import run_grid_policy
from model.synthetic import GridTask, generate
from service import demo


def test_demo_pipeline_on_a_gridded_stand_in(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """collect -> discover -> fit -> plan -> test, with the synthetic painting grid in place of MuJoCo."""
    task = GridTask.painting()
    calls: dict[str, Any] = {}

    def collect(name: str, episodes: int, layout: int, seed: int, progress: Any) -> Any:
        calls.setdefault("collect", []).append((name, episodes, layout, seed))
        progress("simulate", 1.0, "done")
        return generate(task, episodes, seed=seed)

    def rollout(name: str, layout: int, policy: Any, episodes: int, seed: int, render_path: Path,
                progress: Any) -> Any:
        calls["rollout"] = (name, layout, episodes, seed)
        result = run_grid_policy(task, policy, episodes, seed)
        Path(render_path).write_bytes(b"GIF89a stand-in")
        runs = [SimpleNamespace(success=ok, length=n) for ok, n in zip(result.success, result.lengths, strict=True)]
        return SimpleNamespace(episodes=runs, success_rate=result.success_rate)

    monkeypatch.setattr(demo, "collect_dataset", collect)
    monkeypatch.setattr(demo, "run_policy", rollout)
    stages: list[tuple[str, float]] = []
    report = demo.run_demo("painting", 2, episodes=300, seed=4, out_dir=tmp_path / "run", test_episodes=50,
                           held_out_episodes=100, fit=FitConfig(max_epochs=30),
                           progress=lambda s, f, m: stages.append((s, f)))
    assert calls["collect"] == [("painting", 300, 2, 4), ("painting", 100, 2, 5)]
    assert calls["rollout"] == ("painting", 2, 50, 6)
    assert [u.attribute for u in report.graph.memory_units] == ["tool"]
    assert report.evaluation.reward["1.0"].recall >= 0.99
    assert report.success_rate >= 0.99
    assert report.gif_path == str(tmp_path / "run" / "episode.gif")
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    saved = json.loads((tmp_path / "run" / "report.json").read_text())
    assert saved["success_rate"] == report.success_rate and saved["graph"] == report.graph.to_json()
    assert DBNModel.load(tmp_path / "run" / "model").graph.to_json() == report.graph.to_json()
    text = report.summary()
    assert "memory unit      M0: tool in Ball(" in text and "100.0% success over 50 episodes" in text


@pytest.mark.slow
def test_demo_paints_in_mujoco(tmp_path: Path) -> None:
    report = demo.run_demo("painting", 1, seed=0, out_dir=tmp_path)
    assert len(report.graph.memory_units) == 1
    assert report.evaluation.reward["1.0"].recall >= 0.99 and report.evaluation.reward["1.0"].precision >= 0.99
    assert report.success_rate >= 0.99 and report.test_episodes == 200
    assert report.gif_path is not None and Path(report.gif_path).read_bytes()[:6] == b"GIF89a"
    assert "success over 200 episodes" in report.summary()
