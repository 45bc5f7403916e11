"""The ``latchgraph`` command line.

    latchgraph discover DATASET [--out graph.json] [--seed N] [--estimator counts|kde] ...
    latchgraph graph GRAPH.json [--format json|dot|svg]
    latchgraph example painting|tire [--episodes N] [--out data.npz]   (gridded synthetic data)
    latchgraph simulate painting|tire --episodes N --layout K --seed S --out data.npz
    latchgraph demo [--task painting|tire] [--layout K] [--episodes N]
    latchgraph serve [--host 127.0.0.1] [--port 8000]
    latchgraph bench paper [--quick]

Bad input gives a one-line error on stderr and exit status 2, never a traceback.
Every option of ``discover`` is a field of :class:`model.discovery.DiscoveryConfig`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from model.errors import LatchgraphError

EXIT_BAD_INPUT = 2


class ProgressBar:
    """A tqdm bar driven by ``progress(stage, fraction, message)``; silent when stderr is no terminal."""

    def __init__(self, enabled: bool | None = None) -> None:
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._bar: Any = None

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        if not self.enabled:
            return
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=1000, file=sys.stderr, leave=False, bar_format="{l_bar}{bar}| {elapsed}")
        self._bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self._bar.set_description_str(f"{stage}: {message}"[:60])
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _add_config_flags(parser: argparse.ArgumentParser, config_type: type, skip: Sequence[str] = ()) -> None:
    """One ``--flag`` per dataclass field, help text from the field's docstring."""
    docs = _field_docs(config_type)
    hints = typing.get_type_hints(config_type)
    for field in dataclasses.fields(config_type):
        if field.name in skip:
            continue
        flag = "--" + field.name.replace("_", "-")
        hint = hints[field.name]
        default = field.default
        help_text = f"{docs.get(field.name, '')} (default: {default})"
        if hint is bool:
            parser.add_argument(flag, dest=field.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text)
        elif typing.get_origin(hint) is tuple:
            parser.add_argument(flag, dest=field.name, type=float, nargs=2, default=None, help=help_text)
        else:
            parser.add_argument(flag, dest=field.name, type=_scalar_type(hint), default=None, help=help_text)


def _scalar_type(hint: Any) -> Callable[[str], Any]:
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return str
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return _scalar_type(inner[0])
    return hint if hint in (int, float, str) else str


def _field_docs(config_type: type) -> dict[str, str]:
    """Field docstrings (the string literal after each field) of a dataclass."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(config_type))
    docs: dict[str, str] = {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    for node, after in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
                docs[node.target.id] = str(after.value.value).replace("%", "%%")
    return docs


def _config_from_args(config_type: type, args: argparse.Namespace) -> Any:
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(config_type)
              if getattr(args, f.name, None) is not None}
    if "temperature" in values:
        values["temperature"] = tuple(values["temperature"])
    return config_type(**values)


# -- commands ---------------------------------------------------------------------------------------
def cmd_discover(args: argparse.Namespace) -> int:
    from model.data import load_dataset
    from model.discovery import DiscoveryConfig, describe, discover

    config = _config_from_args(DiscoveryConfig, args)
    if args.stream:
        from model.streaming import StreamOptions, discover_npz

        if not str(args.dataset).endswith(".npz"):
            raise LatchgraphError("--stream reads an .npz dataset (write one with Dataset.to_npz_bytes or NpzWriter)")
        bar = ProgressBar()
        try:
            graph = discover_npz(args.dataset, config, _config_from_args(StreamOptions, args), bar)
        finally:
            bar.close()
        stream = graph.diagnostics["stream"]
        summary = (f"dataset {args.dataset}: {stream['n_episodes']} episodes, {stream['n_steps']} steps "
                   f"(searched on a sample of {stream['sample_episodes']} episodes, {stream['sample_steps']} steps)")
    else:
        dataset = load_dataset(args.dataset)
        bar = ProgressBar()
        try:
            graph = discover(dataset, config, bar)
        finally:
            bar.close()
        summary = f"dataset {dataset.name}: {dataset.n_episodes} episodes, {dataset.n_steps} steps"
    out = Path(args.out)
    graph.save(out)
    print(summary)
    print(describe(graph))
    print(f"graph written to {out}")
    return 0


def cmd_graph(args: argparse.Namespace) -> int:
    from model.graph import CausalGraph

    graph = CausalGraph.load(args.graph)
    if args.format == "dot":
        sys.stdout.write(graph.to_dot())
    elif args.format == "svg":
        from service.graph_svg import render_svg  # provided by the service package

        sys.stdout.write(render_svg(graph))
    else:
        sys.stdout.write(json.dumps(graph.to_json(), indent=2) + "\n")
    return 0


def cmd_example(args: argparse.Namespace) -> int:
    from model.data import save_dataset
    from model.synthetic import GridTask, SyntheticOptions, generate

    task = GridTask.painting() if args.task == "painting" else GridTask.tire()
    options = SyntheticOptions(noise=args.noise)
    dataset = generate(task, args.episodes, seed=args.seed, options=options, name=f"example-{args.task}")
    save_dataset(dataset, args.out)
    events = ", ".join(str(e) for e in task.events)
    print(f"wrote {args.out}: {dataset.n_episodes} episodes, {dataset.n_steps} steps of gridded {args.task} "
          f"(hidden causes at cells {events})")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from service.demo import run_demo

    bar = ProgressBar()
    kwargs: dict[str, Any] = {"task": args.task, "layout": args.layout, "seed": args.seed, "progress": bar}
    if args.episodes is not None:
        kwargs["episodes"] = args.episodes
    if args.out is not None:
        kwargs["out_dir"] = args.out
    try:
        report = run_demo(**kwargs)
    finally:
        bar.close()
    print(report.summary())
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from service.server import serve

    serve(host=args.host, port=args.port)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    import runpy

    script = Path(__file__).resolve().parent.parent / "bench" / f"{args.suite}.py"
    if not script.exists():
        raise LatchgraphError(f"no benchmark suite {args.suite!r} ({script} is missing)")
    sys.argv = [str(script)] + (["--quick"] if args.quick else [])
    runpy.run_path(str(script), run_name="__main__")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from model.discovery import DiscoveryConfig
    from model.streaming import StreamOptions

    parser = argparse.ArgumentParser(prog="latchgraph", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("discover", help="find memory units in a dataset (.json or .npz)")
    p.add_argument("dataset")
    p.add_argument("--out", default="graph.json", help="where to write the causal graph (default: graph.json)")
    p.add_argument("--stream", action="store_true",
                   help="read the .npz in chunks (datasets bigger than memory): search on a sample, check on all")
    _add_config_flags(p, DiscoveryConfig)
    _add_config_flags(p, StreamOptions)
    p.set_defaults(func=cmd_discover)

    p = sub.add_parser("graph", help="print a causal graph as JSON, DOT or SVG")
    p.add_argument("graph")
    p.add_argument("--format", choices=["json", "dot", "svg"], default="json")
    p.set_defaults(func=cmd_graph)

    p = sub.add_parser("example", help="write a gridded synthetic dataset with a known hidden cause")
    p.add_argument("task", choices=["painting", "tire"])
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0, help="std of Gaussian observation noise (cells)")
    p.add_argument("--out", default="example.npz")
    p.set_defaults(func=cmd_example)

    try:
        from simulator.cli import add_parser as add_simulate_parser
    except ImportError:  # the simulator needs MuJoCo; everything else works without it
        add_simulate_parser = None
    if add_simulate_parser is not None:
        add_simulate_parser(sub)

    p = sub.add_parser("demo", help="explore a MuJoCo task, discover, fit, plan and evaluate")
    p.add_argument("--task", choices=["painting", "tire"], default="painting")
    p.add_argument("--layout", type=int, default=0)
    p.add_argument("--episodes", type=int, default=None, help="exploration episodes (default: per task)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="directory for the graph, model and GIF")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("serve", help="run the HTTP service")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("bench", help="run a benchmark suite from bench/")
    p.add_argument("suite", help="e.g. paper, discovery")
    p.add_argument("--quick", action="store_true")
    p.set_defaults(func=cmd_bench)
    return parser


def _limit_torch_threads() -> None:
    """One torch thread unless LATCHGRAPH_TORCH_THREADS says otherwise: discovery's tensors are
    small, and intra-op threads that spin against other processes cost far more than they give
    (measured: discovery of 49k steps, 2.9 s with one thread, 14.7 s with two on a busy 2-core box)."""
    import os

    import torch

    torch.set_num_threads(int(os.environ.get("LATCHGRAPH_TORCH_THREADS", "1")))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("discover", "demo", "bench", "simulate"):
        _limit_torch_threads()
    try:
        return int(args.func(args) or 0)
    except LatchgraphError as exc:
        print(f"latchgraph: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:
        from service.errors import ServiceError

        if not isinstance(exc, ServiceError):
            raise
        print(f"latchgraph: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("latchgraph: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
