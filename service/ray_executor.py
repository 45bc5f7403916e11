"""A :class:`service.jobs.JobExecutor` on Ray: every job is one Ray task running the same ``run_job``.

::

    web process (Ray driver)                                 Ray worker (the web process's node)
    submit(job_id) ──► _ray_job.options(num_cpus, max_retries).remote(location, job_id)
                                                     ──►  check version + data dir, take over a row a dead
                                                          attempt left 'running', run_job(location, job_id)
                                                          (claim -> handler -> finish, progress in SQLite;
                                                          discovery's searches fan out as more Ray tasks)
    watcher thread: ray.wait(futures) ──► a task that ended without writing its end (worker died after
                    max_retries, node lost, environment wrong) is recorded as failed, with problem details;
                    a job 'cancelling' for longer than cancel_grace_s gets ray.cancel (then force=True).

SQLite stays the source of truth for job state: the worker writes it as in the process
executor, and the watcher writes only what a dead or cancelled task could not.

Retries: Ray runs a task again when its worker process dies (``max_retries``; exceptions
are not retried, and ``run_job`` never raises for a job failure). The new attempt finds the
row ``running`` under the dead worker, puts it back to ``queued`` and runs the job from the
start; its partial files were staged and are never published. There is one Ray task per
job id (``submit`` ignores a job already in flight), so a ``running`` row at the start of a
task always belongs to a dead attempt.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from service.jobs import INTERRUPTED, StoreLocation, job_problem, run_job
from service.ray_mapper import import_ray, init_ray
from service.storage import Storage, now

log = logging.getLogger("latchgraph.ray")


def latchgraph_version() -> str:
    try:
        return version("latchgraph")
    except PackageNotFoundError:  # a source checkout on PYTHONPATH
        return "unknown"


class WorkerEnvironmentError(RuntimeError):
    """The Ray worker cannot run this deployment's jobs (another latchgraph version, no data dir)."""


def _ray_job(location: StoreLocation, job_id: str, expected_version: str, run: Any = run_job) -> str:
    """The Ray task of one job (runs in a Ray worker); returns the job's state when it ends."""
    here = latchgraph_version()
    if expected_version != "unknown" and here not in (expected_version, "unknown"):
        raise WorkerEnvironmentError(
            f"this Ray worker has latchgraph {here}, the server {expected_version}: install the same version")
    if not Path(location.db_path).is_file():
        raise WorkerEnvironmentError(
            f"this Ray worker ({os.uname().nodename}) cannot see the job database {location.db_path}: "
            "the data directory must be on a filesystem shared by the server and every Ray node")
    storage = location.open()
    try:
        _take_over(storage, job_id)
    finally:
        storage.close()
    run(location, job_id)
    storage = location.open()
    try:
        return storage.job_state(job_id) or "missing"
    finally:
        storage.close()


def _take_over(storage: Storage, job_id: str) -> None:
    """A row left ``running`` means Ray retried this task after its worker died: run it again from queued."""
    storage.requeue_job(job_id, f"{now()}: the previous worker died; running the job again")


class RayJobExecutor:
    """Jobs as Ray tasks with ``num_cpus`` each, retried ``max_retries`` times when a worker dies.

    With ``address=None`` and Ray not yet initialised in this process, a local Ray is
    started (and shut down with the executor); otherwise the executor joins the cluster
    at ``address`` (``auto``, ``host:port`` or ``ray://host:10001``). When Ray is already
    initialised (tests, notebooks) that connection is used and left open.
    ``run`` is the job entry point (``service.jobs.run_job``; tests swap in misbehaving ones).

    ``pin_to_node`` (default) runs the job tasks on this process's Ray node, beside the SQLite
    database and the data directory (docs/RAY.md); False lets Ray place them anywhere, which
    needs a store every node can write to safely (not SQLite over a network filesystem).
    """

    def __init__(self, location: StoreLocation, *, address: str | None = None, num_cpus: float = 1.0,
                 max_retries: int = 1, cancel_grace_s: float = 10.0, poll_s: float = 0.5, run: Any = run_job,
                 pin_to_node: bool = True, init_options: dict[str, Any] | None = None) -> None:
        ray = import_ray()
        self.location = location
        self.max_retries = max_retries
        self.cancel_grace_s = cancel_grace_s
        self.poll_s = poll_s
        self._owns_ray = init_ray(address, **(init_options or {}))
        self._ray = ray
        self._task = ray.remote(_ray_job)
        self._options: dict[str, Any] = {"num_cpus": num_cpus, "max_retries": max_retries, "retry_exceptions": False}
        if pin_to_node:
            # SQLite in WAL mode needs every writer on one host: job tasks run on this process's
            # node; discovery's search tasks (no store access) go anywhere in the cluster.
            from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

            self.node_id = ray.get_runtime_context().get_node_id()
            self._options["scheduling_strategy"] = NodeAffinitySchedulingStrategy(self.node_id, soft=False)
        self._run = run
        self._version = latchgraph_version()
        self._futures: dict[str, Any] = {}  # job id -> ObjectRef
        self._cancelling: dict[str, tuple[float, int]] = {}  # job id -> (first seen cancelling, escalations)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="latchgraph-ray-watch", daemon=True)
        self._watcher.start()

    @classmethod
    def from_settings(cls, location: StoreLocation, settings: Any) -> RayJobExecutor:
        return cls(location, address=settings.ray_address, num_cpus=settings.ray_num_cpus,
                   max_retries=settings.ray_max_retries)

    # -- JobExecutor ---------------------------------------------------------------------------
    def submit(self, job_id: str) -> None:
        with self._lock:
            if job_id in self._futures:
                return
            ref = self._task.options(name=f"latchgraph-job-{job_id}", **self._options).remote(
                self.location, job_id, self._version, self._run)
            self._futures[job_id] = ref

    def cancel(self, job_id: str) -> bool:
        """Called once the store says ``cancelled`` (the job had not started): drop its Ray task."""
        with self._lock:
            ref = self._futures.get(job_id)
        if ref is None:
            return False
        self._ray.cancel(ref)  # pending: never scheduled; already in claim_job: it finds the row cancelled
        return True

    def in_flight(self) -> list[str]:
        with self._lock:
            return list(self._futures)

    def shutdown(self) -> None:
        self._stop.set()
        self._watcher.join(timeout=10)
        with self._lock:
            futures = dict(self._futures)
            self._futures.clear()
        for ref in futures.values():
            try:
                self._ray.cancel(ref, force=True)  # jobs do not outlive the server, as in the process executor
            except Exception as exc:  # an already finished task, a lost connection
                log.debug("ray.cancel at shutdown: %s", exc)
        storage = self.location.open()
        try:
            for job_id in futures:
                storage.finish_job(job_id, "failed", error=INTERRUPTED)  # only rows still running change
        finally:
            storage.close()
        if self._owns_ray:
            self._ray.shutdown()

    # -- the watcher -----------------------------------------------------------------------------
    def _watch(self) -> None:
        storage = self.location.open()
        try:
            while not self._stop.is_set():
                with self._lock:
                    refs = {ref: job_id for job_id, ref in self._futures.items()}
                if not refs:
                    self._stop.wait(self.poll_s)
                    continue
                try:
                    ready, _ = self._ray.wait(list(refs), num_returns=1, timeout=self.poll_s)
                    for ref in ready:
                        self._settle(storage, refs[ref], ref)
                    self._escalate_cancels(storage, set(refs.values()))
                except Exception:  # the watcher must survive a bad row or a transient Ray error
                    log.exception("ray watcher")
                    self._stop.wait(self.poll_s)
        finally:
            storage.close()

    def _settle(self, storage: Storage, job_id: str, ref: Any) -> None:
        """A task ended: when it could not record the job's end itself, record it here."""
        from ray.exceptions import RayError, RayTaskError, TaskCancelledError

        with self._lock:
            self._futures.pop(job_id, None)
            self._cancelling.pop(job_id, None)
        try:
            self._ray.get(ref)
            return  # run_job wrote the outcome
        except TaskCancelledError:
            self._end(storage, job_id, "cancelled", None)
        except RayTaskError as exc:  # raised inside the task before or around run_job
            cause = exc.cause if isinstance(exc.cause, BaseException) else exc
            slug = "worker-environment" if isinstance(cause, WorkerEnvironmentError) else "job-failed"
            title = "Ray worker cannot run the job" if slug == "worker-environment" else "Job failed"
            self._end(storage, job_id, "failed", job_problem(slug, title, 500, f"{type(cause).__name__}: {cause}"))
        except RayError as exc:  # the worker or its node died and the retries are used up
            log.error("job %s: its Ray worker died: %s", job_id, exc)
            detail = (f"the Ray worker running this job stopped ({type(exc).__name__}); "
                      f"it was tried {self.max_retries + 1} time(s)")
            self._end(storage, job_id, "failed", job_problem("worker-crashed", "Job worker crashed", 500, detail))

    @staticmethod
    def _end(storage: Storage, job_id: str, state: str, error: dict[str, Any] | None) -> None:
        current = storage.job_state(job_id)
        if current == "queued":  # the task never claimed it: claim, so that the row can be ended
            if storage.claim_job(job_id, 0) is None:
                return
        elif current == "cancelling":
            state, error = "cancelled", None  # stopped one way or another, as was asked
        elif current != "running":
            return  # already ended (by the worker, a cancel of a queued job, or shutdown)
        storage.finish_job(job_id, state, error=error)  # type: ignore[arg-type]

    def _escalate_cancels(self, storage: Storage, in_flight: set[str]) -> None:
        """Cooperative cancel first (the job's next progress call); after the grace, ray.cancel; then force."""
        cancelling = {job.id for job in storage.jobs_in_states(("cancelling",))} & in_flight
        t = time.monotonic()
        for job_id in cancelling:
            with self._lock:
                since, escalations = self._cancelling.setdefault(job_id, (t, 0))
                ref = self._futures.get(job_id)
            if ref is None or t - since < self.cancel_grace_s * (escalations + 1) or escalations >= 2:
                continue
            force = escalations == 1
            log.warning("job %s ignored its cancel request for %.0f s: ray.cancel(force=%s)", job_id, t - since, force)
            self._ray.cancel(ref, force=force)
            with self._lock:
                self._cancelling[job_id] = (since, escalations + 1)
