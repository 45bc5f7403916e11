"""/healthz (the process answers) and /readyz (database, data directory and executor usable)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.schemas import Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz() -> Health:
    return Health(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {"model": Readiness, "description": "Not ready"}})
def readyz(request: Request) -> Readiness | JSONResponse:
    storage = getattr(request.app.state, "storage", None)
    executor = getattr(request.app.state, "executor", None)
    database = storage is not None and storage.ping()
    data_dir = storage is not None and (storage.data_dir / "datasets").is_dir()
    ready = Readiness(status="ready" if database and data_dir and executor is not None else "not ready",
                      database=database, data_dir=data_dir, executor=executor is not None)
    if ready.status != "ready":
        return JSONResponse(ready.model_dump(), status_code=503)
    return ready
