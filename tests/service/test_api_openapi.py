"""The checked-in OpenAPI document is the app's, and it documents what the API promises."""

from __future__ import annotations

import json

import pytest

from service.app import create_app
from service.openapi import CHECKED_IN, dumps
from service.settings import Settings


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    return create_app(Settings(data_dir=tmp_path_factory.mktemp("spec"))).openapi()


def test_checked_in_document_matches_the_app(spec):
    assert CHECKED_IN.exists(), "run python scripts/export_openapi.py"
    assert CHECKED_IN.read_text() == dumps(spec), "openapi/openapi.json is stale: run python scripts/export_openapi.py"


def test_every_operation_is_documented(spec):
    operations = [(path, method, op) for path, item in spec["paths"].items() for method, op in item.items()]
    ids = [op["operationId"] for _, _, op in operations]
    assert len(ids) == len(set(ids))
    assert "create_dataset" in ids and "create_job" in ids and "predict" in ids
    for path, method, op in operations:
        responses = op["responses"]
        success = [code for code in responses if code.startswith("2")]
        assert success, (path, method)
        for code, response in responses.items():
            if (code.startswith("4") or code.startswith("5")) and path != "/readyz":  # readyz: its own body
                assert list(response["content"]) == ["application/problem+json"], (path, method, code)
        if path.startswith("/v1"):
            assert "401" in responses and op["security"] == [{"HTTPBearer": []}], (path, method)
        if op.get("requestBody"):
            assert {"400", "413", "415", "422"} <= set(responses), (path, method)
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    assert spec["components"]["schemas"]["Problem"]["examples"]
    assert set(spec["paths"]["/v1/datasets"]["post"]["requestBody"]["content"]) == {
        "application/json", "multipart/form-data"}


def test_job_options_come_from_the_model_dataclasses(spec):
    from model.dbn import FitConfig
    from model.discovery import DiscoveryConfig

    schemas = spec["components"]["schemas"]
    discovery = schemas["DiscoveryOptions"]["properties"]
    assert discovery["epsilon"]["default"] == DiscoveryConfig().epsilon
    assert discovery["epsilon"]["description"]
    assert "seed" not in discovery  # one seed for the whole job, in config.seed
    assert schemas["FitOptions"]["properties"]["max_epochs"]["default"] == FitConfig().max_epochs
    assert json.dumps(schemas["DiscoveryOptions"]).count("additionalProperties") >= 1
