"""The production image: build it with podman, run it, go upload -> job -> graph -> predict over HTTP."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from lg_server import REPO, free_port

from service.client import LatchgraphClient

pytestmark = pytest.mark.container
SCRIPT = REPO / "scripts" / "container_test.sh"
KEY = "container-test-key-01"


def sh(*args: str, timeout: float = 900) -> str:
    result = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{args}: {result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    return result.stdout.strip()


@pytest.fixture(scope="module")
def container():
    if shutil.which("apt-get") is None and shutil.which("podman") is None:
        pytest.fail("the container test needs podman (or apt-get to install it)")
    sh("build", timeout=1500)
    port = free_port()
    container_id = sh("run", str(port), KEY).splitlines()[-1]
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        else:
            pytest.fail("the container did not become ready:\n" + sh("logs", container_id))
        yield container_id, url
    finally:
        sh("stop", container_id)


def test_image_runs_as_a_non_root_user_with_a_data_volume(container):
    container_id, _ = container
    (image,) = json.loads(sh("inspect"))
    config = image["Config"]
    assert config["User"] == "latchgraph"
    assert "/data" in config["Volumes"]
    assert "latchgraph serve --host 0.0.0.0" in " ".join(config["Cmd"])
    assert "/healthz" in " ".join(image["Healthcheck"]["Test"])
    assert sh("exec", container_id, "id", "-u") == "10001"
    torch = sh("exec", container_id, "python", "-c", "import torch; print(torch.__version__)")
    assert torch.startswith("2.13.0") and "cu" not in torch


def test_upload_job_graph_predict_over_http(container, painting_grid, fast_config):
    _, url = container
    assert httpx.get(url + "/v1/datasets").status_code == 401
    with LatchgraphClient(url, api_key=KEY, timeout=60) as client:
        dataset = client.upload_dataset(painting_grid)
        job = client.wait_job(client.submit_job(dataset["id"], fast_config)["id"], timeout=600)
        assert job["state"] == "succeeded", job
        model_id = job["result"]["model_id"]
        graph = client.get_graph(model_id)
        assert [u["attribute"] for u in graph["memory_units"]] == ["tool"]
        assert "<svg" in client.get_graph_svg(model_id)
        ep = painting_grid.episode(0)
        answer = client.predict(model_id, [{"observations": {"tool": ep.observations["tool"]}, "actions": ep.actions}])
        (prediction,) = answer["predictions"]
        assert len(prediction["reward"]["probabilities"]) == ep.length


def test_dockerfile_installs_cpu_torch_first():
    text = (REPO / "Dockerfile").read_text()
    assert text.index('pip install ${TORCH_INSTALL}') < text.index('RUN PIP_CERT="${PIP_CERT}" pip install .')
    assert "torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu" in text
    assert Path(REPO / ".dockerignore").exists()
