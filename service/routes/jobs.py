"""/v1/jobs: submit a discover job, list, read, cancel, follow its progress as Server-Sent Events."""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from service.configs import build_configs
from service.deps import ExecutorDep, OwnerDep, SettingsDep, StorageDep, found, require_json
from service.errors import Conflict
from service.jobs import JobExecutor
from service.problems import problems
from service.schemas import JobCreate, JobEvent, JobList, JobPublic, JobStateName
from service.storage import JobRecord, Storage

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=problems(401, 500))

LOCATION = {"Location": {"schema": {"type": "string"}, "description": "/v1/jobs/{id}"}}
IdempotencyKey = Annotated[str | None, Header(
    alias="Idempotency-Key", min_length=1, max_length=200, pattern=r"^[\x21-\x7e]+$",
    description="A retried submission with the same key returns the job of the first one")]


def request_hash(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def submit(storage: Storage, executor: JobExecutor, owner: str, kind: str, params: dict, *,
           response: Response, dataset_id: str | None = None, model_id: str | None = None,
           idempotency_key: str | None = None) -> JobPublic:
    """Commit the queued job, hand it to the executor, answer 202 with its Location (shared by all job kinds)."""
    digest = request_hash({"kind": kind, **params})
    job, created = storage.create_job(owner, kind, params, dataset_id=dataset_id, model_id=model_id,
                                      idempotency_key=idempotency_key, request_hash=digest)
    if not created and job.request_hash != digest:
        raise Conflict(f"Idempotency-Key {idempotency_key!r} was already used for a different request")
    if created:
        executor.submit(job.id)
    response.status_code = 202
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    return JobPublic.of(job)


@router.post("", status_code=202, response_model=JobPublic, dependencies=[Depends(require_json)],
             responses={202: {"headers": LOCATION}, **problems(400, 404, 409, 413, 415, 422)})
def create_job(body: JobCreate, response: Response, storage: StorageDep, executor: ExecutorDep, owner: OwnerDep,
               settings: SettingsDep, idempotency_key: IdempotencyKey = None) -> JobPublic:
    """Queue discovery + DBN fitting on a stored dataset; the job's result is ``{model_id}``.

    Datasets of at least ``LATCHGRAPH_STREAM_MIN_STEPS`` steps are read in chunks: the search
    and the fit run on a random sample of episodes, the checks and entropies on every step.
    """
    dataset = found(storage.get_dataset(owner, body.dataset_id), "dataset", body.dataset_id)
    config = body.config.model_dump(mode="json")
    build_configs(config)  # range checks of the model's dataclasses: 422 now rather than a failed job later
    params = {"dataset_id": body.dataset_id, "config": config, "stream": dataset.n_steps >= settings.stream_min_steps}
    return submit(storage, executor, owner, "discover", params,
                  response=response, dataset_id=body.dataset_id, idempotency_key=idempotency_key)


@router.get("", response_model=JobList, responses=problems(422))
def list_jobs(storage: StorageDep, owner: OwnerDep, state: JobStateName | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=2**53)] = 0) -> JobList:
    records, total = storage.list_jobs(owner, limit, offset, state)
    return JobList(items=[JobPublic.of(j) for j in records], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobPublic, responses=problems(404))
def get_job(job_id: str, storage: StorageDep, owner: OwnerDep) -> JobPublic:
    return JobPublic.of(found(storage.get_job(owner, job_id), "job", job_id))


@router.post("/{job_id}/cancel", status_code=202, response_model=JobPublic, dependencies=[Depends(require_json)],
             responses=problems(404, 409, 415))
def cancel_job(job_id: str, storage: StorageDep, executor: ExecutorDep, owner: OwnerDep) -> JobPublic:
    """Best effort: a queued job is cancelled at once, a running one stops at its next progress report."""
    before = found(storage.get_job(owner, job_id), "job", job_id)
    if before.terminal:
        raise Conflict(f"job {job_id!r} already {before.state}")
    job = storage.request_cancel(owner, job_id)
    if job is not None and job.state == "cancelled":
        executor.cancel(job_id)
    return JobPublic.of(found(job, "job", job_id))


def _event(job: JobRecord, name: str) -> str:
    public = JobPublic.of(job)
    data = JobEvent(id=job.id, state=public.state, progress=public.progress, error=public.error,
                    result=public.result)
    return f"event: {name}\nid: {job.id}\ndata: {data.model_dump_json(by_alias=True)}\n\n"


async def _follow(storage: Storage, first: JobRecord, poll_s: float = 0.25) -> AsyncIterator[str]:
    last_state, last_progress = None, None
    job: JobRecord | None = first
    idle = 0.0
    while job is not None:
        progress = (job.progress_fraction, job.progress_stage, job.progress_message)
        if job.state != last_state:
            yield _event(job, "state")
            last_state, last_progress, idle = job.state, progress, 0.0
        elif progress != last_progress:
            yield _event(job, "progress")
            last_progress, idle = progress, 0.0
        if job.terminal:
            return
        await asyncio.sleep(poll_s)
        idle += poll_s
        if idle >= 15.0:
            yield ": keep-alive\n\n"
            idle = 0.0
        job = await run_in_threadpool(storage.job, first.id)


@router.get("/{job_id}/events", response_class=StreamingResponse, responses={
    200: {"description": "``event: state`` / ``event: progress`` with a JobEvent as data; closes when the job ends",
          "content": {"text/event-stream": {
              "schema": {
                  "type": "object", "required": ["event", "data"],
                  "properties": {
                      "event": {"type": "string", "enum": ["state", "progress"]},
                      "id": {"type": "string"},
                      "data": {"type": "string", "contentMediaType": "application/json",
                               "contentSchema": {"$ref": "#/components/schemas/JobEvent"}}}},
              "example": 'event: state\nid: job_0123456789abcdef\ndata: {"id": ...}\n\n'}}},
    **problems(404)})
def job_events(job_id: str, storage: StorageDep, owner: OwnerDep) -> StreamingResponse:
    """Server-Sent Events of the job's state and progress."""
    job = found(storage.get_job(owner, job_id), "job", job_id)
    return StreamingResponse(_follow(storage, job), media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

