"""/v1/rollouts: artefacts of rollout jobs (the rollout id is its job id)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from service.deps import OwnerDep, StorageDep, found
from service.errors import Conflict, NotFound
from service.problems import problems

router = APIRouter(prefix="/rollouts", tags=["rollouts"], responses=problems(401, 500))


class GIFResponse(Response):
    media_type = "image/gif"


@router.get("/{rollout_id}/video", response_class=GIFResponse, responses={
    200: {"description": "GIF of the first episode", "content": {"image/gif": {"schema": {"type": "string",
                                                                                           "format": "binary"}}}},
    **problems(404, 409)})
def get_rollout_video(rollout_id: str, storage: StorageDep, owner: OwnerDep) -> GIFResponse:
    """The first episode of a rendered rollout; 409 while the rollout is still running."""
    job = found(storage.get_job(owner, rollout_id), "rollout", rollout_id)
    if job.kind != "rollout":
        raise NotFound(f"no rollout {rollout_id!r} (job {rollout_id} is a {job.kind} job)")
    if not job.terminal:
        raise Conflict(f"rollout {rollout_id!r} is {job.state}; the video exists once it has succeeded")
    payload = storage.read_artifact(job, "episode0.gif")
    if payload is None:
        reason = "was not rendered (submit it with render: true)" if job.state == "succeeded" else job.state
        raise NotFound(f"rollout {rollout_id!r} has no video: it {reason}")
    return GIFResponse(payload, headers={"Cache-Control": "private, max-age=3600"})
