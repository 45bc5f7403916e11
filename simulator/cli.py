"""``latchgraph simulate``: collect a dataset from a robot task.

``service.cli`` adds the subcommand with :func:`add_parser` and dispatches to
``args.func`` (= :func:`run`). ``python -m simulator.cli simulate ...`` works on its own.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from model.data import save_dataset
from model.errors import ConfigError, DatasetError
from model.progress import ProgressCallback, silent
from simulator.collect import DEFAULT_EPISODES, collect_dataset
from simulator.rollout import POLICIES
from simulator.tasks import TASKS

SUFFIXES = (".json", ".npz")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``simulate`` on an ``argparse`` subparsers object; returns its parser."""
    parser = subparsers.add_parser(
        "simulate",
        help="collect a dataset from a MuJoCo robot task",
        description="Run a policy (uniformly random by default) on a robot task and save the episodes "
        "(tool tip position, actions, rewards) as .json or .npz.",
    )
    parser.add_argument("task", choices=sorted(TASKS), help="the task")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes to run (default: %(default)s)")
    parser.add_argument("--layout", type=int, default=0, help="object layout, 0-4 (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--out", type=Path, required=True, help="output file, .json or .npz")
    parser.add_argument("--policy", choices=POLICIES, default="random", help="policy (default: %(default)s)")
    parser.set_defaults(func=run)
    return parser


@contextmanager
def _progress_bar(enabled: bool) -> Iterator[ProgressCallback]:
    """A tqdm bar driven by progress callbacks, or :func:`silent`."""
    if not enabled:
        yield silent
        return
    from tqdm import tqdm

    bar = tqdm(total=1000, unit="‰", file=sys.stderr, leave=False, bar_format="{desc} {bar} {percentage:3.0f}%")

    def update(stage: str, fraction: float, message: str) -> None:
        bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        bar.set_description_str(f"{stage}: {message}", refresh=False)
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()


def run(args: argparse.Namespace) -> int:
    """Execute ``simulate``; 0 on success, 2 on a configuration or dataset error."""
    try:
        out = Path(args.out)
        if out.suffix.lower() not in SUFFIXES:
            raise ConfigError(f"--out must end in .json or .npz, got {str(out)!r}", field="out")
        if not out.parent.exists():
            raise ConfigError(f"the folder {str(out.parent)!r} does not exist", field="out")
        with _progress_bar(sys.stderr.isatty()) as progress:
            dataset = collect_dataset(args.task, args.episodes, args.layout, args.seed, args.policy, progress)
        save_dataset(dataset, out)
    except (ConfigError, DatasetError) as exc:
        print(f"latchgraph simulate: error: {exc}", file=sys.stderr)
        return 2
    successes = int((dataset.rewards > 0).sum())
    print(f"wrote {out}: {dataset.n_episodes} episodes, {dataset.n_steps} steps, {successes} successful, "
          f"sha256 {dataset.sha256[:12]}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (``python -m simulator.cli simulate ...``)."""
    parser = argparse.ArgumentParser(prog="latchgraph")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    return func(args)


if __name__ == "__main__":
    sys.exit(main())
