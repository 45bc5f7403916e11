"""The Ray back-end on a real local Ray instance started here: jobs over HTTP with LATCHGRAPH_EXECUTOR=ray
(success, cancel, a killed worker retried), the executor's own bookkeeping (a worker that dies with no
retries left, a job that ignores its cancel request), and the Ray mapper against a serial discovery."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

ray = pytest.importorskip("ray")

from lg_server import ServiceProcess  # noqa: E402

from model.discovery import DiscoveryConfig, discover  # noqa: E402
from model.synthetic import GridTask, SyntheticOptions, generate  # noqa: E402
from service.errors import PROBLEM_BASE  # noqa: E402
from service.jobs import INTERRUPTED, StoreLocation  # noqa: E402
from service.ray_executor import RayJobExecutor  # noqa: E402
from service.ray_mapper import MAPPER_MIN_STEPS, RayMapper, current_mapper, in_ray_worker  # noqa: E402
from service.storage import Storage  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def ray_address(tmp_path_factory: pytest.TempPathFactory):
    """A two-CPU Ray instance for this module; the address lets a server subprocess join it."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=str(tmp_path_factory.mktemp("ray")))
    # Functions of this module run in Ray workers, which cannot import it by name.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def ray_server(ray_address, tmp_path_factory):
    srv = ServiceProcess(tmp_path_factory.mktemp("ray-service"), executor="ray", ray_address=ray_address,
                         ray_max_retries="1").start()
    yield srv
    srv.stop()


@pytest.fixture
def ray_client(ray_server):
    with ray_server.client() as c:
        yield c


def _row(server: ServiceProcess, job_id: str) -> dict:
    with sqlite3.connect(server.data_dir / "latchgraph.db") as conn:
        conn.row_factory = sqlite3.Row
        return dict(conn.execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone())


# -- over HTTP ---------------------------------------------------------------------------------------
def test_discover_job_runs_on_ray(ray_client, painting_grid, fast_config, wait_state):
    dataset = ray_client.upload_dataset(painting_grid, name="grid")
    job = wait_state(ray_client, ray_client.submit_job(dataset["id"], fast_config)["id"], ("succeeded", "failed"))
    assert job["state"] == "succeeded", job
    model = ray_client.get_model(job["result"]["model_id"])
    (unit,) = model["summary"]["memory_units"]
    assert unit["attribute"] == "tool" and model["metrics"]["reward"]["1.0"]["recall"] >= 0.9


def test_cancel_running_job_on_ray(ray_client, painting_grid, slow_config, wait_state):
    dataset = ray_client.upload_dataset(painting_grid, name="grid")
    job = ray_client.submit_job(dataset["id"], slow_config)
    wait_state(ray_client, job["id"], ("running",))
    assert ray_client.cancel_job(job["id"])["state"] in ("cancelling", "cancelled")
    done = wait_state(ray_client, job["id"], ("cancelled", "failed", "succeeded"), timeout=60)
    assert done["state"] == "cancelled" and done["error"] is None


def test_job_survives_a_killed_worker(ray_client, ray_server, painting_grid, fast_config, wait_state):
    dataset = ray_client.upload_dataset(painting_grid, name="grid")
    job_id = ray_client.submit_job(dataset["id"], {**fast_config, "seed": 3})["id"]
    wait_state(ray_client, job_id, ("running",))
    victim = _row(ray_server, job_id)["worker_pid"]
    assert victim and victim != ray_server.proc.pid
    os.kill(victim, signal.SIGKILL)  # the Ray worker process running the job
    done = wait_state(ray_client, job_id, ("succeeded", "failed"))
    assert done["state"] == "succeeded", done  # Ray ran the task again (ray_max_retries=1) from queued
    assert _row(ray_server, job_id)["worker_pid"] != victim


# -- the executor alone, with job functions that misbehave -----------------------------------------------
def _dies_after_claim(location: StoreLocation, job_id: str) -> None:
    location.open().claim_job(job_id, os.getpid())
    os.kill(os.getpid(), signal.SIGKILL)


def _ignores_cancel(location: StoreLocation, job_id: str) -> None:
    location.open().claim_job(job_id, os.getpid())
    time.sleep(300)  # a long computation that never reports progress


@pytest.fixture
def store(tmp_path: Path):
    storage = Storage(tmp_path, tmp_path / "lg.db", busy_timeout_s=5)
    storage.init()
    yield storage, StoreLocation(str(tmp_path), str(tmp_path / "lg.db"), 5.0)
    storage.close()


def _wait(storage: Storage, job_id: str, states: tuple[str, ...], timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = storage.job(job_id)
        if job is not None and job.state in states:
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} not in {states}: {storage.job(job_id)}")


def test_worker_death_without_retries_fails_cleanly(ray_address, store):
    storage, location = store
    executor = RayJobExecutor(location, max_retries=0, run=_dies_after_claim)
    try:
        job, _ = storage.create_job("anonymous", "discover", {})
        executor.submit(job.id)
        done = _wait(storage, job.id, ("failed", "succeeded", "cancelled"))
    finally:
        executor.shutdown()
    assert done.state == "failed" and done.error["type"] == PROBLEM_BASE + "worker-crashed", done
    assert "tried 1 time" in done.error["detail"] and done.finished_at
    assert ray.is_initialized()  # the executor joined the module's Ray and leaves it running


def test_a_worker_with_another_version_fails_the_job_cleanly(ray_address, store):
    storage, location = store
    executor = RayJobExecutor(location)
    executor._version = "9.9.9"  # as if the server ran another latchgraph than the Ray nodes
    try:
        job, _ = storage.create_job("anonymous", "discover", {})
        executor.submit(job.id)
        done = _wait(storage, job.id, ("failed", "succeeded", "cancelled"))
    finally:
        executor.shutdown()
    assert done.state == "failed" and done.error["type"] == PROBLEM_BASE + "worker-environment", done
    assert "9.9.9" in done.error["detail"] and "Traceback" not in done.error["detail"]


def test_cancel_escalates_to_ray_cancel(ray_address, store):
    storage, location = store
    executor = RayJobExecutor(location, cancel_grace_s=1.0, poll_s=0.2, run=_ignores_cancel)
    try:
        job, _ = storage.create_job("anonymous", "discover", {})
        executor.submit(job.id)
        _wait(storage, job.id, ("running",))
        assert storage.request_cancel("anonymous", job.id).state == "cancelling"
        started = time.monotonic()
        done = _wait(storage, job.id, ("cancelled", "failed", "succeeded"), timeout=30)
        assert done.state == "cancelled" and time.monotonic() - started < 20
        assert executor.in_flight() == []
        queued, _ = storage.create_job("anonymous", "discover", {})
        assert not executor.cancel(queued.id)  # never submitted: nothing to drop
    finally:
        executor.shutdown()


def test_shutdown_marks_running_jobs_interrupted(ray_address, store):
    storage, location = store
    executor = RayJobExecutor(location, run=_ignores_cancel)
    job, _ = storage.create_job("anonymous", "discover", {})
    executor.submit(job.id)
    _wait(storage, job.id, ("running",))
    executor.shutdown()
    done = storage.job(job.id)
    assert done.state == "failed" and done.error == INTERRUPTED


# -- the mapper -------------------------------------------------------------------------------------------
def _discover_with_ray_mapper(data, config) -> tuple[str, int, int]:
    mapper = RayMapper()
    graph = discover(data, config, mapper=mapper)
    return json.dumps(graph.to_json(), sort_keys=True), mapper.tasks, mapper.puts


def test_ray_mapper_gives_the_serial_graph(ray_address):
    data = generate(GridTask.painting(), 150, seed=1)
    config = DiscoveryConfig(seed=0)
    serial = discover(data, config)
    assert serial.memory_units  # a graph with something in it to compare
    # Inside a Ray task holding one of the two CPUs, as in a discover job: the searches are nested tasks.
    graph, tasks, puts = ray.get(ray.remote(_discover_with_ray_mapper).options(num_cpus=1).remote(data, config))
    assert graph == json.dumps(serial.to_json(), sort_keys=True)
    assert tasks >= 2 and puts == 1  # the dataset went to the object store once, for all rounds


def test_ray_mapper_spreads_the_open_variables_with_the_serial_graph(ray_address):
    data = generate(GridTask.painting(), 300, seed=4, options=SyntheticOptions(noise=0.1))
    config = DiscoveryConfig(seed=0)
    serial = discover(data, config)
    assert serial.diagnostics["open"] == ["tool", "reward"]  # more open variables than attributes
    graph, tasks, _ = ray.get(ray.remote(_discover_with_ray_mapper).options(num_cpus=1).remote(data, config))
    assert graph == json.dumps(serial.to_json(), sort_keys=True)
    assert tasks == 2  # one task per open variable, each searching its attribute itself


def test_discover_jobs_pick_the_ray_mapper_only_on_ray(ray_address):
    big = SimpleNamespace(attributes=("tool", "ball"), n_steps=MAPPER_MIN_STEPS)
    one_attribute = SimpleNamespace(attributes=("tool",), n_steps=10 * MAPPER_MIN_STEPS)
    small = SimpleNamespace(attributes=("tool", "ball"), n_steps=MAPPER_MIN_STEPS - 1)

    def probe() -> tuple[bool, list[str]]:
        return in_ray_worker(), [type(current_mapper(d)).__name__ for d in (big, one_attribute, small)]

    assert ray.get(ray.remote(probe).remote()) == (True, ["RayMapper", "NoneType", "NoneType"])
    assert (in_ray_worker(), current_mapper(big)) == (False, None)  # this process is a driver, not a Ray worker


# -- settings and the optional dependency ------------------------------------------------------------------
def test_settings_select_the_ray_executor(monkeypatch, tmp_path):
    from service.settings import load_settings

    monkeypatch.setenv("LATCHGRAPH_EXECUTOR", "ray")
    monkeypatch.setenv("LATCHGRAPH_RAY_ADDRESS", "ray://head:10001")
    monkeypatch.setenv("LATCHGRAPH_RAY_NUM_CPUS", "2")
    settings = load_settings(data_dir=tmp_path)
    assert (settings.executor, settings.ray_address, settings.ray_num_cpus, settings.ray_max_retries) == (
        "ray", "ray://head:10001", 2.0, 1)


def test_without_ray_the_ray_executor_says_how_to_install(monkeypatch, tmp_path):
    from service.errors import SettingsError
    from service.jobs import make_executor
    from service.settings import load_settings

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if the extra were missing
    with pytest.raises(SettingsError, match=r"latchgraph\[ray\]"):
        make_executor(load_settings(data_dir=tmp_path, executor="ray"))
    assert current_mapper(SimpleNamespace(attributes=("a", "b"), n_steps=10**6)) is None


_CONNECT_FAILS_THEN_JOIN = """
import ray
from ray._private.client_mode_hook import client_mode_should_convert
from service.ray_mapper import init_ray
try:
    init_ray("ray://127.0.0.1:{port}")
except ConnectionError:
    pass
else:
    raise SystemExit("connected to a port nobody listens on")
assert not client_mode_should_convert(), "a failed Ray Client connect left this process in client mode"
assert init_ray({address!r}) is True
assert ray.get(ray.remote(lambda: 42).remote()) == 42
ray.shutdown()
print("ok")
"""


def test_a_failed_ray_client_connect_leaves_the_process_able_to_use_ray(ray_address):
    # In CI a failed ray:// connect left client mode on, and every later ray.init in that process went
    # wrong (a new local Ray failed on an assertion). A fresh interpreter, since client mode is
    # process-wide; it joins this module's Ray rather than starting one (cheaper on a busy machine).
    from lg_server import free_port

    env = {**os.environ, "RAY_CLIENT_INITIAL_CONNECTION_TIMEOUT_S": "1", "RAY_CLIENT_MAX_CONNECTION_TIMEOUT_S": "1"}
    code = _CONNECT_FAILS_THEN_JOIN.format(port=free_port(), address=ray_address)
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-3000:]
