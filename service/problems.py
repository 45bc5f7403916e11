"""RFC 9457 problem details: exception handlers, the upload-size middleware, and OpenAPI helpers.

Every error answer is ``application/problem+json`` with ``type``, ``title``, ``status``,
``detail`` and, for validation failures, ``errors`` naming the offending fields (and
episode, for datasets). Nothing here ever puts a stack trace in a response.
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from model.errors import ConfigError, DatasetError, GraphError, ModelError
from service.errors import PROBLEM_BASE, ApiError, PayloadTooLarge, StorageError

log = logging.getLogger("latchgraph.api")
PROBLEM_JSON = "application/problem+json"

_STATUS_TITLES = {400: "Bad request", 401: "Unauthorized", 404: "Not found", 405: "Method not allowed",
                  406: "Not acceptable", 409: "Conflict", 413: "Request body too large",
                  415: "Unsupported content type", 422: "Invalid content", 500: "Internal error",
                  503: "Service unavailable"}
_STATUS_SLUGS = {400: "bad-request", 401: "unauthorized", 404: "not-found", 405: "method-not-allowed",
                 409: "conflict", 413: "payload-too-large", 415: "unsupported-media-type", 422: "validation",
                 500: "internal", 503: "unavailable"}


def problem_response(status: int, detail: str, *, title: str | None = None, slug: str | None = None,
                     errors: list[dict[str, Any]] | None = None, instance: str | None = None,
                     headers: dict[str, str] | None = None) -> JSONResponse:
    body: dict[str, Any] = {
        "type": PROBLEM_BASE + (slug or _STATUS_SLUGS.get(status, "error")),
        "title": title or _STATUS_TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
    }
    if instance is not None:
        body["instance"] = instance
    if errors is not None:
        body["errors"] = errors
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _loc_to_path(loc: tuple[Any, ...] | list[Any]) -> str:
    parts = list(loc)
    if parts and parts[0] == "body":  # body fields by their JSON path; query.x, path.x, header.x kept
        parts = parts[1:]
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "body"


def install_problem_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def api_error(request: Request, exc: ApiError) -> JSONResponse:
        return problem_response(exc.status, exc.detail, title=exc.title, slug=exc.slug, errors=exc.errors,
                                instance=request.url.path, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        if any(e.get("type") == "json_invalid" for e in errors):
            detail = next(e.get("ctx", {}).get("error", "") for e in errors if e.get("type") == "json_invalid")
            return problem_response(400, f"the body is not valid JSON ({detail})", instance=request.url.path)
        fields = [{"field": _loc_to_path(e.get("loc", ())), "episode": None, "reason": str(e.get("msg", ""))}
                  for e in errors]
        summary = "; ".join(f"{f['field']}: {f['reason']}" for f in fields[:5])
        return problem_response(422, summary, errors=fields, instance=request.url.path)

    @app.exception_handler(DatasetError)
    async def dataset_error(request: Request, exc: DatasetError) -> JSONResponse:
        return problem_response(422, str(exc), instance=request.url.path, slug="invalid-dataset",
                                title="Invalid dataset",
                                errors=[{"field": exc.field, "episode": exc.episode, "reason": exc.reason}])

    @app.exception_handler(ConfigError)
    async def config_error(request: Request, exc: ConfigError) -> JSONResponse:
        return problem_response(422, str(exc), instance=request.url.path, slug="invalid-config",
                                title="Invalid configuration",
                                errors=[{"field": exc.field, "episode": None, "reason": exc.reason}])

    @app.exception_handler(GraphError)
    @app.exception_handler(ModelError)
    async def model_error(request: Request, exc: Exception) -> JSONResponse:
        return problem_response(422, str(exc), instance=request.url.path)

    @app.exception_handler(StorageError)
    async def storage_error(request: Request, exc: StorageError) -> JSONResponse:
        log.error("storage error on %s: %s", request.url.path, exc)
        return problem_response(500, "a stored file failed its integrity check; see the server log",
                                title="Stored file unusable", slug="storage", instance=request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        headers = dict(exc.headers) if exc.headers else {}
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.url.path}"
        if exc.status_code == 405:
            allowed = _allowed_methods(request)
            headers["Allow"] = ", ".join(allowed)
            detail = f"{request.method} is not supported here; use {' or '.join(allowed)}"
        return problem_response(exc.status_code, detail, instance=request.url.path, headers=headers or None)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(500, "the server hit an unexpected error; it has been logged",
                                instance=request.url.path)


def _allowed_methods(request: Request) -> list[str]:
    """Every method the OpenAPI document lists for this path (Starlette's Allow names only one route's)."""
    methods: set[str] = set()
    for template, operations in request.app.openapi().get("paths", {}).items():
        pattern = "^" + re.sub(r"\\{[^/]+?\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, request.url.path):
            methods |= {m.upper() for m in operations}
    return sorted(methods)


class BodyLimitMiddleware:
    """Refuse request bodies over ``max_bytes`` with 413, counting bytes as they stream in.

    A declared ``Content-Length`` over the limit is refused before reading anything. Otherwise
    the received chunks are counted; past the limit the application sees a disconnect, its
    own answer is dropped, and the client gets the 413 problem instead.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", []))
        declared = headers.get(b"content-length")
        if declared is not None:
            try:
                too_big = int(declared) > self.max_bytes
            except ValueError:
                too_big = False
            if too_big:
                await self._refuse(scope, receive, send)
                return
        received = 0
        overflow = False
        started = False

        async def limited_receive() -> Message:
            nonlocal received, overflow
            if overflow:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    overflow = True
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if overflow and not started:
                return  # the application's answer to a truncated body is replaced by the 413
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if not overflow:
                raise
        if overflow and not started:
            await self._refuse(scope, receive, send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send) -> None:
        exc = PayloadTooLarge(f"the request body exceeds the limit of {self.max_bytes} bytes")
        response = problem_response(exc.status, exc.detail, title=exc.title, slug=exc.slug,
                                    instance=scope.get("path"), headers={"Connection": "close"})
        await response(scope, receive, send)


# -- OpenAPI -----------------------------------------------------------------------------------
_PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}


def problems(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries documenting problem answers for ``codes``."""
    return {code: {"description": _STATUS_TITLES.get(code, "Error"),
                   "content": {PROBLEM_JSON: {"schema": _PROBLEM_REF}}} for code in codes}
