"""Every error status the API returns, as RFC 9457 problem details over real HTTP."""

from __future__ import annotations

import io
import json
import socket

import httpx
import numpy as np
import pytest

PROBLEM = "application/problem+json"
MISSING = "ds_0000000000000000"


def problem(response: httpx.Response, status: int) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status
    assert body["type"].startswith("urn:latchgraph:problem:")
    assert body["title"] and body["detail"]
    assert "Traceback" not in response.text and 'File "' not in response.text
    return body


@pytest.fixture
def http(server):
    with httpx.Client(base_url=server.url, timeout=30) as c:
        yield c


def tiny_json() -> dict:
    return {"name": "tiny", "attributes": [{"name": "pos", "dim": 1}], "action_space": {"kind": "discrete", "n": 2},
            "trajectories": [{"observations": {"pos": [[0.0], [1.0], [0.0]]}, "actions": [1, 0],
                              "rewards": [0.0, 1.0]}]}


# -- 400 ---------------------------------------------------------------------------------------
def test_unreadable_json_is_400(http):
    body = problem(http.post("/v1/datasets", content=b'{"name": ', headers={"content-type": "application/json"}),
                   400)
    assert "JSON" in body["detail"]
    problem(http.post("/v1/jobs", content=b"{oops", headers={"content-type": "application/json"}), 400)


def test_broken_multipart_is_400(http):
    for content_type in ("multipart/form-data", "multipart/form-data; boundary=zz"):
        problem(http.post("/v1/datasets", content=b"--zz\r\nContent-Disposition: form-data; name=\"file\"\r\n",
                          headers={"content-type": content_type}), 400)


# -- 404 ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("method,path", [
    ("GET", f"/v1/datasets/{MISSING}"), ("DELETE", f"/v1/datasets/{MISSING}"),
    ("GET", "/v1/jobs/job_0000000000000000"), ("POST", "/v1/jobs/job_0000000000000000/cancel"),
    ("GET", "/v1/jobs/job_0000000000000000/events"),
    ("GET", "/v1/models/mdl_0000000000000000"), ("GET", "/v1/models/mdl_0000000000000000/graph"),
    ("GET", "/v1/models/mdl_0000000000000000/graph.svg"), ("DELETE", "/v1/models/mdl_0000000000000000"),
    ("GET", "/v1/rollouts/job_0000000000000000/video"), ("GET", "/v1/no-such-route"),
])
def test_unknown_ids_are_404(http, method, path):
    problem(http.request(method, path), 404)


def test_unknown_references_in_bodies_are_404(http):
    body = problem(http.post("/v1/jobs", json={"kind": "discover", "dataset_id": MISSING}), 404)
    assert MISSING in body["detail"]
    problem(http.post("/v1/models/mdl_0000000000000000/predict",
                      json={"trajectories": [{"observations": {"a": [[0.0]]}, "actions": [0]}]}), 404)
    problem(http.post("/v1/simulators/no-such-task/datasets", json={"episodes": 1}), 404)


def test_wrong_method_is_405_with_allow(http):
    body = problem(http.put("/v1/datasets"), 405)
    assert http.put("/v1/datasets").headers["allow"] == "GET, POST"
    assert body["title"]


# -- 409 ---------------------------------------------------------------------------------------
def test_cancelling_a_finished_job_is_409(client, painting_grid, fast_config, http):
    dataset = client.upload_dataset(painting_grid)
    job = client.wait_job(client.submit_job(dataset["id"], fast_config)["id"], timeout=300)
    assert job["state"] == "succeeded", job
    body = problem(http.post(f"/v1/jobs/{job['id']}/cancel"), 409)
    assert "succeeded" in body["detail"]


# -- 413 ---------------------------------------------------------------------------------------
def test_declared_body_over_the_limit_is_413(http):
    payload = b"x" * (4 * 1024 * 1024 + 1)
    body = problem(http.post("/v1/datasets", content=payload, headers={"content-type": "application/json"}), 413)
    assert str(4 * 1024 * 1024) in body["detail"]


def test_streamed_body_is_cut_off_at_the_limit(server):
    """A chunked upload with no Content-Length is refused once the limit is passed, before it ends."""
    host, port = "127.0.0.1", server.port
    with socket.create_connection((host, port), timeout=30) as sock:
        sock.sendall(b"POST /v1/datasets HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n")
        part = (b'--b\r\nContent-Disposition: form-data; name="file"; filename="big.npz"\r\n'
                b"Content-Type: application/octet-stream\r\n\r\n")
        sock.sendall(b"%x\r\n%s\r\n" % (len(part), part))
        chunk = b"y" * (256 * 1024)
        sent = 0
        try:
            while sent <= 4 * 1024 * 1024 + len(chunk):  # a little past the limit, never the end of the body
                sock.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
                sent += len(chunk)
        except (BrokenPipeError, ConnectionResetError):
            pass
        answer = b""
        try:
            while b"\r\n\r\n" not in answer or len(answer) < 200:
                data = sock.recv(65536)
                if not data:
                    break
                answer += data
        except ConnectionResetError:
            pass
    head, _, rest = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 413"), answer[:300]
    assert b"application/problem+json" in head


# -- 415 ---------------------------------------------------------------------------------------
def test_wrong_content_types_are_415(http):
    problem(http.post("/v1/datasets", content=b"a,b\n1,2", headers={"content-type": "text/csv"}), 415)
    problem(http.post("/v1/jobs", content=json.dumps({"kind": "discover", "dataset_id": MISSING}),
                      headers={"content-type": "text/plain"}), 415)
    problem(http.post("/v1/models/mdl_0000000000000000/predict", data={"trajectories": "x"}), 415)


# -- 422 ---------------------------------------------------------------------------------------
def test_multipart_without_an_npz_is_422(http):
    body = problem(http.post("/v1/datasets", files={"file": ("d.npz", b"definitely not a zip")}), 422)
    assert "npz" in body["detail"] and body["errors"][0]["field"] == "file"
    body = problem(http.post("/v1/datasets", files={"other": ("d.npz", b"x")}), 422)
    assert body["errors"][0]["field"] == "file"


def test_invalid_dataset_names_episode_and_field(http):
    doc = tiny_json()
    doc["trajectories"].append({"observations": {"pos": [[0.0], [1.0]]}, "actions": [1, 0], "rewards": [0.0]})
    body = problem(http.post("/v1/datasets", json=doc), 422)
    assert body["errors"] == [{"field": "trajectories[1].actions", "episode": 1,
                               "reason": "2 actions for 1 rewards: one action per step is needed"}]


def test_invalid_npz_names_episode_and_field(http, painting_grid):
    tool = painting_grid.observations["tool"].copy()
    second_episode_row = int(painting_grid.obs_offsets[1]) + 2
    tool[second_episode_row, 0] = np.nan
    buffer = io.BytesIO()
    np.savez(buffer, **{"obs.tool": tool}, actions=painting_grid.actions, rewards=painting_grid.rewards,
             episode_lengths=painting_grid.episode_lengths)
    body = problem(http.post("/v1/datasets", files={"file": ("bad.npz", buffer.getvalue())}), 422)
    assert body["errors"][0]["episode"] == 1
    assert body["errors"][0]["field"] == "obs.tool"


def test_invalid_job_config_names_the_field(http):
    dataset = http.post("/v1/datasets", json=tiny_json()).json()
    body = problem(http.post("/v1/jobs", json={"kind": "discover", "dataset_id": dataset["id"],
                                               "config": {"discovery": {"holdout_fraction": 1.5}}}), 422)
    assert body["errors"][0]["field"] == "holdout_fraction"
    body = problem(http.post("/v1/jobs", json={"kind": "discover", "dataset_id": dataset["id"],
                                               "config": {"fit": {"no_such_option": 1}}}), 422)
    assert body["errors"][0]["field"] == "config.fit.no_such_option"
    body = problem(http.post("/v1/jobs", json={"kind": "train", "dataset_id": dataset["id"]}), 422)
    assert body["errors"][0]["field"] == "kind"


def test_invalid_query_is_422(http):
    body = problem(http.get("/v1/datasets", params={"limit": 0}), 422)
    assert body["errors"][0]["field"] == "query.limit"


def test_predict_with_the_wrong_shapes_is_422(client, painting_grid, fast_config, http):
    dataset = client.upload_dataset(painting_grid)
    job = client.wait_job(client.submit_job(dataset["id"], fast_config, idempotency_key="predict-422")["id"],
                          timeout=300)
    model_id = job["result"]["model_id"]
    body = problem(http.post(f"/v1/models/{model_id}/predict", json={
        "trajectories": [{"observations": {"tool": [[0.0, 0.0]]}, "actions": [0]}]}), 422)
    assert body["errors"][0]["field"] == "observations.tool"
    body = problem(http.post(f"/v1/models/{model_id}/predict", json={
        "trajectories": [{"observations": {"tool": [[0.0, 0.0, 0.0]]}, "actions": [9]}]}), 422)
    assert body["errors"][0]["field"] == "actions"
    body = problem(http.post(f"/v1/models/{model_id}/rollouts", json={"task": "painting"}), 422)
    assert body["errors"][0]["field"] == "task" and "brush" in body["detail"]  # fitted on 'tool', not 'brush'
    body = problem(http.post(f"/v1/models/{model_id}/rollouts", json={"task": "painting", "layout": 99}), 422)
    assert body["errors"][0]["field"] == "layout"
    problem(http.post(f"/v1/models/{model_id}/rollouts", json={"task": "juggling"}), 404)
    body = problem(http.post("/v1/simulators/painting/datasets", json={"episodes": 1, "layout": 99}), 422)
    assert body["errors"][0]["field"] == "layout"
    body = problem(http.post("/v1/simulators/painting/datasets", json={"episodes": True}), 422)
    assert body["errors"][0]["field"] == "episodes"
