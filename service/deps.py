"""Annotated dependencies shared by the routers: settings, storage, executor, models, owner."""

from __future__ import annotations

import hashlib
import hmac
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.errors import NotFound, Unauthorized, UnsupportedMediaType
from service.jobs import JobExecutor
from service.settings import Settings
from service.storage import ModelRecord, Storage

LOCAL_OWNER = "local"
"""Owner of everything made while no API keys are configured."""


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_storage(request: Request) -> Storage:
    return request.app.state.storage


def get_executor(request: Request) -> JobExecutor:
    return request.app.state.executor


def get_model_cache(request: Request) -> ModelCache:
    return request.app.state.models


SettingsDep = Annotated[Settings, Depends(get_settings)]
StorageDep = Annotated[Storage, Depends(get_storage)]
ExecutorDep = Annotated[JobExecutor, Depends(get_executor)]

_bearer = HTTPBearer(auto_error=False, description="An API key from LATCHGRAPH_API_KEYS (only when keys are set)")


def owner_of_key(key: str) -> str:
    """Keys are never stored: resources record a digest of the key that made them."""
    return "key_" + hashlib.sha256(key.encode()).hexdigest()[:24]


def get_owner(settings: SettingsDep,
              credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> str:
    """The caller's identity: a digest of its API key, or ``local`` when auth is off."""
    if not settings.api_keys:
        return LOCAL_OWNER
    if credentials is None:
        raise Unauthorized("send 'Authorization: Bearer <key>'")
    offered = credentials.credentials.encode()
    for key in settings.api_keys:
        if hmac.compare_digest(offered, key.encode()):
            return owner_of_key(key)
    raise Unauthorized("unknown API key")


OwnerDep = Annotated[str, Depends(get_owner)]


def require_json(request: Request) -> None:
    """415 unless a request that carries a body declares a JSON content type."""
    has_body = request.headers.get("content-length", "0") not in ("", "0") or "transfer-encoding" in request.headers
    if not has_body:
        return
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type != "application/json" and not content_type.endswith("+json"):
        raise UnsupportedMediaType(f"expected application/json, got {content_type or 'no Content-Type'}")


class ModelCache:
    """Fitted DBNs loaded in the web process for /predict (LRU, verified against the manifest on load)."""

    def __init__(self, storage: Storage, size: int) -> None:
        self.storage, self.size = storage, size
        self._models: OrderedDict[str, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, record: ModelRecord) -> Any:
        with self._lock:
            if record.id in self._models:
                self._models.move_to_end(record.id)
                return self._models[record.id]
        from model.dbn import DBNModel

        directory: Path = self.storage.verified_model_dir(record)
        model = DBNModel.load(directory / "dbn")
        with self._lock:
            self._models[record.id] = model
            while len(self._models) > self.size:
                self._models.popitem(last=False)
        return model

    def drop(self, model_id: str) -> None:
        with self._lock:
            self._models.pop(model_id, None)


ModelCacheDep = Annotated[ModelCache, Depends(get_model_cache)]


def found(value: Any, what: str, ident: str) -> Any:
    """``value`` or 404 naming what was not found."""
    if value is None:
        raise NotFound(f"no {what} {ident!r}")
    return value
