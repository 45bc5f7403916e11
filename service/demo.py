"""``latchgraph demo``: the paper's experiment end to end on one MuJoCo task layout.

1. explore: random episodes in the simulator (``simulator.collect.collect_dataset``);
2. discover memory units (``model.discovery.discover``);
3. fit the DBN (``model.dbn.fit_dbn``) and score it on fresh random episodes
   (reward recall / precision, the paper's Table I);
4. plan by value iteration (``model.planning.ValueIterationPlanner``);
5. run the policy for ``test_episodes`` episodes (the paper: 200) and render one
   successful episode as a GIF (``simulator.rollout.run_policy``).

Seeds: exploration uses ``seed``, the held-out random episodes ``seed + 1``, the
test episodes ``seed + 2``; discovery and fitting use ``seed``. Same arguments,
same report (timings aside).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.dbn import Evaluation, FitConfig, fit_dbn
from model.discovery import DiscoveryConfig, discover
from model.graph import CausalGraph
from model.planning import ValueIterationConfig, ValueIterationPlanner
from model.progress import ProgressCallback, silent
from simulator.collect import collect_dataset
from simulator.rollout import run_policy

DEMO_FIT = FitConfig(max_epochs=50)
DEMO_EPISODES = {"painting": 300, "tire": 1500}
DEMO_UPDATES_STEPS = 30_000 * DEMO_FIT.max_epochs
"""Fit budget: the epochs of DEMO_FIT on 30k steps (painting's 300 episodes); larger datasets
get fewer epochs (at least 10) for about the same number of gradient updates."""


def _demo_fit(n_steps: int) -> FitConfig:
    epochs = max(10, min(DEMO_FIT.max_epochs, round(DEMO_UPDATES_STEPS / max(n_steps, 1))))
    return FitConfig.from_json({**DEMO_FIT.to_json(), "max_epochs": epochs})
"""Random exploration episodes per task. Tire pays +1 in about 5 % of random episodes and needs
four causes: 300 episodes hold too few successes for the held-out guard to accept them
(measured: 14 successes, no unit), 1500 hold enough (79 successes, the four nuts)."""
"""The demo's fit options (its seed is replaced by the demo's); fewer epochs than the default keep it quick."""


@dataclass
class DemoReport:
    """What one demo run found and achieved."""

    task: str
    """``painting`` or ``tire``."""
    layout: int
    """Layout index of the task."""
    seed: int
    """The demo's seed (exploration; held-out episodes use ``seed + 1``, test episodes ``seed + 2``)."""
    episodes: int
    """Random exploration episodes the model learned from."""
    steps: int
    """Steps in those episodes."""
    graph: CausalGraph
    """The discovered causal graph."""
    evaluation: Evaluation
    """The fitted DBN on ``held_out_episodes`` fresh random episodes."""
    held_out_episodes: int
    """Random episodes the model was scored on."""
    success_rate: float
    """Fraction of ``test_episodes`` episodes of the planned policy that completed the task."""
    test_episodes: int
    """Episodes the planned policy ran."""
    mean_length: float
    """Mean steps per test episode."""
    gif_path: str | None
    """Animation of one successful test episode (``None`` when none succeeded)."""
    out_dir: str
    """Where the graph, the model, the GIF and ``report.json`` are."""
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall-clock time of each stage."""

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "layout": self.layout,
            "seed": self.seed,
            "episodes": self.episodes,
            "steps": self.steps,
            "graph": self.graph.to_json(),
            "evaluation": self.evaluation.to_json(),
            "held_out_episodes": self.held_out_episodes,
            "success_rate": self.success_rate,
            "test_episodes": self.test_episodes,
            "mean_length": self.mean_length,
            "gif_path": self.gif_path,
            "out_dir": self.out_dir,
            "seconds": self.seconds,
        }

    def summary(self) -> str:
        lines = [f"latchgraph demo: {self.task}, layout {self.layout}, seed {self.seed}",
                 f"  exploration      {self.episodes} random episodes, {self.steps} steps"]
        if self.graph.memory_units:
            for unit in self.graph.memory_units:
                centre = ", ".join(f"{x:.3f}" for x in unit.center)
                lines.append(f"  memory unit      {unit.id}: {unit.attribute} in Ball([{centre}], {unit.radius:.3f}) "
                             f"-> {unit.target} (gain {unit.information_gain:.4f} nats)")
        else:
            lines.append("  memory units     none found")
        lines.append(f"  reward parents   {', '.join(self.graph.parents('reward')) or '(none)'}")
        for key, rp in sorted(self.evaluation.reward.items(), key=lambda kv: float(kv[0])):
            recall = "n/a" if rp.recall is None else f"{rp.recall:.3f}"
            precision = "n/a" if rp.precision is None else f"{rp.precision:.3f}"
            lines.append(f"  reward {float(key):<9g} recall {recall} / precision {precision} "
                         f"({rp.n_true} steps in {self.held_out_episodes} held-out episodes)")
        lines.append(f"  log-likelihood   {self.evaluation.log_likelihood_per_step:.3f} nats per held-out step")
        lines.append(f"  planned policy   {100 * self.success_rate:.1f}% success over {self.test_episodes} episodes "
                     f"({self.mean_length:.1f} steps on average)")
        lines.append(f"  animation        {self.gif_path or 'none (no successful episode)'}")
        lines.append(f"  outputs          {self.out_dir}")
        lines.append("  time             " + ", ".join(f"{k} {v:.1f}s" for k, v in self.seconds.items()))
        return "\n".join(lines)


def _span(progress: ProgressCallback, lo: float, hi: float) -> Callable[[str, float, str], None]:
    def callback(stage: str, fraction: float, message: str) -> None:
        progress(stage, lo + (hi - lo) * min(max(float(fraction), 0.0), 1.0), message)

    return callback


def run_demo(
    task: str = "painting",
    layout: int = 0,
    episodes: int | None = None,
    seed: int = 0,
    progress: ProgressCallback = silent,
    out_dir: str | Path | None = None,
    test_episodes: int = 200,
    held_out_episodes: int = 100,
    discovery: DiscoveryConfig | None = None,
    fit: FitConfig | None = None,
    planner: ValueIterationConfig | None = None,
) -> DemoReport:
    """Explore, discover, fit, plan and test on one task layout; writes into ``out_dir``.

    ``out_dir`` defaults to ``runs/demo-<task>-layout<layout>-seed<seed>``.
    """
    if episodes is None:
        episodes = DEMO_EPISODES.get(task, 300)
    n_episodes = episodes
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"demo-{task}-layout{layout}-seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}

    def timed(name: str, fn: Callable[[], Any]) -> Any:
        started = time.perf_counter()
        value = fn()
        seconds[name] = time.perf_counter() - started
        return value

    train = timed("explore", lambda: collect_dataset(task, n_episodes, layout, seed, progress=_span(progress, 0, 0.35)))
    held_out = timed("held-out", lambda: collect_dataset(task, held_out_episodes, layout, seed + 1,
                                                         progress=_span(progress, 0.35, 0.45)))
    discovery_config = DiscoveryConfig.from_json({**(discovery or DiscoveryConfig()).to_json(), "seed": seed})
    graph = timed("discover", lambda: discover(train, discovery_config, _span(progress, 0.45, 0.55)))
    graph.save(out / "graph.json")
    fit_config = FitConfig.from_json({**(fit or _demo_fit(train.n_steps)).to_json(), "seed": seed})
    model = timed("fit", lambda: fit_dbn(train, graph, fit_config, _span(progress, 0.55, 0.8)))
    model.save(out / "model")
    evaluation = timed("evaluate", lambda: model.evaluate(held_out))
    policy = timed("plan", lambda: ValueIterationPlanner(planner or ValueIterationConfig(),
                                                         _span(progress, 0.8, 0.82)).plan(model))
    gif = out / "episode.gif"
    rollout = timed("test", lambda: run_policy(task, layout, policy, test_episodes, seed + 2, render_path=gif,
                                               progress=_span(progress, 0.82, 1.0)))
    succeeded = any(e.success for e in rollout.episodes)
    if not succeeded and gif.exists():
        gif.unlink()  # run_policy renders the first episode when none succeeded; that is not what we show
    report = DemoReport(
        task=task,
        layout=layout,
        seed=seed,
        episodes=train.n_episodes,
        steps=train.n_steps,
        graph=graph,
        evaluation=evaluation,
        held_out_episodes=held_out.n_episodes,
        success_rate=rollout.success_rate,
        test_episodes=len(rollout.episodes),
        mean_length=sum(e.length for e in rollout.episodes) / max(1, len(rollout.episodes)),
        gif_path=str(gif) if succeeded else None,
        out_dir=str(out),
        seconds=seconds,
    )
    (out / "report.json").write_text(json.dumps(report.to_json(), indent=2))
    progress("demo", 1.0, f"{100 * report.success_rate:.1f}% success")
    return report
