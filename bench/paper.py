"""Reproduce the paper's evaluation (Table "Recall / Precision", the success-vs-data figure) with its baselines.

    .venv/bin/python bench/paper.py                  # the full grid: days on 2 cores, resumable
    .venv/bin/python bench/paper.py --quick          # a small grid, under 10 minutes on 2 cores
    .venv/bin/python bench/paper.py --out DIR        # results under DIR (default bench/results/paper/)

Methods (``--methods``): ``proposed`` (discovery + DBN + value iteration, as ``service/demo.py``;
also through CEM), the world-model baselines of ``model.baselines`` planned by CEM with and
without the ground-truth optimal path among the candidates, and the model-free ``ppo_lstm``
(sb3-contrib RecurrentPPO) and ``a2c`` (Stable-Baselines3), trained in the MuJoCo task for
the step counts of the data sizes.

For every ``(task, layout, seed)``: random-exploration data (``seed``), held-out random episodes
(``100000 + seed``) for recall / precision, test episodes (``200000 + seed``) for success; data
sizes are nested prefixes of one collection. Each ``(method, task, layout, size, seed)`` result
is one JSON file under ``DIR/cells/`` (skipped on restart); the collected data is cached under
``DIR/data/``. At the end everything is aggregated into ``DIR/../<name of DIR>.json`` (default
``bench/results/paper.json``) and ``.md``, with plots ``docs/img/results_<name of DIR>_<task>.png``.
A directory belongs to one configuration (``DIR/config.json``); another configuration needs another
``--out``. ``--also-selection RULE=DIR`` gives a second selection rule's cells from the same trained
candidates (world-model baselines): a model both rules keep is tested once.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.paper_metrics import (  # noqa: E402
    SELECTIONS,
    CellKey,
    CellStore,
    cell_cpu,
    curves,
    first_reaching,
    fmt_ratio,
    mean_table,
)
from model.baselines import BASELINES  # noqa: E402
from model.planning import CEMConfig  # noqa: E402

MODEL_FREE = ("ppo_lstm", "a2c")
METHODS = ("proposed", *BASELINES, *MODEL_FREE)
LABELS = {
    "proposed": "proposed (VI)",
    "proposed+cem": "proposed (CEM)",
    "lstm+cem": "LSTM (Oh et al.)",
    "gru+cem": "GRU (Oh et al.)",
    "chiappa+cem": "Chiappa et al.",
    "transformer+cem": "Transformer",
    "stacked_history+cem": "Stacking History",
    "markov_mlp+cem": "Markov MLP",
    "ppo_lstm": "PPO-LSTM",
    "a2c": "A2C",
}


@dataclass(frozen=True)
class PaperConfig:
    """The benchmark grid and budgets (``--quick`` is :data:`QUICK`; the default is :data:`FULL`)."""

    tasks: tuple[str, ...] = ("painting", "tire")
    layouts: tuple[int, ...] = (0, 1, 2, 3, 4)
    """The paper averages over five layouts."""
    sizes: tuple[int, ...] = (50, 100, 200, 400, 800)
    """Random-exploration episodes of training data (about 95 steps each)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    test_episodes: int = 200
    """Test episodes per cell (the paper: 200)."""
    held_out_episodes: int = 100
    """Random episodes that score reward recall / precision."""
    methods: tuple[str, ...] = METHODS
    max_epochs: int = 50
    """Epoch budget of the DBN and of every baseline (the demo's DBN budget)."""
    cem_horizon: int = 15
    """Covers every optimal path of both tasks (at most 13 steps)."""
    cem_samples: int = 64
    """Candidate sequences per CEM iteration (elites: an eighth, at most 25). The planner dominates the cost:
    samples x iterations x test episodes x 100 steps model calls per cell."""
    cem_iterations: int = 3
    weightings: tuple[float, ...] = (0.0, 0.5, 1.0)
    """Reward-weighting exponents tried per baseline and cell (the best on its own early-stopping episodes wins)."""
    selection: str = "average_precision"
    """What "best" means: ``average_precision``, ``macro_f1`` or ``planning`` (``Setup.selection``)."""
    validation_episodes: int = 20
    """Simulator episodes planned per candidate weighting with ``selection = planning``."""
    oracle: bool = True
    proposed_cem: bool = True
    modelfree_max_steps: int | None = None
    """Model-free cells beyond this many steps are not run (``None``: all)."""
    ppo: dict[str, Any] = field(default_factory=dict)
    a2c: dict[str, Any] = field(default_factory=dict)
    discovery: dict[str, Any] = field(default_factory=dict)
    """Options of the proposed method's discovery (``DiscoveryConfig`` fields; its seed is the cell's)."""
    fit: dict[str, Any] = field(default_factory=dict)
    """Options of the proposed method's DBN fit (``FitConfig`` fields; ``max_epochs`` and the seed are the
    grid's and the cell's)."""
    baseline: dict[str, Any] = field(default_factory=dict)
    """Options of every world-model baseline's training (``TrainConfig`` fields; ``max_epochs``, the reward
    weighting and the seed are the grid's and the cell's)."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


FULL = PaperConfig()
QUICK = PaperConfig(layouts=(0,), sizes=(50, 150), seeds=(0,), test_episodes=20, held_out_episodes=50,
                    cem_samples=32, cem_iterations=2, weightings=(1.0,), modelfree_max_steps=5000)
"""One layout, two sizes, one seed, 20 test episodes, a cheaper CEM, one reward weighting (balanced), model-free
only at the smaller size; the same epoch budget as the full grid (the DBN underfits with fewer)."""


def setup_of(config: PaperConfig) -> Any:
    from bench.paper_runs import Setup

    cem = CEMConfig(horizon=config.cem_horizon, samples=config.cem_samples, iterations=config.cem_iterations,
                    elites=max(1, min(25, config.cem_samples // 8)))
    return Setup(test_episodes=config.test_episodes, held_out_episodes=config.held_out_episodes,
                 max_epochs=config.max_epochs, cem=cem, weightings=config.weightings, selection=config.selection,
                 validation_episodes=config.validation_episodes, oracle=config.oracle,
                 proposed_cem=config.proposed_cem, ppo=config.ppo, a2c=config.a2c,
                 discovery=config.discovery, fit=config.fit, baseline=config.baseline)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


# -- running the grid ------------------------------------------------------------------------------
def run_grid(config: PaperConfig, out: Path, workers: int = 1, also: dict[str, Path] | None = None
             ) -> dict[str, int]:
    """Run every missing cell of ``config`` under ``out``; returns counts of cells run and skipped.

    ``also`` maps further selection rules to directories of their own: each baseline cell's candidates
    are trained once and every rule's choice is tested there (:func:`bench.paper_runs.run_baseline_rules`).
    The ``(seed, task, layout)`` groups are independent; ``workers > 1`` runs them in that many processes.
    """
    groups = [(seed, task, layout) for seed in config.seeds for task in config.tasks for layout in config.layouts]
    args = [(config, out, *g, also or {}) for g in groups]
    if workers > 1 and len(groups) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(groups)), mp_context=multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(run_group, *zip(*args, strict=True)))
    else:
        results = [run_group(*a) for a in args]
    return {"run": sum(r["run"] for r in results), "skipped": sum(r["skipped"] for r in results)}


def run_group(config: PaperConfig, out: Path, seed: int, task: str, layout: int,
              also: dict[str, Path] | None = None) -> dict[str, int]:
    """Every missing cell of one ``(seed, task, layout)``: all sizes of every method (and of every rule
    in ``also``, in its directory; a cell counts as run where any of its directories lacked it)."""
    from bench.paper_runs import (
        cached_dataset,
        prefix,
        run_baseline_rules,
        run_modelfree,
        run_proposed,
        seeds_of,
    )

    torch.set_num_threads(1)
    store = CellStore(out)
    stores = {config.selection: store, **{rule: CellStore(path) for rule, path in (also or {}).items()}}
    setup = setup_of(config)
    cpu = cpu_record()
    streams = seeds_of(seed)
    keys = [CellKey(m, task, layout, n, seed) for m in config.methods for n in config.sizes]
    missing = [k for k in keys if any(not s.done(k) for s in stores.values())]
    counts = {"run": 0, "skipped": len(keys) - len(missing)}
    if not missing:
        return counts
    data = cached_dataset(out / "data", task, layout, max(config.sizes), streams["train"])
    held_out = cached_dataset(out / "data", task, layout, config.held_out_episodes, streams["held_out"])
    for size in config.sizes:
        train = prefix(data, size)
        for method in [m for m in config.methods if m not in MODEL_FREE]:
            key = CellKey(method, task, layout, size, seed)
            if key not in missing:
                continue
            started = time.perf_counter()
            if method == "proposed":
                results = {config.selection: run_proposed(task, layout, train, held_out, setup, seed)}
            else:  # one training of the candidates gives every rule's cell (the run's own rule first)
                results = run_baseline_rules(method, task, layout, train, held_out, setup, seed, list(stores))
            seconds = time.perf_counter() - started
            for rule, result in results.items():
                result["cell_seconds"] = seconds
                result.update(cpu)
                if not stores[rule].done(key):
                    stores[rule].write(key, result)
            counts["run"] += 1
            shown = ("; ".join(f"{rule}: {summary_line(r)}" for rule, r in results.items()) if len(results) > 1
                     else summary_line(results[config.selection]))
            log(f"{method:16s} {task:8s} l{layout} n{size:<4d} s{seed}: {shown} ({seconds:.0f}s)")
    for method in [m for m in config.methods if m in MODEL_FREE]:
        steps = {n: prefix(data, n).n_steps for n in config.sizes}
        todo = {n: s for n, s in steps.items() if not store.done(CellKey(method, task, layout, n, seed))
                and (config.modelfree_max_steps is None or s <= config.modelfree_max_steps)}
        if not todo:
            continue
        started = time.perf_counter()
        for size, result in run_modelfree(method, task, layout, seed, todo, setup).items():
            result["cell_seconds"] = time.perf_counter() - started
            result.update(cpu)
            store.write(CellKey(method, task, layout, size, seed), result)
            counts["run"] += 1
            log(f"{method:16s} {task:8s} l{layout} n{size:<4d} s{seed}: {summary_line(result)} "
                f"(trained {result['train_seconds']:.0f}s)")
    return counts


def summary_line(result: dict[str, Any]) -> str:
    parts = []
    table = result.get("reward") or {}
    if "1.0" in table:
        parts.append(f"r1 R/P {fmt_ratio(table['1.0']['recall'])}/{fmt_ratio(table['1.0']['precision'])}")
    for variant, s in (result.get("success") or {}).items():
        parts.append(f"{variant} {fmt_ratio(s['rate'])}")
    return ", ".join(parts)


# -- aggregation, tables and plots -----------------------------------------------------------------
def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def cpu_name(cpuinfo: str | None = None) -> str:
    """The CPU's model name (``""`` where /proc/cpuinfo is unreadable). Cells record it: float kernels differ
    between CPU families, so a baseline's gradient-trained model, and a marginal cell, can differ across them."""
    for line in (_cpuinfo() if cpuinfo is None else cpuinfo).splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return ""


CPU_ID_FIELDS = {"cpu family": "family", "model": "model", "stepping": "stepping"}
"""The /proc/cpuinfo fields :func:`cpu_id` joins, in order, and their labels there."""


def cpu_id(cpuinfo: str | None = None) -> str:
    """The first CPU's family, model and stepping (``"family 26 model 2 stepping 1"``; ``""`` where not given).
    Cells record it beside :func:`cpu_name`, which can hide a generation: two machines here both named
    "AMD EPYC" gave other models for the same seed and data."""
    fields: dict[str, str] = {}
    for line in (_cpuinfo() if cpuinfo is None else cpuinfo).splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if not key:  # a blank line ends the first processor's block
            break
        fields[key] = value.strip()
    return " ".join(f"{label} {fields[key]}" for key, label in CPU_ID_FIELDS.items() if key in fields)


def cpu_record() -> dict[str, str]:
    """What cells and a run's ``machine`` record of the CPU (``cpu`` and ``cpu_id``, read back by
    :func:`bench.paper_metrics.cell_cpu`)."""
    return {"cpu": cpu_name(), "cpu_id": cpu_id()}


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Torch on one thread inside the block, the caller's thread count back after it (also on an exception)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


OUTPUT_DIRS = ("docs/img/", "bench/results/")
"""Where benchmark runs write: a new file there is an earlier run's output, not a change of code."""


def code_changed(porcelain: str) -> bool:
    """Whether ``git status --porcelain`` shows a change other than new files under :data:`OUTPUT_DIRS`."""
    for line in porcelain.splitlines():
        status, path = line[:2], line[3:].strip('"')
        if not (status == "??" and path.startswith(OUTPUT_DIRS)):
            return True
    return False


def git_state() -> dict[str, Any]:
    """``git_commit`` (HEAD) and ``git_dirty`` (whether the code differs from it: :func:`code_changed`)."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                                check=False).stdout.strip()
        dirty = code_changed(subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True,
                                            text=True, check=False).stdout)
    except OSError:
        commit, dirty = "", False
    return {"git_commit": commit, "git_dirty": dirty}


def machine(git_at_start: dict[str, Any]) -> dict[str, Any]:
    """Where the run ran. Its code is the tree's at the start (the worker processes import it then), so
    ``git_commit`` and ``git_dirty`` are ``git_at_start``'s; ``git_at_end`` is added where the tree changed
    during the run (a commit, or an edit left uncommitted), so that such a change is not taken for the run's."""
    record = {"nproc": os.cpu_count(), **cpu_record(), "platform": platform.platform(),
              "python": platform.python_version(), "torch": torch.__version__,
              "torch_threads": torch.get_num_threads(), **git_at_start}
    at_end = git_state()
    if at_end != git_at_start:
        record["git_at_end"] = at_end
    return record


def aggregate(config: PaperConfig, out: Path) -> dict[str, Any]:
    """Everything the cells of ``config`` under ``out`` say: tables, curves, sizes reaching 95 %, training times."""
    store = CellStore(out)
    keys = [CellKey(m, t, layout, n, s) for m in config.methods for t in config.tasks for layout in config.layouts
            for n in config.sizes for s in config.seeds]
    cells = store.load(keys)
    curve = curves(cells)
    max_steps = {t: max((p["steps"] for pts in v.values() for p in pts), default=0.0) for t, v in curve.items()}
    reach = {t: {m: first_reaching(pts) for m, pts in v.items()} for t, v in curve.items()}
    train: dict[str, dict[str, dict[int, float]]] = {}
    for cell in cells:
        if cell.get("train_seconds") is None:
            continue
        by = train.setdefault(cell["task"], {}).setdefault(cell["method"], {})
        by.setdefault(int(cell["size"]), []).append(float(cell["train_seconds"]))  # type: ignore[attr-defined]
    train_mean = {t: {m: {n: float(np.mean(v)) for n, v in sizes.items()} for m, sizes in ms.items()}
                  for t, ms in train.items()}
    return {
        "config": config.to_json(),
        "cells": {"expected": len(keys), "found": len(cells)},
        "reward": mean_table(cells),
        "curves": curve,
        "first_95": reach,
        "max_steps": max_steps,
        "train_seconds": train_mean,
        "cell_cpus": dict(sorted(Counter(cell_cpu(cell) for cell in cells).items())),
    }


def markdown(summary: dict[str, Any]) -> str:
    """The tables of ``summary`` as Markdown."""
    lines: list[str] = []
    cfg = summary["config"]
    lines.append(f"Grid: tasks {', '.join(cfg['tasks'])}; layouts {list(cfg['layouts'])}; sizes {list(cfg['sizes'])} "
                 f"episodes; seeds {list(cfg['seeds'])}; {cfg['test_episodes']} test episodes per cell; "
                 f"{cfg['held_out_episodes']} held-out episodes; {summary['cells']['found']}/"
                 f"{summary['cells']['expected']} cells" + (
                     f" (model-free methods only up to {cfg['modelfree_max_steps']} steps)."
                     if cfg.get("modelfree_max_steps") else "."))
    cpus = summary.get("cell_cpus") or {}
    if cpus:
        lines.append("Cells by CPU: " + "; ".join(f"{cpu} {n}" for cpu, n in cpus.items()) + ".")
    lines.append("")
    # per task, the largest size any method has a reward table for (merged runs may differ by task)
    largest = {task: max((int(n) for by_size in summary["reward"].get(task, {}).values() for n in by_size),
                         default=max(cfg["sizes"])) for task in cfg["tasks"]}
    distinct = set(largest.values())
    sizes_text = str(distinct.pop()) if len(distinct) == 1 else ", ".join(f"{t} {n}" for t, n in largest.items())
    lines.append(f"### Reward recall / precision (held-out random episodes, training size {sizes_text} episodes)")
    lines.append("")
    methods = [m for m in cfg["methods"] if m not in MODEL_FREE]
    if not methods:  # a table with no method columns would be malformed Markdown
        lines.append("None: the model-free methods of this run predict no rewards.")
    else:
        lines.append("| task, reward | " + " | ".join(LABELS.get(m if m == "proposed" else f"{m}+cem", m).replace(
            " (VI)", "").replace(" (Oh et al.)", "") for m in methods) + " |")
        lines.append("|---" * (len(methods) + 1) + "|")
        for task in cfg["tasks"]:
            table = summary["reward"].get(task, {})
            for v in ("0.0", "1.0"):
                row = [f"{task} r={v[0]}"]
                for m in methods:
                    cell = _by_int_size(table.get(m, {})).get(largest[task], {}).get(v)
                    row.append("—" if cell is None else f"{fmt_ratio(cell['recall'])} / {fmt_ratio(cell['precision'])}")
                lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("### Success rate vs training data (mean over layouts; ± std over seeds)")
    for task in cfg["tasks"]:
        pts = summary["curves"].get(task, {})
        lines.append("")
        lines.append(f"**{task}**")
        lines.append("")
        lines.append("| method | " + " | ".join(f"n={n}" for n in cfg["sizes"]) + " | first ≥ 95 % |")
        lines.append("|---" * (len(cfg["sizes"]) + 2) + "|")
        for name in sorted(pts, key=_order):
            by_size = {p["size"]: p for p in pts[name]}
            row = [label(name)]
            for n in cfg["sizes"]:
                p = by_size.get(n)
                if p is None:
                    row.append("—")
                else:
                    spread = f" ± {p['std']:.2f}" if p["seeds"] > 1 else ""
                    row.append(f"{p['mean']:.2f}{spread} ({p['steps']:.0f} st)")
            reach = summary["first_95"][task].get(name)
            row.append(f"{reach:.0f} steps" if reach is not None
                       else f"not within {max(p['steps'] for p in pts[name]):.0f} steps")
            lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("### Training wall time (seconds, mean per cell)")
    lines.append("")
    lines.append("| task | method | " + " | ".join(f"n={n}" for n in cfg["sizes"]) + " |")
    lines.append("|---" * (len(cfg["sizes"]) + 2) + "|")
    for task in cfg["tasks"]:
        for m in cfg["methods"]:
            times = _by_int_size(summary["train_seconds"].get(task, {}).get(m, {}))
            if not times:
                continue
            cells = [f"{times[n]:.1f}" if n in times else "—" for n in cfg["sizes"]]
            lines.append(f"| {task} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _by_int_size(by_size: dict[Any, Any]) -> dict[int, Any]:
    """``by_size`` keyed by int sizes: a summary read back from its JSON has them as strings."""
    return {int(n): v for n, v in by_size.items()}


def label(name: str) -> str:
    """Display name of a method variant (``+cem_oracle``: the optimal path among the CEM candidates)."""
    if name.endswith("+cem_oracle"):
        base = name[: -len("_oracle")]
        return LABELS.get(base, base) + " + optimal path"
    return LABELS.get(name, name)


def is_proposed_method(name: str) -> bool:
    """A method variant of the proposed method (VI or CEM, any option suffix), not of a baseline."""
    return name.startswith("proposed")


def _order(name: str) -> tuple[int, str]:
    base = name.split("+")[0]
    return (METHODS.index(base) if base in METHODS else len(METHODS), name)


def draw_curve(ax: Any, points: list[dict[str, Any]], *, color: Any, label: str, dashed: bool, bold: bool,
               marker: str = "o") -> None:
    """One method's success rate against training steps (``points``: steps, mean, std), with a ± std band."""
    x = [q["steps"] for q in points]
    y = np.array([q["mean"] for q in points])
    s = np.array([q["std"] for q in points])
    ax.plot(x, y, marker=marker, ms=3 if marker == "o" else 4, ls="--" if dashed else "-", color=color, label=label,
            lw=2.6 if bold else 1.4)
    if any(s > 0):
        ax.fill_between(x, y - s, y + s, color=color, alpha=0.12)


def dress_axes(ax: Any, title: str, legend_size: float, legend_below: bool = False) -> None:
    """Title, labels, the success range and the legend beside the plot of one panel (or beneath it)."""
    ax.set_title(title)
    ax.set_xlabel("time-steps of training data")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    anchor = (0.0, -0.16) if legend_below else (1.01, 1.0)
    ax.legend(fontsize=legend_size, loc="upper left", bbox_to_anchor=anchor, frameon=False)


def save_figure(fig: Any, path: Path) -> None:
    """The PNG written to ``path`` (its folder made) and the figure closed."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    # "tight" grows the canvas to the legends placed beside the axes, which tight_layout ignores.
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def finish_figure(fig: Any, ax: Any, title: str, path: Path, legend_size: float) -> None:
    """A one-panel figure dressed and written to ``path``."""
    dress_axes(ax, title, legend_size)
    save_figure(fig, path)


def plot(summary: dict[str, Any], path_for: Any) -> list[str]:
    """One PNG per task: success vs training steps, a line per method variant (dashed: optimal path seeded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for task, pts in summary["curves"].items():
        fig, ax = plt.subplots(figsize=(10, 5))
        names = sorted(pts, key=_order)
        colors = {n.replace("+cem_oracle", "+cem"): None for n in names}
        palette = plt.get_cmap("tab10")
        for i, base in enumerate(colors):
            colors[base] = palette(i % 10)
        for name in names:
            p = sorted(pts[name], key=lambda x: x["steps"])
            base = name.replace("+cem_oracle", "+cem")
            draw_curve(ax, p, color=colors[base], label=label(name), dashed=name.endswith("+cem_oracle"),
                       bold=is_proposed_method(base))
        cfg = summary["config"]
        path = Path(path_for(task))
        finish_figure(fig, ax, f"{task}: success vs training time-steps ({len(cfg['layouts'])} layout(s), "
                      f"{len(cfg['seeds'])} seed(s), {cfg['test_episodes']} test episodes)", path, legend_size=7.5)
        written.append(shown_path(path))
    return written


def shown_path(path: Path) -> str:
    """``path`` relative to the checkout it lies in (results JSON must not name a machine's directories)."""
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


# -- the command -----------------------------------------------------------------------------------
def parse(argv: Sequence[str] | None) -> tuple[PaperConfig, Path, Path, int, dict[str, Path]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="the small grid (under 10 minutes on 2 cores)")
    parser.add_argument("--out", type=Path, default=None,
                        help="results directory (default bench/results/paper, with --quick bench/results/paper-quick)")
    parser.add_argument("--plots", type=Path, default=REPO / "docs" / "img", help="where the PNGs go")
    parser.add_argument("--tasks", nargs="+", default=None)
    parser.add_argument("--layouts", nargs="+", type=int, default=None)
    parser.add_argument("--sizes", nargs="+", type=int, default=None, help="training episodes per size")
    parser.add_argument("--seeds", nargs="+", type=int, default=None)
    parser.add_argument("--methods", nargs="+", default=None, choices=METHODS)
    parser.add_argument("--test-episodes", type=int, default=None)
    parser.add_argument("--held-out-episodes", type=int, default=None)
    parser.add_argument("--max-epochs", type=int, default=None)
    parser.add_argument("--cem-samples", type=int, default=None)
    parser.add_argument("--cem-iterations", type=int, default=None)
    parser.add_argument("--weightings", nargs="+", type=float, default=None)
    parser.add_argument("--selection", choices=SELECTIONS, default=None,
                        help="what picks a baseline's reward weighting (default average_precision)")
    parser.add_argument("--validation-episodes", type=int, default=None,
                        help="simulator episodes planned per candidate weighting with --selection planning")
    parser.add_argument("--also-selection", action="append", default=[], metavar="RULE=DIR",
                        help="also test the weighting RULE would choose from the same trained candidates, its cells "
                             "in DIR (world-model baselines only; repeatable)")
    parser.add_argument("--modelfree-max-steps", type=int, default=None)
    parser.add_argument("--discovery", type=json.loads, default=None, metavar="JSON",
                        help='options of the proposed method\'s discovery, e.g. \'{"guard": "crossfit"}\'')
    parser.add_argument("--fit", type=json.loads, default=None, metavar="JSON",
                        help='options of the proposed method\'s DBN fit, e.g. \'{"reward_early_stopping": false}\'')
    parser.add_argument("--baseline", type=json.loads, default=None, metavar="JSON",
                        help='options of every world-model baseline\'s training, e.g. \'{"early_stopping": false}\'')
    parser.add_argument("--no-proposed-cem", action="store_true",
                        help="plan the proposed method with value iteration only (not also with CEM)")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes for independent (seed, task, layout) groups (default: 2 with --quick, else 1)")
    args = parser.parse_args(argv)
    config = QUICK if args.quick else FULL
    overrides = {k: v for k, v in {
        "tasks": args.tasks, "layouts": args.layouts, "sizes": args.sizes, "seeds": args.seeds,
        "methods": args.methods, "test_episodes": args.test_episodes, "held_out_episodes": args.held_out_episodes,
        "max_epochs": args.max_epochs, "cem_samples": args.cem_samples, "cem_iterations": args.cem_iterations,
        "weightings": args.weightings, "selection": args.selection,
        "validation_episodes": args.validation_episodes, "discovery": args.discovery, "fit": args.fit,
        "baseline": args.baseline, "modelfree_max_steps": args.modelfree_max_steps}.items() if v is not None}
    for k in ("tasks", "layouts", "sizes", "seeds", "methods", "weightings"):
        if k in overrides:
            overrides[k] = tuple(overrides[k])
    if args.no_proposed_cem:
        overrides["proposed_cem"] = False
    config = replace(config, **overrides)
    if config.discovery:  # imported only when needed: model.dbn brings in Pyro (~0.2 s)
        from model.discovery import DiscoveryConfig

        _check_options(parser, "--discovery", config.discovery, lambda o: DiscoveryConfig.from_json({**o, "seed": 0}),
                       reserved=("seed",), owner="the cell's")
    if config.fit:
        from model.dbn import FitConfig

        _check_options(parser, "--fit", config.fit, lambda o: FitConfig.from_json({**o, "seed": 0}),
                       reserved=("seed", "max_epochs"), owner="the cell's and --max-epochs'")
    if config.baseline:
        from model.baselines import BASELINES, make_config

        # Valid for every baseline (a Transformer's ``layers`` would not apply to the GRU).
        _check_options(parser, "--baseline", config.baseline, lambda o: [make_config(name, **o) for name in BASELINES],
                       reserved=("max_epochs", "reward_weighting"), owner="--max-epochs' and --weightings'")
    out = args.out or REPO / "bench" / "results" / ("paper-quick" if args.quick else "paper")
    workers = args.workers if args.workers is not None else (2 if args.quick else 1)
    return config, out, args.plots, max(1, workers), _also_selections(parser, args.also_selection, config, out)


def _also_selections(parser: argparse.ArgumentParser, specs: list[str], config: PaperConfig, out: Path
                     ) -> dict[str, Path]:
    """``--also-selection RULE=DIR`` options as ``{rule: directory}``; usage errors for a rule that is not
    one, repeats the run's own or another's, a directory that is the run's or another rule's, and methods
    that choose no weighting."""
    also: dict[str, Path] = {}
    for spec in specs:
        rule, sep, directory = spec.partition("=")
        if not sep or not directory:
            parser.error(f"--also-selection: {spec!r} is not RULE=DIR")
        if rule not in SELECTIONS:
            parser.error(f"--also-selection: {rule!r} is not one of {', '.join(SELECTIONS)}")
        if rule == config.selection or rule in also:
            parser.error(f"--also-selection: {rule} is already this run's selection or given twice")
        path = Path(directory)
        if path.resolve() in {p.resolve() for p in (out, *also.values())}:
            parser.error(f"--also-selection: {directory} is already this run's --out or another rule's")
        also[rule] = path
    if also and any(m not in BASELINES for m in config.methods):
        parser.error("--also-selection: only world-model baselines choose a weighting; "
                     f"not {', '.join(m for m in config.methods if m not in BASELINES)}")
    return also


def _check_options(parser: argparse.ArgumentParser, flag: str, options: dict[str, Any],
                   build: Callable[[dict[str, Any]], Any], reserved: tuple[str, ...], owner: str) -> None:
    """Refuse, as a usage error, ``--discovery``/``--fit``/``--baseline`` options the config class rejects
    (``build`` makes one from them), and the fields the grid sets itself (a seed in the JSON would otherwise
    be silently replaced by the cell's)."""
    from model.errors import ConfigError

    taken = sorted(set(reserved) & set(options))
    if taken:
        parser.error(f"{flag}: {', '.join(taken)} {'is' if len(taken) == 1 else 'are'} {owner}")
    try:
        build(options)
    except ConfigError as exc:
        parser.error(f"{flag}: {exc}")


LEGACY_DEFAULTS: dict[str, Any] = {"selection": "macro_f1", "validation_episodes": 20, "discovery": {}, "fit": {},
                                   "baseline": {}}
"""Options added since the first runs, with the value those runs used (their config.json lacks them)."""


def check_directory(config: PaperConfig, out: Path) -> None:
    """``out`` holds results of ``config`` only: record it there, or refuse a different one."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.json"
    doc = json.loads(json.dumps(config.to_json()))
    if path.exists():
        old = {**LEGACY_DEFAULTS, **json.loads(path.read_text())}
        if old != doc:
            changed = sorted(k for k in set(old) | set(doc) if old.get(k) != doc.get(k))
            raise SystemExit(f"{out} holds results of another configuration (differs in {', '.join(changed)}); "
                             "use another --out")
    else:
        path.write_text(json.dumps(doc, indent=1))


def main(argv: Sequence[str] | None = None) -> int:
    with one_torch_thread():  # as every cell trains (run_group)
        return benchmark(argv)


def benchmark(argv: Sequence[str] | None) -> int:
    config, out, plots, workers, also = parse(argv)
    check_directory(config, out)
    for rule, directory in also.items():
        check_directory(replace(config, selection=rule), directory)
    git_at_start = git_state()
    started = time.perf_counter()
    log(f"paper benchmark -> {out}" + "".join(f", {rule} -> {d}" for rule, d in also.items()))
    counts = run_grid(config, out, workers, also)
    run = {**counts, "workers": workers, "wall_seconds": time.perf_counter() - started,
           "command": shlex.join(["python", "bench/paper.py", *(sys.argv[1:] if argv is None else argv)])}
    if also:
        run["also_selection"] = {rule: shown_path(d) for rule, d in also.items()}
    for rule, directory in {config.selection: out, **also}.items():
        report(replace(config, selection=rule), directory, plots, git_at_start,
               run if directory == out else {**run, "also_of": shown_path(out)})
    log(f"{counts['run']} cells run, {counts['skipped']} skipped, {run['wall_seconds']:.0f}s")
    return 0


def report(config: PaperConfig, out: Path, plots: Path, git_at_start: dict[str, Any], run: dict[str, Any]) -> None:
    """Write ``out``'s summary (JSON and Markdown beside it, and its plots) and print the Markdown."""
    summary = aggregate(config, out)
    summary["machine"] = machine(git_at_start)
    summary["run"] = run
    summary["plots"] = plot(summary, lambda task: plots / f"results_{out.name.replace('-', '_')}_{task}.png")
    target = out.parent / f"{out.name}.json"
    target.write_text(json.dumps(summary, indent=1))
    (out.parent / f"{out.name}.md").write_text(markdown(summary))
    log(f"wrote {target} and {out.parent / (out.name + '.md')}")
    print(markdown(summary))


if __name__ == "__main__":
    raise SystemExit(main())
