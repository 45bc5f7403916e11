"""Runs before test_ray.py (file order). The head node's Ray Client server has failed to start this
test's client server in CI ("Starting Ray client server failed", cause not known: the logs were not
kept), so the connection is retried as the service retries it, and a failure prints the server logs.

latchgraph on an existing Ray cluster of two nodes (``ray.cluster_utils.Cluster``: two raylets on this
machine), reached as a deployment would reach it: the server over Ray Client (``ray://``), the test itself
as a second client. Discovery's searches run on both nodes, and a discover job gives the local graph."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

from lg_server import ServiceProcess, free_port  # noqa: E402

from model.discovery import DiscoveryConfig, discover  # noqa: E402
from model.graph import CausalGraph  # noqa: E402
from model.synthetic import GridTask, SyntheticOptions, generate  # noqa: E402
from service.ray_mapper import MAPPER_MIN_STEPS, RayMapper, init_ray  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def cluster_dir():
    """Ray's temp dir for the cluster: short, since Ray's sockets live under it and AF_UNIX paths stop at
    107 bytes (pytest's tmp is too deep)."""
    tmp = Path(tempfile.mkdtemp(prefix="lgray", dir="/tmp"))
    (tmp / "ray").mkdir()
    yield tmp
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster(cluster_dir):
    """A head node (1 CPU, Ray Client server) and a worker node (1 CPU); yields the ``ray://`` address."""
    port = free_port()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_TMPDIR", str(cluster_dir))  # Ray's "current cluster" file goes here, not to /tmp/ray
        nodes = cluster_utils.Cluster(initialize_head=True, head_node_args={
            "num_cpus": 1, "ray_client_server_port": port, "include_dashboard": False})
        nodes.add_node(num_cpus=1)
        nodes.wait_for_nodes()
        try:
            yield f"ray://127.0.0.1:{port}"
        finally:
            nodes.shutdown()


def client_server_logs(cluster_dir: Path, tail: int = 3000) -> str:
    """The end of each Ray Client server log of the cluster: why a client's server did not start."""
    logs = sorted(cluster_dir.glob("**/logs/ray_client_server*"))
    return "\n".join(f"--- {log.name}\n{log.read_text(errors='replace')[-tail:]}" for log in logs) or "(no logs)"


@pytest.fixture(scope="module")
def client_session(cluster, cluster_dir):
    """This test process as a Ray Client of the cluster (functions of this module pickled by value),
    connected as the service connects (``init_ray``: retried when the head fails to start this
    client's server, and out of client mode again when every try failed)."""
    try:
        init_ray(cluster, log_to_driver=False)
    except ConnectionAbortedError as error:
        pytest.fail(f"{error}\n{client_server_logs(cluster_dir)}")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield
    finally:
        ray.shutdown()


def _node_after_a_pause(_: int) -> str:
    time.sleep(1.0)  # long enough that the second task cannot wait for the first one's CPU
    return ray.get_runtime_context().get_node_id()


def test_search_pieces_run_on_every_node(client_session):
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    mapper = RayMapper()
    nodes = mapper.map(_node_after_a_pause, list(range(4)))
    assert len(set(nodes)) == 2 and mapper.tasks == 4


@pytest.mark.slow
def test_discover_job_over_ray_client_gives_the_local_graph(cluster, client_session, tmp_path, fast_config):
    # Two attributes and enough steps that the job spreads its searches over the cluster (RayMapper).
    data = generate(GridTask.painting(shape=(4, 4, 4)), 260, seed=0, options=SyntheticOptions(distractor=True))
    assert data.n_steps >= MAPPER_MIN_STEPS
    local = discover(data, DiscoveryConfig(seed=0))
    server = ServiceProcess(tmp_path / "data", executor="ray", ray_address=cluster).start()
    try:
        with server.client() as client:
            dataset = client.upload_dataset(data)
            job = client.wait_job(client.submit_job(dataset["id"], fast_config)["id"], timeout=300)
            assert job["state"] == "succeeded", (job, server.log[-3000:])
            graph = client.get_graph(job["result"]["model_id"])
    finally:
        server.stop()
    expected, served = local.to_json(), CausalGraph.from_json(graph).to_json()  # the API adds "dim": null
    assert [u["center"] for u in served["memory_units"]] == [[1.0, 3.0, 2.0]]
    for key in ("variables", "memory_units", "conditional_entropy", "diagnostics"):
        assert json.dumps(served[key], sort_keys=True) == json.dumps(expected[key], sort_keys=True), key
