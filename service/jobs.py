"""The job runner: long work (discovery + fitting, simulation, rollouts) outside the web process.

::

    POST /v1/jobs ──► Storage.create_job (state queued, committed) ──► JobExecutor.submit(job_id) ──► 202
                                                                          │
              worker process (spawn) ◄────────────────────────────────────┘
                run_job: claim (queued -> running) -> handler -> finish (succeeded | failed | cancelled)
                progress(stage, fraction, message) -> Storage.update_progress, which also reports
                a cancel request (state cancelling) so the handler stops at its next progress call.

The web process only writes the queued row and reads state back; workers write
progress and results straight into SQLite (WAL). :class:`JobExecutor` is the seam for
other back-ends (a Ray executor needs only ``submit``/``cancel``/``shutdown``).

Restart recovery (:func:`recover_jobs`): a job left ``running`` by a stopped server is
marked ``failed`` with the ``interrupted`` problem; ``cancelling`` becomes ``cancelled``;
``queued`` jobs never started and are submitted again.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import signal
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from service.errors import PROBLEM_BASE, JobCancelled, StorageError
from service.storage import JobRecord, ModelRecord, Storage, atomic_write, new_id, now, sha256_file

log = logging.getLogger("latchgraph.jobs")

INTERRUPTED = {
    "type": PROBLEM_BASE + "interrupted",
    "title": "Job interrupted",
    "status": 503,
    "detail": "the server stopped while this job was running; its partial work was discarded. Submit it again.",
}


def job_problem(slug: str, title: str, status: int, detail: str) -> dict[str, Any]:
    return {"type": PROBLEM_BASE + slug, "title": title, "status": status, "detail": detail}


# -- executors ---------------------------------------------------------------------------------
class JobExecutor(Protocol):
    """Runs jobs by id. Job state lives in the store, so an executor only moves work around."""

    def submit(self, job_id: str) -> None:
        """Start ``job_id`` (already committed as queued) when a worker is free."""

    def cancel(self, job_id: str) -> bool:
        """Drop ``job_id`` if it has not started; True when it will not run. Running jobs stop cooperatively."""

    def shutdown(self) -> None:
        """Stop accepting work and stop the workers; running jobs are marked interrupted."""


@dataclass(frozen=True)
class StoreLocation:
    """What a worker needs to open the store (picklable)."""

    data_dir: str
    db_path: str
    busy_timeout_s: float

    def open(self) -> Storage:
        return Storage(Path(self.data_dir), Path(self.db_path), self.busy_timeout_s)


def _worker_init(parent_pid: int) -> None:
    """Process-pool initializer: one torch thread per worker; exit when the server process is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the server decides
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        import torch

        torch.set_num_threads(1)
        torch.set_num_interop_threads(1)
    except (ImportError, RuntimeError):
        pass

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(3)  # orphaned: the server died; its restart marks our job interrupted
            time.sleep(1.0)

    threading.Thread(target=watch, name="latchgraph-parent-watch", daemon=True).start()


class _PoolExecutor:
    """Shared bookkeeping of the thread and process executors."""

    def __init__(self, location: StoreLocation, workers: int) -> None:
        self.location = location
        self.workers = workers
        self._futures: dict[str, Future[None]] = {}
        self._lock = threading.Lock()
        self._pool = self._make_pool()

    def _make_pool(self) -> Any:
        raise NotImplementedError

    def submit(self, job_id: str) -> None:
        with self._lock:
            try:
                future = self._pool.submit(run_job, self.location, job_id)
            except RuntimeError:  # a broken pool (a worker was killed): start a fresh one
                self._pool = self._make_pool()
                future = self._pool.submit(run_job, self.location, job_id)
            self._futures[job_id] = future
        future.add_done_callback(lambda f, j=job_id: self._done(j, f))

    def _done(self, job_id: str, future: Future[None]) -> None:
        with self._lock:
            self._futures.pop(job_id, None)
        if future.cancelled():
            return
        exc = future.exception()
        if exc is None:
            return
        # The worker process died (killed, out of memory) and took the pool down with it.
        storage = self.location.open()
        try:
            job = storage.job(job_id)
            if job is not None and job.state == "queued":
                self.submit(job_id)  # never started: run it on a fresh pool
            else:
                storage.finish_job(job_id, "failed", error=job_problem(
                    "worker-crashed", "Job worker crashed", 500,
                    f"the worker process running this job stopped ({type(exc).__name__}: {exc})"))
        finally:
            storage.close()

    def cancel(self, job_id: str) -> bool:
        with self._lock:
            future = self._futures.get(job_id)
        return future.cancel() if future is not None else False

    def in_flight(self) -> list[str]:
        with self._lock:
            return list(self._futures)

    def shutdown(self) -> None:
        running = self.in_flight()
        self._stop_pool()
        storage = self.location.open()
        for job_id in running:
            storage.finish_job(job_id, "failed", error=INTERRUPTED)
        storage.close()

    def _stop_pool(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class ProcessJobExecutor(_PoolExecutor):
    """A spawn-based process pool: jobs never share the web process's interpreter or threads."""

    def _make_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))

    def _stop_pool(self) -> None:
        processes = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()
        for proc in processes:
            proc.join(timeout=5)


class ThreadJobExecutor(_PoolExecutor):
    """Threads of the calling process (tests and debugging; long jobs compete with requests)."""

    def _make_pool(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="latchgraph-job")


def make_executor(settings: Any) -> JobExecutor:
    location = StoreLocation(str(settings.data_dir), str(settings.database_path), settings.busy_timeout_s)
    if settings.executor == "thread":
        return ThreadJobExecutor(location, settings.workers)
    if settings.executor == "ray":
        from service.ray_executor import RayJobExecutor

        return RayJobExecutor.from_settings(location, settings)
    return ProcessJobExecutor(location, settings.workers)


def recover_jobs(storage: Storage, executor: JobExecutor) -> tuple[list[str], list[str]]:
    """Mark jobs of a previous run interrupted and resubmit the ones that never started."""
    failed, queued = storage.recover(INTERRUPTED)
    for job_id in failed:
        log.warning("job %s was running when the server stopped: marked failed (interrupted)", job_id)
    for job_id in queued:
        executor.submit(job_id)
    return failed, queued


# -- inside a worker ---------------------------------------------------------------------------
class JobProgress:
    """The :class:`model.progress.ProgressCallback` handed to model and simulator code.

    Writes are throttled (at most every ``interval`` seconds unless the stage changes);
    each write also reads the job's state and raises :class:`JobCancelled` on a cancel request.
    """

    def __init__(self, storage: Storage, job_id: str, interval: float = 0.25) -> None:
        self.storage, self.job_id, self.interval = storage, job_id, interval
        self._last = 0.0
        self._stage = ""

    def __call__(self, stage: str, fraction: float, message: str = "") -> None:
        t = time.monotonic()
        if stage == self._stage and t - self._last < self.interval and fraction < 1.0:
            return
        self._last, self._stage = t, stage
        if self.storage.update_progress(self.job_id, fraction, stage, message) == "cancelling":
            raise JobCancelled(self.job_id)

    def check(self) -> None:
        if self.storage.job_state(self.job_id) == "cancelling":
            raise JobCancelled(self.job_id)

    def span(self, lo: float, hi: float) -> Callable[[str, float, str], None]:
        """A callback whose fraction in [0, 1] maps onto [lo, hi] of the whole job."""

        def callback(stage: str, fraction: float, message: str = "") -> None:
            self(stage, lo + (hi - lo) * min(max(float(fraction), 0.0), 1.0), message)

        return callback


@dataclass
class Outcome:
    result: dict[str, Any]
    artifacts: dict[str, dict[str, str]] = field(default_factory=dict)
    model: ModelRecord | None = None
    cleanup: list[Path] = field(default_factory=list)
    """Files to remove if the job cannot be recorded as succeeded."""


def run_job(location: StoreLocation, job_id: str) -> None:
    """Worker entry point: claim, run and finish one job. Never raises for job failures."""
    storage = location.open()
    try:
        job = storage.claim_job(job_id, os.getpid())
        if job is None:
            return
        progress = JobProgress(storage, job_id)
        handler = HANDLERS.get(job.kind)
        outcome: Outcome | None = None
        try:
            if handler is None:
                raise ValueError(f"unknown job kind {job.kind!r}")
            outcome = handler(storage, job, progress)
        except JobCancelled:
            storage.finish_job(job_id, "cancelled")
            return
        except Exception as exc:
            storage.finish_job(job_id, "failed", error=_failure(exc))
            log.error("job %s failed:\n%s", job_id, traceback.format_exc())
            return
        if not storage.finish_job(job_id, "succeeded", result=outcome.result, artifacts=outcome.artifacts,
                                  model=outcome.model):
            for path in outcome.cleanup:
                shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
    finally:
        storage.close()


def _failure(exc: Exception) -> dict[str, Any]:
    """Problem details for a failed job: the message, never a stack trace."""
    from model.errors import ConfigError, DatasetError, GraphError, LatchgraphError

    if isinstance(exc, (DatasetError, ConfigError, GraphError)):
        return job_problem("job-invalid-input", "Job input rejected", 422, str(exc))
    if isinstance(exc, LatchgraphError):
        return job_problem("job-failed", "Job failed", 500, str(exc))
    if isinstance(exc, StorageError):
        return job_problem("storage", "Stored file unusable", 500, str(exc))
    return job_problem("job-failed", "Job failed", 500, f"{type(exc).__name__}: {exc}")


def _discover(storage: Storage, job: JobRecord, progress: JobProgress) -> Outcome:
    from model.dbn import fit_dbn
    from model.discovery import discover
    from service.configs import build_configs
    from service.ray_mapper import current_mapper

    record = storage.get_dataset(job.owner, job.dataset_id or "")
    if record is None:
        raise StorageError(f"dataset {job.dataset_id} was deleted before the job started")
    discovery_config, fit_config = build_configs(job.params.get("config", {}))
    if job.params.get("stream"):
        graph, dataset = _discover_stream(storage, record, discovery_config, progress)
    else:
        progress("loading", 0.0, f"reading dataset {record.id}")
        dataset = storage.load_dataset(record)
        graph = discover(dataset, discovery_config, progress.span(0.02, 0.5), mapper=current_mapper(dataset))
    progress.check()
    model = fit_dbn(dataset, graph, fit_config, progress.span(0.5, 0.93))
    progress("evaluating", 0.94, "scoring the model on its held-out episodes")
    metrics = _metrics(model, dataset, fit_config)
    progress("saving", 0.97, "writing graph and DBN")
    model_id = new_id("mdl")
    staged = storage.staging_dir()
    graph.save(staged / "graph.json")
    model.save(staged / "dbn")
    manifest = storage.place_model_files(model_id, staged)
    summary = {
        "n_memory_units": len(graph.memory_units),
        "memory_units": [u.to_json() for u in graph.memory_units],
        "variables": [v.to_json() for v in graph.variables],
        "conditional_entropy": graph.conditional_entropy,
        "dataset_sha256": record.sha256,
        "attributes": [a.to_json() for a in dataset.attributes],
        "action_space": dataset.action_space.to_json(),
    }
    record_model = ModelRecord(id=model_id, owner=job.owner, dataset_id=record.id, job_id=job.id,
                               config=job.params.get("config", {}), metrics=metrics, summary=summary,
                               manifest=manifest, created_at=now())
    return Outcome(result={"model_id": model_id}, model=record_model, cleanup=[storage.model_dir(model_id)])


def _discover_stream(storage: Storage, record: Any, config: Any, progress: JobProgress) -> tuple[Any, Any]:
    """Discovery over the stored file in chunks; returns the graph and the sample the DBN is fitted on."""
    from model.streaming import StreamOptions, discover_npz_with_sample
    from service.ray_mapper import current_mapper

    path = storage.dataset_path(record.id)
    options = StreamOptions()
    progress("loading", 0.0, f"dataset {record.id}: {record.n_steps} steps, read in chunks of {options.chunk_steps}")
    mapper = current_mapper()
    graph, sample = discover_npz_with_sample(path, config, options, progress.span(0.02, 0.5), mapper=mapper)
    if graph.dataset_sha256 != record.sha256:
        raise StorageError(f"dataset file of {record.id} does not match its recorded content hash")
    return graph, sample  # the DBN is fitted on the sample discovery searched


def _metrics(model: Any, dataset: Any, fit_config: Any) -> dict[str, Any]:
    """``DBNModel.evaluate`` on the episodes the fit held out (all episodes when none were), and the fit report."""
    from model.dbn import split_episodes

    _, held_out = split_episodes(dataset.n_episodes, fit_config.validation_fraction, fit_config.seed)
    scored = dataset.subset(held_out) if held_out.size else dataset
    metrics: dict[str, Any] = {"evaluated_on": "held-out episodes" if held_out.size else "training episodes",
                               **model.evaluate(scored).to_json()}
    report = model.fit_report
    if report is not None:  # per-epoch curves shortened to their last value
        metrics["fit"] = {k: (v[-1] if v else None) if isinstance(v, list) else v
                          for k, v in report.to_json().items()}
    return _jsonable(metrics)


def _simulate(storage: Storage, job: JobRecord, progress: JobProgress) -> Outcome:
    from simulator.collect import collect_dataset

    p = job.params
    dataset = collect_dataset(p["task"], p["episodes"], p["layout"], p["seed"], progress=progress.span(0.0, 0.95))
    progress("saving", 0.97, "storing the dataset")
    record, created = storage.add_dataset(job.owner, dataset, source="simulator")
    return Outcome(result={"dataset_id": record.id},
                   cleanup=[storage.dataset_path(record.id)] if created else [])


def _rollout(storage: Storage, job: JobRecord, progress: JobProgress) -> Outcome:
    from model.dbn import DBNModel
    from model.planning import ValueIterationPlanner
    from simulator.rollout import run_policy

    p = job.params
    record = storage.get_model(job.owner, job.model_id or "")
    if record is None:
        raise StorageError(f"model {job.model_id} was deleted before the job started")
    progress("loading", 0.0, f"loading model {record.id}")
    model = DBNModel.load(storage.verified_model_dir(record) / "dbn")
    progress("planning", 0.05, "value iteration on the fitted model")
    policy = ValueIterationPlanner().plan(model)
    progress.check()
    staged_video = storage.staging_dir() / "episode0.gif" if p.get("render") else None
    summary = run_policy(p["task"], p["layout"], policy, p["episodes"], p["seed"], render_path=staged_video,
                         progress=progress.span(0.1, 0.98))
    result = _jsonable(summary.to_json())
    result.pop("rendered", None)  # server-side paths; the video is served by /v1/rollouts/{id}/video
    artifacts: dict[str, dict[str, str]] = {}
    cleanup: list[Path] = []
    if staged_video is not None and staged_video.exists():
        target = storage.artifact_path(job.id, "episode0.gif")
        sha = atomic_write(target, staged_video.read_bytes())
        shutil.rmtree(staged_video.parent, ignore_errors=True)
        artifacts["episode0.gif"] = {"sha256": sha, "media_type": "image/gif"}
        cleanup.append(target.parent)
        assert sha256_file(target) == sha
    return Outcome(result={"rollout": result, "video": bool(artifacts)}, artifacts=artifacts, cleanup=cleanup)


def _jsonable(value: Any) -> Any:
    """Plain JSON types (numpy scalars and arrays become floats and lists)."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and value != value:
        return None
    return value


Handler = Callable[[Storage, JobRecord, JobProgress], Outcome]
HANDLERS: dict[str, Handler] = {"discover": _discover, "simulate": _simulate, "rollout": _rollout}
