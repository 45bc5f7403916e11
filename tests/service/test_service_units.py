"""Settings, storage, job bookkeeping and the SVG renderer, without a server."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from model.graph import CausalGraph, Variable
from model.memory import MemoryUnit
from service.errors import JobCancelled, SettingsError, StorageError
from service.graph_svg import render_svg
from service.jobs import INTERRUPTED, JobProgress
from service.settings import load_settings
from service.storage import Storage, atomic_write, manifest_of, verify_manifest


@pytest.fixture
def storage(tmp_path):
    store = Storage(tmp_path, tmp_path / "meta.db", busy_timeout_s=5)
    store.init()
    return store


def test_settings_from_environment_and_config_file(tmp_path, monkeypatch):
    for key in list(__import__("os").environ):
        if key.startswith("LATCHGRAPH_"):
            monkeypatch.delenv(key)
    config = tmp_path / "lg.toml"
    config.write_text(f'data_dir = "{tmp_path}/from-file"\nworkers = 3\napi_keys = ["file-key-123"]\n')
    monkeypatch.setenv("LATCHGRAPH_CONFIG", str(config))
    settings = load_settings()
    assert settings.workers == 3 and settings.api_keys == ["file-key-123"]
    assert settings.database_path == tmp_path / "from-file" / "latchgraph.db"
    monkeypatch.setenv("LATCHGRAPH_API_KEYS", "first-key-1, second-key-2")  # the environment beats the file
    monkeypatch.setenv("LATCHGRAPH_WORKERS", "2")
    settings = load_settings()
    assert settings.api_keys == ["first-key-1", "second-key-2"] and settings.workers == 2
    monkeypatch.setenv("LATCHGRAPH_API_KEYS", '["json-key-001"]')
    assert load_settings().api_keys == ["json-key-001"]
    monkeypatch.setenv("LATCHGRAPH_WORKERS", "0")
    with pytest.raises(SettingsError, match="workers"):
        load_settings()
    monkeypatch.delenv("LATCHGRAPH_WORKERS")
    monkeypatch.setenv("LATCHGRAPH_DATABASE_URL", "postgresql://db/latchgraph")
    with pytest.raises(SettingsError, match="sqlite"):
        load_settings()
    monkeypatch.delenv("LATCHGRAPH_DATABASE_URL")
    monkeypatch.setenv("LATCHGRAPH_API_KEYS", "short")
    with pytest.raises(SettingsError, match="8 characters"):
        load_settings()
    config.write_text("workers = [")
    with pytest.raises(SettingsError, match="not valid"):
        load_settings()


def test_files_are_verified_by_sha256(tmp_path):
    target = tmp_path / "d" / "f.bin"
    digest = atomic_write(target, b"payload")
    assert target.read_bytes() == b"payload" and len(digest) == 64
    assert not list(target.parent.glob("*.tmp"))
    manifest = manifest_of(tmp_path / "d")
    verify_manifest(tmp_path / "d", manifest)
    target.write_bytes(b"tampered")
    with pytest.raises(StorageError, match="sha256"):
        verify_manifest(tmp_path / "d", manifest)
    target.unlink()
    with pytest.raises(StorageError, match="missing"):
        verify_manifest(tmp_path / "d", manifest)


def test_a_dataset_whose_file_changed_is_refused(storage, painting_grid):
    record, created = storage.add_dataset("me", painting_grid)
    assert created and storage.add_dataset("me", painting_grid) == (record, False)
    assert storage.load_dataset(record).sha256 == painting_grid.sha256
    storage.dataset_path(record.id).write_bytes(b"PK garbage")
    with pytest.raises(StorageError, match="sha256"):
        storage.load_dataset(record)


def test_job_lifecycle_and_recovery(storage):
    job, created = storage.create_job("me", "discover", {"x": 1}, idempotency_key="k", request_hash="h")
    assert created and job.state == "queued"
    again, created = storage.create_job("me", "discover", {"x": 2}, idempotency_key="k", request_hash="h2")
    assert not created and again.id == job.id and again.request_hash == "h"
    other, created = storage.create_job("other", "discover", {}, idempotency_key="k")
    assert created and other.id != job.id  # keys are per owner
    assert storage.claim_job(job.id, pid=123).state == "running"
    assert storage.claim_job(job.id, pid=124) is None  # claimed once
    assert storage.update_progress(job.id, 0.5, "fit", "epoch 3") == "running"
    queued, _ = storage.create_job("me", "discover", {})
    failed, resubmit = storage.recover(INTERRUPTED)
    assert failed == [job.id] and resubmit == [other.id, queued.id]
    after = storage.job(job.id)
    assert after.state == "failed" and after.error["type"].endswith("interrupted") and after.finished_at
    # A worker that outlived its server cannot overwrite the interrupted job.
    assert storage.finish_job(job.id, "succeeded", result={"model_id": "mdl_x"}) is False
    assert storage.job(job.id).state == "failed"


def test_cancel_requests(storage):
    queued, _ = storage.create_job("me", "discover", {})
    assert storage.request_cancel("me", queued.id).state == "cancelled"
    assert storage.claim_job(queued.id, pid=1) is None
    running, _ = storage.create_job("me", "discover", {})
    storage.claim_job(running.id, pid=1)
    assert storage.request_cancel("someone else", running.id) is None
    assert storage.request_cancel("me", running.id).state == "cancelling"
    progress = JobProgress(storage, running.id, interval=0.0)
    with pytest.raises(JobCancelled):
        progress("fit", 0.3, "")
    assert storage.finish_job(running.id, "cancelled")
    assert storage.job(running.id).state == "cancelled"


def test_graph_svg_shows_units_and_what_they_explain():
    units = [MemoryUnit("M0", "brush", (0.1, 0.2, 0.05), 0.05, "reward", 0.0037),
             MemoryUnit("M1", "brush", (0.4, 0.0, 0.1), 0.07, "reward", 0.001)]
    graph = CausalGraph(
        variables=[Variable("brush", "attribute", ("brush", "action"), 3), Variable("action", "action", ()),
                   Variable("reward", "reward", ("brush", "action", "M0", "M1")),
                   Variable("M0", "memory", ("M0", "brush")), Variable("M1", "memory", ("M1", "brush"))],
        memory_units=units, conditional_entropy={"reward": {"markov": 0.02, "final": 0.0}})
    svg = ET.fromstring(render_svg(graph, "Painting & co"))
    ns = "{http://www.w3.org/2000/svg}"
    texts = [t.text for t in svg.iter(ns + "text")]
    assert "Painting & co" in texts
    assert "c = [0.1, 0.2, 0.05]" in texts and "r = 0.05" in texts and "c = [0.4, 0, 0.1]" in texts
    assert texts.count("brush entered Ball(c, r)") == 4  # each unit, at t and at t+1
    edges = {t.text for t in svg.iter(ns + "title")}
    assert {"M0 -> reward", "M1 -> reward", "brush -> M0", "M0 -> M0", "action -> reward"} <= edges
    assert len(edges) == sum(len(v.parents) for v in graph.variables)
    assert json.dumps(graph.to_json())  # the document the SVG was drawn from is plain JSON


class _FlakyRay:
    """A stand-in for the ray module whose ``init`` fails as a busy Ray Client server does, ``failures`` times."""

    def __init__(self, failures: int) -> None:
        self.failures, self.inits, self.shutdowns = failures, [], 0

    def is_initialized(self) -> bool:
        return False

    def init(self, address=None, **kwargs) -> None:
        self.inits.append(address)
        if len(self.inits) <= self.failures:
            raise ConnectionAbortedError("Initialization failure from server: Starting Ray client server failed")

    def shutdown(self) -> None:
        self.shutdowns += 1


def test_a_ray_client_connection_is_retried_when_its_server_fails_to_start(monkeypatch) -> None:
    from service import ray_mapper

    monkeypatch.setattr(ray_mapper, "CLIENT_RETRY_SECONDS", 0.0)
    flaky = _FlakyRay(failures=2)
    monkeypatch.setattr(ray_mapper, "import_ray", lambda: flaky)
    assert ray_mapper.init_ray("ray://head:10001") is True
    assert flaky.inits == ["ray://head:10001"] * 3 and flaky.shutdowns == 2
    always = _FlakyRay(failures=5)
    monkeypatch.setattr(ray_mapper, "import_ray", lambda: always)
    with pytest.raises(ConnectionAbortedError):
        ray_mapper.init_ray("ray://head:10001")
    # every failed try is shut down, the last one too: a failed Ray Client connect leaves client mode on
    assert len(always.inits) == ray_mapper.CLIENT_CONNECT_ATTEMPTS == always.shutdowns
    local = _FlakyRay(failures=1)  # not a Ray Client address: no retry
    monkeypatch.setattr(ray_mapper, "import_ray", lambda: local)
    with pytest.raises(ConnectionAbortedError):
        ray_mapper.init_ray("10.0.0.1:6379")
    assert local.inits == ["10.0.0.1:6379"] and local.shutdowns == 1
