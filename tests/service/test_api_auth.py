"""API keys: 401 without a valid key; what a key creates is invisible (404) to another key."""

from __future__ import annotations

import subprocess
import sys

import httpx
import pytest
from lg_server import REPO, ServiceProcess

from service.errors import ClientError, SettingsError
from service.server import check_bind, is_loopback
from service.settings import Settings

KEY_A, KEY_B = "alpha-key-0001", "bravo-key-0002"


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    srv = ServiceProcess(tmp_path_factory.mktemp("keyed"), api_keys=f"{KEY_A},{KEY_B}").start()
    yield srv
    srv.stop()


def test_requests_without_a_valid_key_are_401(keyed):
    for headers in ({}, {"Authorization": "Bearer not-a-key-at-all"}, {"Authorization": f"Basic {KEY_A}"}):
        response = httpx.get(keyed.url + "/v1/datasets", headers=headers)
        assert response.status_code == 401, headers
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.headers["www-authenticate"].startswith("Bearer")
    assert httpx.post(keyed.url + "/v1/jobs", json={}).status_code == 401
    assert httpx.get(keyed.url + "/healthz").status_code == 200  # probes need no key
    assert httpx.get(keyed.url + "/v1/datasets", headers={"Authorization": f"Bearer {KEY_A}"}).status_code == 200


def test_resources_belong_to_the_key_that_made_them(keyed, painting_grid, fast_config):
    with keyed.client(KEY_A) as a, keyed.client(KEY_B) as b:
        dataset = a.upload_dataset(painting_grid)
        job = a.submit_job(dataset["id"], fast_config)
        assert [d["id"] for d in a.list_datasets()["items"]] == [dataset["id"]]
        assert b.list_datasets()["items"] == [] and b.list_jobs()["items"] == []
        for call in (lambda: b.get_dataset(dataset["id"]), lambda: b.delete_dataset(dataset["id"]),
                     lambda: b.get_job(job["id"]), lambda: b.cancel_job(job["id"]),
                     lambda: b.submit_job(dataset["id"], fast_config)):
            with pytest.raises(ClientError) as err:
                call()
            assert err.value.status == 404
        finished = a.wait_job(job["id"], timeout=300)
        assert finished["state"] == "succeeded", finished
        model_id = finished["result"]["model_id"]
        for call in (lambda: b.get_model(model_id), lambda: b.get_graph(model_id),
                     lambda: b.predict(model_id, [{"observations": {"tool": [[0.0, 0.0, 0.0]]}, "actions": [0]}]),
                     lambda: b.delete_model(model_id)):
            with pytest.raises(ClientError) as err:
                call()
            assert err.value.status == 404
        assert a.get_graph(model_id)["memory_units"]
        # The same content from the other key is a dataset of its own, not the first key's.
        other = b.upload_dataset(painting_grid)
        assert other["id"] != dataset["id"] and other["sha256"] == dataset["sha256"]


def test_loopback_detection():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("::") and not is_loopback("192.0.2.1")


def test_a_public_host_without_keys_is_refused(tmp_path):
    with pytest.raises(SettingsError, match="LATCHGRAPH_API_KEYS"):
        check_bind("0.0.0.0", Settings(data_dir=tmp_path))
    assert "this machine" in check_bind("127.0.0.1", Settings(data_dir=tmp_path))
    assert "API key" in check_bind("0.0.0.0", Settings(data_dir=tmp_path, api_keys=[KEY_A]))
    result = subprocess.run([sys.executable, "-m", "service.server", "--host", "0.0.0.0", "--port", "1"],
                            capture_output=True, text=True, timeout=60,
                            env={"LATCHGRAPH_DATA_DIR": str(tmp_path), "PATH": "/usr/bin:/bin",
                                 "PYTHONPATH": str(REPO)})
    assert result.returncode == 2
    assert "refusing to listen on '0.0.0.0' without API keys" in result.stderr
    assert "Traceback" not in result.stderr
