"""Exceptions raised by :mod:`service`.

One root, so callers (the CLI, the client's users) can catch the package as a whole::

    ServiceError
    ├── SettingsError           settings that cannot be used (bad values, a public host without API keys)
    ├── StorageError            a stored file is missing or does not match its recorded sha256
    ├── JobCancelled            raised inside a job when a cancel request is seen (never leaves the worker)
    ├── ApiError                a request the API refuses; carries the HTTP status and becomes problem details
    │   ├── BadRequest          400 unreadable body (not JSON, broken multipart, not an .npz)
    │   ├── Unauthorized        401 missing or unknown API key
    │   ├── NotFound            404 unknown id (or one that belongs to another key)
    │   ├── Conflict            409 the resource is in use or in a state that forbids the request
    │   ├── PayloadTooLarge     413 body larger than ``Settings.max_upload_bytes``
    │   ├── UnsupportedMediaType 415 wrong Content-Type
    │   └── InvalidContent      422 readable but invalid content; ``errors`` names the offending fields
    └── ClientError             raised by :class:`service.client.LatchgraphClient` for a non-2xx answer

Only the API layer (``service.routes``, ``service.deps``, ``service.app``) raises
:class:`ApiError`; storage and jobs return values or ``None`` and the routes decide
the status. ``service.problems`` turns every :class:`ApiError` (and model errors that
reach the API) into RFC 9457 ``application/problem+json``.
"""

from __future__ import annotations

from typing import Any

PROBLEM_BASE = "urn:latchgraph:problem:"


class ServiceError(Exception):
    """Root of every error raised by latchgraph's service package."""


class SettingsError(ServiceError, ValueError):
    """The service settings cannot be used as given."""


class StorageError(ServiceError):
    """A stored file is missing, unreadable or fails its sha256 check."""


class JobCancelled(ServiceError):
    """Raised by a job's progress callback when its job was asked to cancel."""


class ApiError(ServiceError):
    """A refused request. ``status``/``slug``/``title`` build the problem document."""

    status: int = 500
    slug: str = "internal"
    title: str = "Internal error"

    def __init__(self, detail: str, *, errors: list[dict[str, Any]] | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.errors = errors
        self.headers = headers or {}

    @property
    def type(self) -> str:
        return PROBLEM_BASE + self.slug


class BadRequest(ApiError):
    status, slug, title = 400, "bad-request", "Unreadable request body"


class Unauthorized(ApiError):
    status, slug, title = 401, "unauthorized", "Missing or invalid API key"

    def __init__(self, detail: str) -> None:
        super().__init__(detail, headers={"WWW-Authenticate": 'Bearer realm="latchgraph"'})


class NotFound(ApiError):
    status, slug, title = 404, "not-found", "No such resource"


class Conflict(ApiError):
    status, slug, title = 409, "conflict", "Conflict with the resource's state"


class PayloadTooLarge(ApiError):
    status, slug, title = 413, "payload-too-large", "Request body too large"


class UnsupportedMediaType(ApiError):
    status, slug, title = 415, "unsupported-media-type", "Unsupported content type"


class InvalidContent(ApiError):
    status, slug, title = 422, "validation", "Invalid content"


class ClientError(ServiceError):
    """A non-2xx answer seen by the HTTP client; ``problem`` is the decoded problem document."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        title = problem.get("title", "error")
        detail = problem.get("detail", "")
        super().__init__(f"HTTP {status} {title}: {detail}")
        self.status = status
        self.problem = problem
