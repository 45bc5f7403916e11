"""The OpenAPI document: FastAPI's, with every error answer as ``application/problem+json``.

``openapi/openapi.json`` is this document, checked in; ``scripts/export_openapi.py``
regenerates it and a test fails when the two differ.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service.problems import PROBLEM_JSON
from service.schemas import DatasetUpload, JobEvent, Problem

DESCRIPTION = """\
Learn transition models with time-delayed causal relations (memory units) from trajectories,
plan with them and run the plans in MuJoCo tasks.

* Errors are RFC 9457 problem details (`application/problem+json`).
* Long work (discovery + fitting, simulation, rollouts) runs as jobs: `202` with `Location: /v1/jobs/{id}`;
  follow them with `GET /v1/jobs/{id}` or the Server-Sent Events of `GET /v1/jobs/{id}/events`.
* With API keys configured, every `/v1` request needs `Authorization: Bearer <key>`, and what a key
  creates is visible to that key only.
"""

CHECKED_IN = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def _add_schema(components: dict[str, Any], model: type[BaseModel]) -> None:
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in schema.pop("$defs", {}).items():
        components.setdefault(name, sub)
    components.setdefault(model.__name__, schema)


def build_openapi(app: FastAPI) -> dict[str, Any]:
    doc = get_openapi(title=app.title, version=app.version, description=DESCRIPTION, routes=app.routes,
                      tags=app.openapi_tags)
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    _add_schema(schemas, Problem)
    _add_schema(schemas, DatasetUpload)
    _add_schema(schemas, JobEvent)
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    problem = {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}
    for path in doc.get("paths", {}).values():
        for operation in path.values():
            for status, response in operation.get("responses", {}).items():
                if status == "422" and "application/json" in response.get("content", {}):
                    response["description"] = "Invalid content"
                    response["content"] = dict(problem)
    return doc


def install_openapi(app: FastAPI) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def dumps(doc: dict[str, Any]) -> str:
    return json.dumps(doc, indent=2, sort_keys=True) + "\n"
