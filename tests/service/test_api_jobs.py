"""Jobs over real HTTP: the discover flow (upload -> job -> events -> model -> graph -> predict),
idempotency, cancellation, conflicts, and recovery after the server is killed mid-job."""

from __future__ import annotations

import io
import os
import sqlite3
import time
import xml.etree.ElementTree as ET

import httpx
import numpy as np
import pytest

from model.memory import MemoryUnit, latch_trace
from service.errors import ClientError


def test_discover_flow(client, server, painting_grid, fast_config):
    dataset = client.upload_dataset(painting_grid, name="grid")
    assert dataset["n_steps"] == painting_grid.n_steps and dataset["sha256"] == painting_grid.sha256
    again = httpx.post(server.url + "/v1/datasets", files={"file": ("d.npz", painting_grid.to_npz_bytes())})
    assert again.status_code == 200 and again.json()["id"] == dataset["id"]

    first = client.submit_job(dataset["id"], fast_config, idempotency_key="flow-1")
    assert first["state"] in ("queued", "running") and first["kind"] == "discover"
    assert client.submit_job(dataset["id"], fast_config, idempotency_key="flow-1")["id"] == first["id"]
    with pytest.raises(ClientError) as err:
        client.submit_job(dataset["id"], {"seed": 1}, idempotency_key="flow-1")
    assert err.value.status == 409

    events = list(client.events(first["id"], timeout=300))
    assert events[0][0] == "state" and events[-1][0] == "state"
    assert events[-1][1]["state"] == "succeeded", events[-1]
    fractions = [e["progress"]["fraction"] for _, e in events]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert {"running", "succeeded"} <= {e["state"] for _, e in events}
    job = client.get_job(first["id"])
    assert job["started_at"] and job["finished_at"] and job["error"] is None
    model_id = job["result"]["model_id"]

    model = client.get_model(model_id)
    assert model["dataset_id"] == dataset["id"] and model["job_id"] == job["id"]
    assert model["config"]["fit"]["max_epochs"] == 30
    assert model["metrics"]["reward"]["1.0"]["recall"] >= 0.9
    (unit,) = model["summary"]["memory_units"]
    assert unit["attribute"] == "tool" and np.allclose(unit["center"], [1, 3, 2], atol=0.5)

    graph = client.get_graph(model_id)
    assert graph["memory_units"] == model["summary"]["memory_units"]
    reward = next(v for v in graph["variables"] if v["id"] == "reward")
    assert unit["id"] in reward["parents"]
    svg = ET.fromstring(client.get_graph_svg(model_id))
    text = " ".join(t.text or "" for t in svg.iter("{http://www.w3.org/2000/svg}text"))
    assert f"{unit['id']}  memory unit" in text and "tool entered Ball(c, r)" in text
    assert "r = " in text and "c = [1, 3, 2]" in text
    titles = {t.text for t in svg.iter("{http://www.w3.org/2000/svg}title")}
    assert f"{unit['id']} -> reward" in titles

    # Predictions along recorded episodes: the latch follows the history, the reward follows the latch.
    episodes = [painting_grid.episode(i) for i in range(8)]
    answer = client.predict(model_id, [{"observations": {"tool": ep.observations["tool"]}, "actions": ep.actions}
                                       for ep in episodes])
    ball = MemoryUnit(unit["id"], "tool", tuple(unit["center"]), unit["radius"], "reward")
    for ep, pred in zip(episodes, answer["predictions"], strict=True):
        rows = ep.observations["tool"]
        expected = latch_trace(ball.inside(rows), np.array([0, len(rows)]))[: ep.length]
        assert pred["memory"][unit["id"]] == expected.tolist()
        probs = np.array(pred["reward"]["probabilities"])
        assert probs.shape == (ep.length, 2) and np.allclose(probs.sum(axis=1), 1)
        assert pred["reward"]["support"] == [0.0, 1.0]
        predicted = np.array(pred["reward"]["support"])[probs.argmax(axis=1)]
        assert (predicted == ep.rewards).mean() >= 0.98
        assert np.array(pred["observations"]["tool"]["mean"]).shape == (ep.length, 3)

    assert [j["id"] for j in client.list_jobs(state="succeeded")["items"]] == [job["id"]]
    client.delete_model(model_id)
    with pytest.raises(ClientError) as err:
        client.get_model(model_id)
    assert err.value.status == 404


def test_cancel_and_conflicts(client, painting_grid, slow_config, wait_state):
    dataset = client.upload_dataset(painting_grid)
    running = client.submit_job(dataset["id"], slow_config)
    wait_state(client, running["id"], ("running",))
    queued = client.submit_job(dataset["id"], {**slow_config, "seed": 7})
    assert client.get_job(queued["id"])["state"] == "queued"  # one worker, busy

    with pytest.raises(ClientError) as err:
        client.delete_dataset(dataset["id"])
    assert err.value.status == 409 and "cancel" in err.value.problem["detail"]

    assert client.cancel_job(queued["id"])["state"] == "cancelled"
    assert client.cancel_job(running["id"])["state"] in ("cancelling", "cancelled")
    done = wait_state(client, running["id"], ("cancelled",), timeout=60)
    assert done["finished_at"] and done["result"] is None
    time.sleep(1.0)
    assert client.get_job(queued["id"])["state"] == "cancelled"  # never started
    client.delete_dataset(dataset["id"])
    with pytest.raises(ClientError) as err:
        client.get_dataset(dataset["id"])
    assert err.value.status == 404


def test_video_of_an_unfinished_rollout_is_a_conflict(client, slow_config, fast_config, wait_state):
    data = client.wait_job(client.simulate("painting", episodes=8, layout=0, seed=3)["id"], timeout=300)
    assert data["state"] == "succeeded", data
    dataset_id = data["result"]["dataset_id"]
    fitted = client.wait_job(client.submit_job(dataset_id, fast_config)["id"], timeout=300)
    assert fitted["state"] == "succeeded", fitted
    busy = client.submit_job(dataset_id, slow_config)  # the one worker is busy: the rollout waits
    wait_state(client, busy["id"], ("running",))
    rollout = client.rollout(fitted["result"]["model_id"], "painting", episodes=1, render=True)
    assert client.get_job(rollout["id"])["state"] == "queued"
    with pytest.raises(ClientError) as err:
        client.get_video(rollout["id"])
    assert err.value.status == 409 and "queued" in err.value.problem["detail"]
    with pytest.raises(ClientError) as err:
        client.get_video(busy["id"])  # a discover job has no video
    assert err.value.status == 404
    client.cancel_job(rollout["id"])
    client.cancel_job(busy["id"])
    wait_state(client, busy["id"], ("cancelled",), timeout=60)
    with pytest.raises(ClientError) as err:
        client.get_video(rollout["id"])  # cancelled: never rendered
    assert err.value.status == 404 and "cancelled" in err.value.problem["detail"]


def test_a_big_dataset_is_discovered_from_its_file_in_chunks(start_server, tmp_path, painting_grid, fast_config):
    """Above LATCHGRAPH_STREAM_MIN_STEPS the job streams the stored file (set low here to see it)."""
    server = start_server(tmp_path / "streamed", stream_min_steps=str(painting_grid.n_steps))
    with server.client() as client:
        dataset = client.upload_dataset(painting_grid, name="big")  # stored chunk by chunk
        assert (dataset["sha256"], dataset["n_steps"], dataset["name"]) == (painting_grid.sha256,
                                                                           painting_grid.n_steps, "big")
        assert client.upload_dataset(painting_grid)["id"] == dataset["id"]  # the same content: the same record
        with np.load(io.BytesIO(painting_grid.to_npz_bytes())) as archive:
            members = {k: archive[k] for k in archive.files}
        members["obs.tool"][-3] = np.nan  # in the last episode
        buffer = io.BytesIO()
        np.savez(buffer, **members)
        refused = httpx.post(server.url + "/v1/datasets", files={"file": ("bad.npz", buffer.getvalue())})
        assert refused.status_code == 422, refused.text
        assert f"episode {painting_grid.n_episodes - 1}" in refused.json()["detail"]
        del members["meta"]
        buffer = io.BytesIO()
        np.savez(buffer, **members)
        refused = httpx.post(server.url + "/v1/datasets", files={"file": ("no-meta.npz", buffer.getvalue())})
        assert refused.status_code == 422 and "meta" in refused.json()["detail"]
        assert client.list_datasets()["total"] == 1 and not list((server.data_dir / "tmp").glob("*"))
        job = client.wait_job(client.submit_job(dataset["id"], fast_config)["id"], timeout=300)
        assert job["state"] == "succeeded", job
        graph = client.get_graph(job["result"]["model_id"])
        stream = graph["diagnostics"]["stream"]
        assert stream["n_steps"] == painting_grid.n_steps and stream["checks"]["reward"]["kept"]
        assert [u["attribute"] for u in graph["memory_units"]] == ["tool"]
        assert graph["dataset_sha256"] == dataset["sha256"]
        model = client.get_model(job["result"]["model_id"])
        assert model["metrics"]["reward"]["1.0"]["recall"] >= 0.9
    small = start_server(tmp_path / "in-memory", stream_min_steps=str(painting_grid.n_steps + 1))
    with small.client() as client:
        dataset = client.upload_dataset(painting_grid)
        job = client.wait_job(client.submit_job(dataset["id"], fast_config)["id"], timeout=300)
        assert "stream" not in client.get_graph(job["result"]["model_id"])["diagnostics"]


def _worker_pid(data_dir, job_id: str) -> int:
    with sqlite3.connect(data_dir / "latchgraph.db") as db:
        return db.execute("SELECT worker_pid FROM jobs WHERE id=?", (job_id,)).fetchone()[0]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:  # a zombie has exited
        return fh.read().split(") ")[-1][0] != "Z"


def test_restart_after_a_crash(start_server, tmp_path, painting_grid, fast_config, slow_config, wait_state):
    data_dir = tmp_path / "crash"
    first = start_server(data_dir)
    with first.client() as c:
        dataset = c.upload_dataset(painting_grid)
        done = c.wait_job(c.submit_job(dataset["id"], fast_config)["id"], timeout=300)
        assert done["state"] == "succeeded"
        model_id = done["result"]["model_id"]
        graph_before = c.get_graph(model_id)
        interrupted = c.submit_job(dataset["id"], slow_config)
        wait_state(c, interrupted["id"], ("running",))
        waiting = c.submit_job(dataset["id"], {**slow_config, "seed": 3})
    worker = _worker_pid(data_dir, interrupted["id"])
    first.kill()

    deadline = time.monotonic() + 20
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(worker), "the orphaned job worker kept running"

    second = start_server(data_dir)
    with second.client() as c:
        job = c.get_job(interrupted["id"])
        assert job["state"] == "failed" and job["finished_at"]
        assert job["error"]["type"] == "urn:latchgraph:problem:interrupted"
        assert "server stopped" in job["error"]["detail"]
        # Nothing finished was lost: the dataset, the earlier job and its model (files checked by sha256).
        assert c.get_dataset(dataset["id"])["sha256"] == painting_grid.sha256
        assert c.get_job(done["id"])["state"] == "succeeded"
        assert c.get_graph(model_id) == graph_before
        ep = painting_grid.episode(0)
        assert c.predict(model_id, [{"observations": {"tool": ep.observations["tool"]}, "actions": ep.actions}])
        # The job that was still queued never started: it is submitted again, and runs.
        wait_state(c, waiting["id"], ("running",), timeout=120)
        c.cancel_job(waiting["id"])
        assert wait_state(c, waiting["id"], ("cancelled",), timeout=60)["state"] == "cancelled"


def test_corrupted_model_files_are_detected(start_server, tmp_path, painting_grid, fast_config):
    srv = start_server(tmp_path / "corrupt")
    with srv.client() as c:
        dataset = c.upload_dataset(painting_grid)
        model_id = c.wait_job(c.submit_job(dataset["id"], fast_config)["id"], timeout=300)["result"]["model_id"]
        graph_file = tmp_path / "corrupt" / "models" / model_id / "graph.json"
        graph_file.write_text(graph_file.read_text().replace('"version": 1', '"version": 1 '))
        response = httpx.get(f"{srv.url}/v1/models/{model_id}/graph")
        assert response.status_code == 500
        assert response.json()["type"] == "urn:latchgraph:problem:storage"
        assert "Traceback" not in response.text
