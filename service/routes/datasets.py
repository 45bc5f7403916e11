"""/v1/datasets: upload (JSON interchange or multipart NPZ), list, read, delete."""

from __future__ import annotations

import json
import zipfile
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException

from model.data import Dataset
from service.deps import OwnerDep, SettingsDep, StorageDep, found
from service.errors import BadRequest, Conflict, InvalidContent, UnsupportedMediaType
from service.problems import problems
from service.schemas import DatasetList, DatasetPublic, DatasetUpload

router = APIRouter(prefix="/datasets", tags=["datasets"], responses=problems(401, 500))

_UPLOAD_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/DatasetUpload"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "additionalProperties": False,
                    "properties": {
                        "file": {"type": "string", "format": "binary", "description": "one .npz dataset"},
                        "name": {"type": "string", "minLength": 1, "description": "overrides the stored name"},
                    },
                },
            },
        },
    }
}


def _parse_json(payload: bytes) -> Dataset:
    """Structure first (the documented schema, so unknown keys and wrong types are refused), then content."""
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadRequest(f"the body is not valid JSON ({exc})") from None
    try:
        DatasetUpload.model_validate(doc)
    except ValidationError as exc:
        errors = []
        for e in exc.errors()[:20]:
            loc = list(e["loc"])
            episode = loc[1] if len(loc) > 1 and loc[0] == "trajectories" and isinstance(loc[1], int) else None
            errors.append({"field": _path(loc), "episode": episode, "reason": e["msg"]})
        raise InvalidContent("; ".join(f"{x['field']}: {x['reason']}" for x in errors[:5]), errors=errors) from None
    return Dataset.from_json(doc)


def _path(loc: list[Any]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out or "body"


def _parse_npz(upload: UploadFile, name: str | None, stream_min_steps: int) -> Dataset | int:
    """The uploaded dataset, or its number of steps when it is big enough to be stored in chunks."""
    upload.file.seek(0)
    if not zipfile.is_zipfile(upload.file):  # a readable multipart body whose file is not an NPZ: bad content
        raise InvalidContent(f"{upload.filename or 'the file'} is not an .npz (zip) archive",
                             errors=[{"field": "file", "episode": None, "reason": "not an .npz archive"}])
    upload.file.seek(0)
    steps = _npz_steps(upload)
    if steps is not None and steps >= stream_min_steps:
        return steps
    upload.file.seek(0)
    return Dataset.from_npz(upload.file, name=name)  # type: ignore[arg-type]


def _npz_steps(upload: UploadFile) -> int | None:
    """Sum of the archive's ``episode_lengths`` (read alone), None when it cannot be read that way."""
    try:
        with zipfile.ZipFile(upload.file) as archive, archive.open("episode_lengths.npy") as member:
            lengths = np.lib.format.read_array(member, allow_pickle=False)
        return int(lengths.sum()) if lengths.dtype.kind in "iu" else None
    except (KeyError, ValueError, OSError, zipfile.BadZipFile):
        return None  # the in-memory reader gives the precise error


@router.post(
    "", status_code=201, response_model=DatasetPublic, openapi_extra=_UPLOAD_BODY,
    responses={200: {"model": DatasetPublic, "description": "The same content was already stored by this key"},
               201: {"headers": {"Location": {"schema": {"type": "string"}, "description": "/v1/datasets/{id}"}}},
               **problems(400, 413, 415, 422)},
)
async def create_dataset(request: Request, response: Response, storage: StorageDep, owner: OwnerDep,
                         settings: SettingsDep) -> DatasetPublic:
    """Store a dataset after validating it; the same content again returns the stored one (200).

    An NPZ of at least ``LATCHGRAPH_STREAM_MIN_STEPS`` steps is validated and stored chunk by
    chunk (it needs the ``meta`` member that ``Dataset.to_npz_bytes`` writes).
    """
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type == "application/json":
        payload = await request.body()
        dataset = await run_in_threadpool(_parse_json, payload)
    elif content_type == "multipart/form-data":
        if "boundary=" not in request.headers.get("content-type", ""):
            raise BadRequest("unreadable multipart body (no boundary in Content-Type)")
        try:
            form = await request.form(max_files=1, max_fields=4)
        except MultiPartException as exc:
            raise BadRequest(f"unreadable multipart body ({exc.message})") from None
        try:
            if not form:
                raise BadRequest("unreadable multipart body (no complete part)")
            upload = form.get("file")
            name = form.get("name")
            if not isinstance(upload, UploadFile):
                raise InvalidContent("the multipart body needs one file part named 'file'",
                                     errors=[{"field": "file", "episode": None, "reason": "missing"}])
            if name is not None and (not isinstance(name, str) or not name):
                raise InvalidContent("the 'name' part must be a non-empty text field",
                                     errors=[{"field": "name", "episode": None, "reason": "must be non-empty text"}])
            parsed = await run_in_threadpool(_parse_npz, upload, name, settings.stream_min_steps)
            if isinstance(parsed, Dataset):
                dataset = parsed
            else:  # big: validated, hashed and stored chunk by chunk, never whole in memory
                upload.file.seek(0)
                record, created = await run_in_threadpool(storage.add_dataset_file, owner, upload.file, name,
                                                          "upload")
                response.status_code = 201 if created else 200
                response.headers["Location"] = f"/v1/datasets/{record.id}"
                return DatasetPublic.of(record)
        finally:
            await form.close()
    else:
        raise UnsupportedMediaType(f"send application/json or multipart/form-data, not {content_type or 'nothing'}")
    record, created = await run_in_threadpool(storage.add_dataset, owner, dataset, "upload")
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"/v1/datasets/{record.id}"
    return DatasetPublic.of(record)


@router.get("", response_model=DatasetList, responses=problems(422))
def list_datasets(storage: StorageDep, owner: OwnerDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                  offset: Annotated[int, Query(ge=0, le=2**53)] = 0) -> DatasetList:
    records, total = storage.list_datasets(owner, limit, offset)
    return DatasetList(items=[DatasetPublic.of(r) for r in records], total=total, limit=limit, offset=offset)


@router.get("/{dataset_id}", response_model=DatasetPublic, responses=problems(404, 422))
def get_dataset(dataset_id: str, storage: StorageDep, owner: OwnerDep) -> DatasetPublic:
    return DatasetPublic.of(found(storage.get_dataset(owner, dataset_id), "dataset", dataset_id))


@router.delete("/{dataset_id}", status_code=204, response_class=Response, responses=problems(404, 409, 422))
def delete_dataset(dataset_id: str, storage: StorageDep, owner: OwnerDep) -> Response:
    """Delete a dataset and its file; 409 while a queued or running job reads it."""
    outcome = found(storage.delete_dataset(owner, dataset_id), "dataset", dataset_id)
    if outcome == "in_use":
        raise Conflict(f"dataset {dataset_id!r} is used by a queued or running job; cancel it first")
    return Response(status_code=204)
