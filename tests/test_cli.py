"""The latchgraph command line, run as a user would (a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def latchgraph(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env={**__import__("os").environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)})


def test_example_then_discover_then_graph(tmp_path: Path) -> None:
    data = tmp_path / "paint.npz"
    assert latchgraph("example", "painting", "--episodes", "300", "--seed", "1", "--out", str(data),
                      cwd=tmp_path).returncode == 0
    graph_file = tmp_path / "graph.json"
    run = latchgraph("discover", str(data), "--out", str(graph_file), "--seed", "0", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "M0: tool in Ball([1, 3, 2]" in run.stdout
    assert "stochastic under a Markov model: reward" in run.stdout
    graph = json.loads(graph_file.read_text())
    assert [u["center"] for u in graph["memory_units"]] == [[1.0, 3.0, 2.0]]
    dot = latchgraph("graph", str(graph_file), "--format", "dot", cwd=tmp_path)
    assert dot.returncode == 0 and dot.stdout.startswith("digraph")


def test_discover_options_reach_the_config(tmp_path: Path) -> None:
    data = tmp_path / "paint.json"
    latchgraph("example", "painting", "--episodes", "60", "--out", str(data), cwd=tmp_path)
    out = tmp_path / "g.json"
    run = latchgraph("discover", str(data), "--out", str(out), "--seed", "5", "--estimator", "counts",
                     "--max-parents", "2", "--no-select-parents", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    config = json.loads(out.read_text())["config"]
    assert config["seed"] == 5 and config["max_parents"] == 2 and config["select_parents"] is False


@pytest.mark.parametrize(
    ("content", "suffix", "message"),
    [
        ('{"name": "x", "attributes": [{"name": "a", "dim": 1}], "action_space": {"kind": "discrete", "n": 2}, '
         '"trajectories": [{"observations": {"a": [[0], [1]]}, "actions": [3], "rewards": [0]}]}', ".json",
         "episode 0, field 'trajectories[0].actions'"),
        ("not json", ".json", "not valid JSON"),
        ("PK-not-a-zip", ".npz", "not a readable .npz"),
        ("a,b", ".csv", "unsupported file type"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, content: str, suffix: str, message: str) -> None:
    path = tmp_path / f"bad{suffix}"
    path.write_text(content)
    run = latchgraph("discover", str(path), cwd=tmp_path)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("latchgraph: error:") and message in lines[0]


def test_bad_option_value_is_exit_2(tmp_path: Path) -> None:
    data = tmp_path / "d.npz"
    latchgraph("example", "painting", "--episodes", "10", "--out", str(data), cwd=tmp_path)
    run = latchgraph("discover", str(data), "--holdout-fraction", "1.5", cwd=tmp_path)
    assert run.returncode == 2 and "holdout_fraction" in run.stderr and "Traceback" not in run.stderr


def test_discover_stream_reads_in_chunks(tmp_path: Path) -> None:
    data = tmp_path / "paint.npz"
    assert latchgraph("example", "painting", "--episodes", "400", "--seed", "1", "--out", str(data),
                      cwd=tmp_path).returncode == 0
    out = tmp_path / "g.json"
    run = latchgraph("discover", str(data), "--stream", "--chunk-steps", "5000", "--sample-steps", "20000",
                     "--out", str(out), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "searched on a sample of" in run.stdout and "M0: tool in Ball([1, 3, 2]" in run.stdout
    stream = json.loads(out.read_text())["diagnostics"]["stream"]
    assert stream["chunk_steps"] == 5000 and stream["sample_steps"] < stream["n_steps"]
    bad = latchgraph("discover", str(tmp_path / "x.json"), "--stream", cwd=tmp_path)
    assert bad.returncode != 0 and "--stream reads an .npz" in bad.stderr
