"""Fixtures for the service tests: a real uvicorn server in a subprocess on a free loopback port."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from lg_server import ServiceProcess

from service.client import LatchgraphClient


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator:
    """``start_server(**settings)`` -> a started :class:`ServiceProcess`; all are stopped afterwards."""
    started: list[ServiceProcess] = []

    def start(data_dir: Path | None = None, **settings: str) -> ServiceProcess:
        server = ServiceProcess(data_dir or tmp_path / f"data{len(started)}", **settings)
        started.append(server)
        return server.start()

    yield start
    for server in started:
        server.stop()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    """One server per test module: no API keys, one worker process, a 4 MiB upload limit."""
    srv = ServiceProcess(tmp_path_factory.mktemp("service"), max_upload_bytes=str(4 * 1024 * 1024)).start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server: ServiceProcess) -> Iterator[LatchgraphClient]:
    with server.client() as c:
        yield c


@pytest.fixture(scope="session")
def painting_grid():
    """A small synthetic painting dataset (random exploration on a 4x4x4 grid) whose reward needs one memory unit."""
    from model.synthetic import GridTask, generate

    return generate(GridTask.painting(shape=(4, 4, 4)), 120, seed=0)


@pytest.fixture(scope="session")
def fast_config() -> dict:
    """A discover config that finishes in seconds on ``painting_grid``."""
    return {"seed": 0, "fit": {"max_epochs": 30, "patience": 30}}


@pytest.fixture(scope="session")
def slow_config() -> dict:
    """A discover config whose fit keeps the job running until it is cancelled."""
    return {"seed": 0, "fit": {"max_epochs": 100000, "patience": 100000}}


def wait_for_state(client: LatchgraphClient, job_id: str, states: tuple[str, ...], timeout: float = 120) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get_job(job_id)
        if job["state"] in states:
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} not in {states} after {timeout} s: {client.get_job(job_id)}")


@pytest.fixture
def wait_state():
    return wait_for_state
