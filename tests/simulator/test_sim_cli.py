"""The ``simulate`` subcommand, as service.cli wires it."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from model.data import load_dataset
from simulator import cli


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="latchgraph")
    cli.add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


@pytest.mark.parametrize(("task", "suffix"), [("painting", ".npz"), ("tire", ".json")])
def test_simulate_writes_a_dataset(task: str, suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / f"data{suffix}"
    args = _parse(["simulate", task, "--episodes", "2", "--layout", "3", "--seed", "4", "--out", str(out)])
    assert args.func is cli.run
    assert args.func(args) == 0
    ds = load_dataset(out)
    assert ds.n_episodes == 2
    assert str(out) in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra",
    [["--layout", "9"], ["--episodes", "0"], ["--seed", "-1"], ["--out", "{tmp}/data.csv"],
     ["--out", "{tmp}/missing/data.json"]],
)
def test_errors_exit_2_with_one_line(extra: list[str], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = ["simulate", "tire", "--episodes", "1", "--out", str(tmp_path / "d.json")]
    argv += [e.format(tmp=tmp_path) for e in extra]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err
    assert not (tmp_path / "d.json").exists()


def test_unknown_task_is_an_argparse_error() -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(["simulate", "juggling", "--out", "x.json"])
    assert exc.value.code == 2
