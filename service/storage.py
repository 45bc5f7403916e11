"""Durable state: SQLite (WAL, busy timeout) for metadata, a data directory for files.

Layout of ``Settings.data_dir``::

    latchgraph.db                      metadata (datasets, jobs, models)
    datasets/<id>.npz                  canonical NPZ of each dataset
    models/<id>/graph.json             the causal graph
    models/<id>/dbn/...                the fitted DBN (DBNModel.save)
    artifacts/<job id>/<name>          job outputs such as rollout GIFs
    tmp/                               staging area; emptied at start

Every file is written to ``tmp/`` (or beside its target), fsynced and renamed into
place, and its sha256 is recorded in the database in the same transaction that makes
the row visible; reading a file checks it. A row therefore never points at a
half-written file; a crash can only leave an orphan file, which is harmless.

Functions return values or ``None``; the API layer decides the HTTP status.
Both the web process and the job workers open this store (one connection per thread).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO, Literal

from service.errors import StorageError

JobState = Literal["queued", "running", "cancelling", "succeeded", "failed", "cancelled"]
ACTIVE_STATES: tuple[str, ...] = ("queued", "running", "cancelling")
TERMINAL_STATES: tuple[str, ...] = ("succeeded", "failed", "cancelled")

SCHEMA = """
CREATE TABLE IF NOT EXISTS datasets (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    name TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    n_episodes INTEGER NOT NULL,
    n_steps INTEGER NOT NULL,
    attributes TEXT NOT NULL,
    action_space TEXT NOT NULL,
    file_sha256 TEXT NOT NULL,
    size_bytes INTEGER NOT NULL,
    source TEXT NOT NULL,
    created_at TEXT NOT NULL,
    UNIQUE (owner, sha256)
);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    kind TEXT NOT NULL,
    state TEXT NOT NULL,
    params TEXT NOT NULL,
    dataset_id TEXT,
    model_id TEXT,
    progress_fraction REAL NOT NULL DEFAULT 0,
    progress_stage TEXT NOT NULL DEFAULT 'queued',
    progress_message TEXT NOT NULL DEFAULT '',
    error TEXT,
    result TEXT,
    artifacts TEXT NOT NULL DEFAULT '{}',
    idempotency_key TEXT,
    request_hash TEXT,
    worker_pid INTEGER,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    UNIQUE (owner, idempotency_key)
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state);
CREATE TABLE IF NOT EXISTS models (
    id TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    job_id TEXT NOT NULL,
    config TEXT NOT NULL,
    metrics TEXT NOT NULL,
    summary TEXT NOT NULL,
    manifest TEXT NOT NULL,
    created_at TEXT NOT NULL
);
"""


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")


def new_id(prefix: str) -> str:
    return f"{prefix}_{secrets.token_hex(8)}"


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def atomic_write(path: Path, payload: bytes) -> str:
    """Write ``payload`` to ``path`` via a fsynced temporary file and a rename; returns its sha256."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    return hashlib.sha256(payload).hexdigest()


def manifest_of(directory: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``directory``, fsyncing each."""
    manifest = {}
    for file in sorted(p for p in directory.rglob("*") if p.is_file()):
        with open(file, "rb") as fh:
            os.fsync(fh.fileno())
        manifest[file.relative_to(directory).as_posix()] = sha256_file(file)
    return manifest


def verify_manifest(directory: Path, manifest: dict[str, str]) -> None:
    for rel, expected in manifest.items():
        file = directory / rel
        if not file.is_file():
            raise StorageError(f"{file} is missing")
        if sha256_file(file) != expected:
            raise StorageError(f"{file} does not match its recorded sha256")


@dataclass(frozen=True)
class DatasetRecord:
    id: str
    owner: str
    name: str
    sha256: str
    n_episodes: int
    n_steps: int
    attributes: list[dict[str, Any]]
    action_space: dict[str, Any]
    file_sha256: str
    size_bytes: int
    source: str
    created_at: str


@dataclass(frozen=True)
class JobRecord:
    id: str
    owner: str
    kind: str
    state: str
    params: dict[str, Any]
    dataset_id: str | None
    model_id: str | None
    progress_fraction: float
    progress_stage: str
    progress_message: str
    error: dict[str, Any] | None
    result: dict[str, Any] | None
    artifacts: dict[str, dict[str, str]]
    idempotency_key: str | None
    request_hash: str | None
    worker_pid: int | None
    created_at: str
    started_at: str | None
    finished_at: str | None

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES


@dataclass(frozen=True)
class ModelRecord:
    id: str
    owner: str
    dataset_id: str
    job_id: str
    config: dict[str, Any]
    metrics: dict[str, Any]
    summary: dict[str, Any]
    manifest: dict[str, str]
    created_at: str


_JSON_COLUMNS = {"attributes", "action_space", "params", "error", "result", "artifacts", "config", "metrics",
                 "summary", "manifest"}


def _decode(row: sqlite3.Row) -> dict[str, Any]:
    out = dict(row)
    for key in _JSON_COLUMNS & out.keys():
        if out[key] is not None:
            out[key] = json.loads(out[key])
    return out


class Storage:
    """The metadata database and the file tree of one data directory."""

    def __init__(self, data_dir: Path, db_path: Path, busy_timeout_s: float = 30.0) -> None:
        self.data_dir = Path(data_dir)
        self.db_path = Path(db_path)
        self.busy_timeout_s = busy_timeout_s
        self._local = threading.local()

    @classmethod
    def from_settings(cls, settings: Any) -> Storage:
        return cls(settings.data_dir, settings.database_path, settings.busy_timeout_s)

    # -- set-up ------------------------------------------------------------------------------
    def init(self) -> None:
        """Create the directories and tables; empty the staging area."""
        for sub in ("datasets", "models", "artifacts", "tmp"):
            (self.data_dir / sub).mkdir(parents=True, exist_ok=True)
        self.db_path.parent.mkdir(parents=True, exist_ok=True)
        for leftover in (self.data_dir / "tmp").iterdir():
            shutil.rmtree(leftover, ignore_errors=True) if leftover.is_dir() else leftover.unlink(missing_ok=True)
        with self._conn() as conn:
            conn.executescript(SCHEMA)

    def ping(self) -> bool:
        try:
            self._conn().execute("SELECT 1").fetchone()
            return (self.data_dir / "tmp").is_dir()
        except sqlite3.Error:
            return False

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None or getattr(self._local, "pid", None) != os.getpid():
            conn = sqlite3.connect(self.db_path, timeout=self.busy_timeout_s, isolation_level=None)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA busy_timeout={int(self.busy_timeout_s * 1000)}")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (BEGIN IMMEDIATE takes the write lock at once, waiting up to the busy timeout)."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    def staging_dir(self) -> Path:
        path = self.data_dir / "tmp" / secrets.token_hex(8)
        path.mkdir(parents=True)
        return path

    # -- datasets ----------------------------------------------------------------------------
    def dataset_path(self, dataset_id: str) -> Path:
        return self.data_dir / "datasets" / f"{dataset_id}.npz"

    def add_dataset(self, owner: str, dataset: Any, source: str = "upload") -> tuple[DatasetRecord, bool]:
        """Store a validated :class:`model.data.Dataset`; returns ``(record, created)``.

        The same content (``Dataset.sha256``) stored again by the same owner returns the
        existing record and ``created=False``.
        """
        existing = self.find_dataset_by_sha(owner, dataset.sha256)
        if existing is not None:
            return existing, False
        dataset_id = new_id("ds")
        payload = dataset.to_npz_bytes()
        path = self.dataset_path(dataset_id)
        file_sha = atomic_write(path, payload)
        record = DatasetRecord(
            id=dataset_id, owner=owner, name=dataset.name, sha256=dataset.sha256,
            n_episodes=dataset.n_episodes, n_steps=dataset.n_steps,
            attributes=[a.to_json() for a in dataset.attributes], action_space=dataset.action_space.to_json(),
            file_sha256=file_sha, size_bytes=len(payload), source=source, created_at=now(),
        )
        return self._insert_dataset(record, path)

    def _insert_dataset(self, record: DatasetRecord, path: Path) -> tuple[DatasetRecord, bool]:
        try:
            with self._tx() as conn:
                conn.execute(
                    "INSERT INTO datasets VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                    (record.id, record.owner, record.name, record.sha256, record.n_episodes, record.n_steps,
                     json.dumps(record.attributes), json.dumps(record.action_space), record.file_sha256,
                     record.size_bytes, record.source, record.created_at),
                )
        except sqlite3.IntegrityError:  # the same content arrived concurrently
            path.unlink(missing_ok=True)
            existing = self.find_dataset_by_sha(record.owner, record.sha256)
            if existing is None:
                raise
            return existing, False
        return record, True

    def add_dataset_file(self, owner: str, source: BinaryIO, name: str | None = None,
                         source_kind: str = "upload") -> tuple[DatasetRecord, bool]:
        """Store the dataset NPZ read from ``source`` without holding it: copied to staging, read in
        chunks (each validated as a :class:`model.data.Dataset`), rewritten in the canonical format,
        hashed member by member. Returns ``(record, created)`` as :meth:`add_dataset` does."""
        from model.streaming import NpzChunks, NpzWriter

        staged = self.staging_dir()
        try:
            raw = staged / "upload.npz"
            with open(raw, "wb") as fh:
                shutil.copyfileobj(source, fh, 1 << 20)
            chunks = NpzChunks(raw)
            canonical = staged / "canonical.npz"
            with NpzWriter(canonical, chunks.attributes, chunks.action_space, name or chunks.name) as writer:
                for chunk in chunks:  # building each chunk's Dataset validates it
                    writer.add(chunk)
            stored = NpzChunks(canonical)
            sha256 = stored.sha256()
            existing = self.find_dataset_by_sha(owner, sha256)
            if existing is not None:
                return existing, False
            dataset_id = new_id("ds")
            path = self.dataset_path(dataset_id)
            path.parent.mkdir(parents=True, exist_ok=True)
            file_sha = _file_sha256(canonical)
            size = canonical.stat().st_size
            os.replace(canonical, path)
            _fsync_dir(path.parent)
        finally:
            shutil.rmtree(staged, ignore_errors=True)
        lengths = stored.episode_lengths
        record = DatasetRecord(
            id=dataset_id, owner=owner, name=name or stored.name, sha256=sha256,
            n_episodes=int(lengths.shape[0]), n_steps=int(lengths.sum()),
            attributes=[a.to_json() for a in stored.attributes], action_space=stored.action_space.to_json(),
            file_sha256=file_sha, size_bytes=size, source=source_kind, created_at=now(),
        )
        return self._insert_dataset(record, path)

    def find_dataset_by_sha(self, owner: str, sha256: str) -> DatasetRecord | None:
        row = self._conn().execute("SELECT * FROM datasets WHERE owner=? AND sha256=?", (owner, sha256)).fetchone()
        return DatasetRecord(**_decode(row)) if row else None

    def get_dataset(self, owner: str, dataset_id: str) -> DatasetRecord | None:
        row = self._conn().execute("SELECT * FROM datasets WHERE owner=? AND id=?", (owner, dataset_id)).fetchone()
        return DatasetRecord(**_decode(row)) if row else None

    def list_datasets(self, owner: str, limit: int = 100, offset: int = 0) -> tuple[list[DatasetRecord], int]:
        conn = self._conn()
        rows = conn.execute("SELECT * FROM datasets WHERE owner=? ORDER BY created_at, id LIMIT ? OFFSET ?",
                            (owner, limit, offset)).fetchall()
        total = conn.execute("SELECT COUNT(*) FROM datasets WHERE owner=?", (owner,)).fetchone()[0]
        return [DatasetRecord(**_decode(r)) for r in rows], int(total)

    def delete_dataset(self, owner: str, dataset_id: str) -> Literal["deleted", "in_use"] | None:
        """``None`` when unknown; ``"in_use"`` while a queued or running job reads it."""
        with self._tx() as conn:
            row = conn.execute("SELECT id FROM datasets WHERE owner=? AND id=?", (owner, dataset_id)).fetchone()
            if row is None:
                return None
            busy = conn.execute(
                f"SELECT COUNT(*) FROM jobs WHERE dataset_id=? AND state IN ({','.join('?' * len(ACTIVE_STATES))})",
                (dataset_id, *ACTIVE_STATES)).fetchone()[0]
            if busy:
                return "in_use"
            conn.execute("DELETE FROM datasets WHERE id=?", (dataset_id,))
        self.dataset_path(dataset_id).unlink(missing_ok=True)
        return "deleted"

    def load_dataset(self, record: DatasetRecord) -> Any:
        """The stored :class:`model.data.Dataset`, after checking the file's sha256."""
        from model.data import Dataset

        path = self.dataset_path(record.id)
        try:
            payload = path.read_bytes()
        except OSError as exc:
            raise StorageError(f"dataset file {path} cannot be read ({exc.strerror})") from None
        if hashlib.sha256(payload).hexdigest() != record.file_sha256:
            raise StorageError(f"dataset file {path} does not match its recorded sha256")
        return Dataset.from_npz(payload)

    # -- jobs --------------------------------------------------------------------------------
    def create_job(self, owner: str, kind: str, params: dict[str, Any], *, dataset_id: str | None = None,
                   model_id: str | None = None, idempotency_key: str | None = None,
                   request_hash: str | None = None) -> tuple[JobRecord, bool]:
        """Insert a queued job; with an idempotency key already used by ``owner``, return that job instead."""
        job_id = new_id("job")
        with self._tx() as conn:
            if idempotency_key is not None:
                row = conn.execute("SELECT * FROM jobs WHERE owner=? AND idempotency_key=?",
                                   (owner, idempotency_key)).fetchone()
                if row is not None:
                    return JobRecord(**_decode(row)), False
            conn.execute(
                "INSERT INTO jobs (id, owner, kind, state, params, dataset_id, model_id, idempotency_key,"
                " request_hash, created_at) VALUES (?,?,?,?,?,?,?,?,?,?)",
                (job_id, owner, kind, "queued", json.dumps(params), dataset_id, model_id, idempotency_key,
                 request_hash, now()),
            )
        job = self.job(job_id)
        assert job is not None
        return job, True

    def job(self, job_id: str) -> JobRecord | None:
        """A job by id whoever owns it (workers and the executor use this)."""
        row = self._conn().execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone()
        return JobRecord(**_decode(row)) if row else None

    def get_job(self, owner: str, job_id: str) -> JobRecord | None:
        job = self.job(job_id)
        return job if job is not None and job.owner == owner else None

    def list_jobs(self, owner: str, limit: int = 100, offset: int = 0,
                  state: str | None = None) -> tuple[list[JobRecord], int]:
        where, args = "owner=?", [owner]
        if state is not None:
            where += " AND state=?"
            args.append(state)
        conn = self._conn()
        rows = conn.execute(f"SELECT * FROM jobs WHERE {where} ORDER BY created_at, id LIMIT ? OFFSET ?",
                            (*args, limit, offset)).fetchall()
        total = conn.execute(f"SELECT COUNT(*) FROM jobs WHERE {where}", args).fetchone()[0]
        return [JobRecord(**_decode(r)) for r in rows], int(total)

    def jobs_in_states(self, states: tuple[str, ...]) -> list[JobRecord]:
        rows = self._conn().execute(
            f"SELECT * FROM jobs WHERE state IN ({','.join('?' * len(states))}) ORDER BY created_at, id",
            states).fetchall()
        return [JobRecord(**_decode(r)) for r in rows]

    def claim_job(self, job_id: str, pid: int) -> JobRecord | None:
        """queued -> running for the worker ``pid``; ``None`` when the job is no longer queued."""
        with self._tx() as conn:
            cur = conn.execute(
                "UPDATE jobs SET state='running', started_at=?, worker_pid=?, progress_stage='starting'"
                " WHERE id=? AND state='queued'", (now(), pid, job_id))
            if cur.rowcount == 0:
                conn.execute("UPDATE jobs SET state='cancelled', finished_at=? WHERE id=? AND state='cancelling'",
                             (now(), job_id))
                return None
        return self.job(job_id)

    def requeue_job(self, job_id: str, message: str) -> bool:
        """running -> queued, for an executor that runs the job again after its worker died."""
        with self._tx() as conn:
            cur = conn.execute("UPDATE jobs SET state='queued', worker_pid=NULL, progress_stage='retrying',"
                               " progress_message=? WHERE id=? AND state='running'", (message[:1000], job_id))
        return cur.rowcount > 0

    def update_progress(self, job_id: str, fraction: float, stage: str, message: str) -> str | None:
        """Record progress of a running job; returns the job's state (``cancelling`` asks the job to stop)."""
        with self._tx() as conn:
            conn.execute(
                "UPDATE jobs SET progress_fraction=?, progress_stage=?, progress_message=?"
                " WHERE id=? AND state IN ('running', 'cancelling')",
                (min(max(float(fraction), 0.0), 1.0), stage[:200], message[:1000], job_id))
            row = conn.execute("SELECT state FROM jobs WHERE id=?", (job_id,)).fetchone()
        return row[0] if row else None

    def job_state(self, job_id: str) -> str | None:
        row = self._conn().execute("SELECT state FROM jobs WHERE id=?", (job_id,)).fetchone()
        return row[0] if row else None

    def request_cancel(self, owner: str, job_id: str) -> JobRecord | None:
        """queued -> cancelled, running -> cancelling; a finished job is returned unchanged."""
        with self._tx() as conn:
            conn.execute("UPDATE jobs SET state='cancelled', finished_at=?, progress_stage='cancelled'"
                         " WHERE id=? AND owner=? AND state='queued'", (now(), job_id, owner))
            conn.execute("UPDATE jobs SET state='cancelling' WHERE id=? AND owner=? AND state='running'",
                         (job_id, owner))
        return self.get_job(owner, job_id)

    def finish_job(self, job_id: str, state: JobState, *, error: dict[str, Any] | None = None,
                   result: dict[str, Any] | None = None, artifacts: dict[str, dict[str, str]] | None = None,
                   model: ModelRecord | None = None) -> bool:
        """End a running job (and register its model) in one transaction.

        Returns False (and changes nothing) when the job is no longer running, e.g. after
        the server marked it interrupted: a late worker cannot resurrect it.
        """
        with self._tx() as conn:
            row = conn.execute("SELECT state FROM jobs WHERE id=?", (job_id,)).fetchone()
            if row is None or row[0] not in ("running", "cancelling"):
                return False
            if model is not None:
                conn.execute(
                    "INSERT INTO models VALUES (?,?,?,?,?,?,?,?,?)",
                    (model.id, model.owner, model.dataset_id, model.job_id, json.dumps(model.config),
                     json.dumps(model.metrics), json.dumps(model.summary), json.dumps(model.manifest),
                     model.created_at))
            fraction_sql = ", progress_fraction=1" if state == "succeeded" else ""
            conn.execute(
                f"UPDATE jobs SET state=?, error=?, result=?, artifacts=?, finished_at=?, progress_stage=?"
                f"{fraction_sql} WHERE id=?",
                (state, json.dumps(error) if error is not None else None,
                 json.dumps(result) if result is not None else None, json.dumps(artifacts or {}), now(), state,
                 job_id))
        return True

    def recover(self, interrupted_error: dict[str, Any]) -> tuple[list[str], list[str]]:
        """After a restart: running jobs -> failed (``interrupted_error``), cancelling -> cancelled.

        Returns ``(failed ids, queued ids)``; queued jobs never started and can be submitted again.
        """
        with self._tx() as conn:
            failed = [r[0] for r in conn.execute("SELECT id FROM jobs WHERE state='running'").fetchall()]
            conn.execute("UPDATE jobs SET state='failed', error=?, finished_at=?, progress_stage='failed'"
                         " WHERE state='running'", (json.dumps(interrupted_error), now()))
            conn.execute("UPDATE jobs SET state='cancelled', finished_at=?, progress_stage='cancelled'"
                         " WHERE state='cancelling'", (now(),))
            queued = [r[0] for r in conn.execute("SELECT id FROM jobs WHERE state='queued' ORDER BY created_at")]
        return failed, queued

    def artifact_path(self, job_id: str, name: str) -> Path:
        return self.data_dir / "artifacts" / job_id / name

    def read_artifact(self, job: JobRecord, name: str) -> bytes | None:
        entry = job.artifacts.get(name)
        if entry is None:
            return None
        path = self.artifact_path(job.id, name)
        try:
            payload = path.read_bytes()
        except OSError as exc:
            raise StorageError(f"artifact {path} cannot be read ({exc.strerror})") from None
        if hashlib.sha256(payload).hexdigest() != entry["sha256"]:
            raise StorageError(f"artifact {path} does not match its recorded sha256")
        return payload

    # -- models ------------------------------------------------------------------------------
    def model_dir(self, model_id: str) -> Path:
        return self.data_dir / "models" / model_id

    def place_model_files(self, model_id: str, staged: Path) -> dict[str, str]:
        """Move a fully written staging directory to ``models/<id>``; returns its manifest."""
        manifest = manifest_of(staged)
        target = self.model_dir(model_id)
        os.replace(staged, target)
        _fsync_dir(target.parent)
        return manifest

    def get_model(self, owner: str, model_id: str) -> ModelRecord | None:
        row = self._conn().execute("SELECT * FROM models WHERE owner=? AND id=?", (owner, model_id)).fetchone()
        return ModelRecord(**_decode(row)) if row else None

    def list_models(self, owner: str, limit: int = 100, offset: int = 0) -> tuple[list[ModelRecord], int]:
        conn = self._conn()
        rows = conn.execute("SELECT * FROM models WHERE owner=? ORDER BY created_at, id LIMIT ? OFFSET ?",
                            (owner, limit, offset)).fetchall()
        total = conn.execute("SELECT COUNT(*) FROM models WHERE owner=?", (owner,)).fetchone()[0]
        return [ModelRecord(**_decode(r)) for r in rows], int(total)

    def delete_model(self, owner: str, model_id: str) -> Literal["deleted", "in_use"] | None:
        with self._tx() as conn:
            row = conn.execute("SELECT id FROM models WHERE owner=? AND id=?", (owner, model_id)).fetchone()
            if row is None:
                return None
            busy = conn.execute(
                f"SELECT COUNT(*) FROM jobs WHERE model_id=? AND state IN ({','.join('?' * len(ACTIVE_STATES))})",
                (model_id, *ACTIVE_STATES)).fetchone()[0]
            if busy:
                return "in_use"
            conn.execute("DELETE FROM models WHERE id=?", (model_id,))
        shutil.rmtree(self.model_dir(model_id), ignore_errors=True)
        return "deleted"

    def verified_model_dir(self, record: ModelRecord) -> Path:
        """The model's directory after checking every file against the manifest."""
        directory = self.model_dir(record.id)
        verify_manifest(directory, record.manifest)
        return directory
