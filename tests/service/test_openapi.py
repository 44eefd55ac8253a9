"""The OpenAPI document is complete; a schemathesis run finds no 5xx and no undocumented status."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from core.config import Settings
from schemas.job_types import JOB_TYPES
from service.app import create_app
from tests.stack import Stack


def test_openapi_documents_every_route_and_problem_responses(stack: Stack) -> None:
    spec = httpx.get(f"{stack.url}/openapi.json").json()
    paths = spec["paths"]
    for path in [
        "/v1/jobs",
        "/v1/jobs/{job_id}",
        "/v1/jobs/{job_id}/cancel",
        "/v1/jobs/{job_id}/events",
        "/v1/jobs/{job_id}/artifacts/{name}",
        "/v1/health",
        "/v1/ready",
        "/v1/job-types",
    ]:
        assert path in paths, path
    create = paths["/v1/jobs"]["post"]["responses"]
    assert {"200", "202", "400", "401", "413", "415", "422", "503"} <= set(create)
    assert "application/problem+json" in create["422"]["content"]
    assert httpx.get(f"{stack.url}/docs").status_code == 200


@pytest.mark.slow
def test_schemathesis_finds_no_server_errors_or_undocumented_statuses(
    make_stack: Callable[..., Stack], tmp_path: Path
) -> None:
    # A private stack: the document describes valid job inputs, so the run queues real jobs (trainings,
    # sleeps, crashes) that must not hold up the shared workers of the tests after it.
    stack = make_stack().start()
    command = [
        str(Path(sys.executable).with_name("schemathesis")),
        "run",
        f"{stack.url}/openapi.json",
        "--checks",
        "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance",
        "--phases",
        "examples,coverage,fuzzing",
        "--max-examples",
        "60",
        # One worker: with threads, CPython 3.11's ast.parse (used by hypothesis to describe
        # lambdas) intermittently raises "AST constructor recursion depth mismatch".
        "--workers",
        "1",
        "--request-timeout",
        "30",
        "--suppress-health-check",
        "all",
        "--seed",
        "1",
        "--report",
        "junit",
        "--report-dir",
        str(tmp_path),
    ]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=600, env={**os.environ, "NO_COLOR": "1"}
    )
    tail = result.stdout[-6000:]
    assert result.returncode == 0, tail
    report = next(tmp_path.glob("*.xml")).read_text()
    assert report.count("<testcase") >= 10, report[:500]  # every operation was exercised
    generated = re.search(r"(\d+) generated", result.stdout)
    assert generated and int(generated.group(1)) >= 300, tail  # hundreds of cases, not a handful


def _resolve(document: dict[str, Any], reference: str) -> Any:
    """The target of a local `$ref` (RFC 6901 pointer after '#'); KeyError if there is none."""
    assert reference.startswith("#/"), reference
    node: Any = document
    for part in reference[2:].split("/"):
        part = part.replace("~1", "/").replace("~0", "~")
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def _references(node: Any) -> list[str]:
    if isinstance(node, dict):
        found = [node["$ref"]] if isinstance(node.get("$ref"), str) else []
        return found + [ref for value in node.values() for ref in _references(value)]
    if isinstance(node, list):
        return [ref for value in node for ref in _references(value)]
    return []


def test_every_reference_in_the_document_resolves(stack: Stack) -> None:
    offline = create_app(Settings(debug_jobs=False)).openapi()
    for document in (httpx.get(f"{stack.url}/openapi.json").json(), offline):
        references = _references(document)
        assert "#/components/schemas/ForestCreate" in references
        unresolved = []
        for reference in sorted(set(references)):
            try:
                _resolve(document, reference)
            except (KeyError, IndexError, ValueError):
                unresolved.append(reference)
        assert not unresolved, unresolved


def test_operation_ids_are_resource_verb(stack: Stack) -> None:
    paths = httpx.get(f"{stack.url}/openapi.json").json()["paths"]
    ids = {
        f"{method.upper()} {path}": operation["operationId"]
        for path, item in paths.items()
        for method, operation in item.items()
    }
    assert len(set(ids.values())) == len(ids), ids
    assert all(re.fullmatch(r"[a-z]+(-[a-z]+)*", value) for value in ids.values()), ids
    assert ids["POST /v1/jobs"] == "jobs-create" and ids["GET /v1/jobs/{job_id}"] == "jobs-get"
    assert ids["DELETE /v1/jobs/{job_id}"] == "jobs-delete" and ids["POST /v1/forests"] == "forests-upload"
    assert ids["POST /v1/predictions"] == "predictions-create" and ids["GET /v1/health"] == "health"


def test_job_creation_offers_exactly_the_deployments_job_types(stack: Stack) -> None:
    """One body per job type, its input that type's schema; debug types only where they are on."""
    document = httpx.get(f"{stack.url}/openapi.json").json()  # the test stack has debug jobs on
    offered = {entry["name"] for entry in httpx.get(f"{stack.url}/v1/job-types").json()["data"]}
    mapping = document["components"]["schemas"]["JobCreate"]["discriminator"]["mapping"]
    assert set(mapping) == offered == set(JOB_TYPES)
    matrix = _resolve(document, mapping["matrix.solve"])
    assert matrix["properties"]["type"] == {"type": "string", "const": "matrix.solve"}
    assert matrix["properties"]["input"] == {"$ref": "#/components/schemas/MatrixSolveInput"}
    without_debug = create_app(Settings(debug_jobs=False)).openapi()["components"]["schemas"]["JobCreate"]
    assert set(without_debug["discriminator"]["mapping"]) == {n for n, s in JOB_TYPES.items() if not s.debug}


def test_forest_upload_documents_both_bodies_and_job_links(stack: Stack) -> None:
    paths = httpx.get(f"{stack.url}/openapi.json").json()["paths"]
    body = paths["/v1/forests"]["post"]["requestBody"]["content"]
    assert body["application/json"]["schema"] == {"$ref": "#/components/schemas/ForestCreate"}
    multipart = body["multipart/form-data"]["schema"]
    assert multipart["required"] == ["file"] and multipart["properties"]["file"]["format"] == "binary"
    created = paths["/v1/jobs"]["post"]["responses"]["202"]
    assert created["headers"]["Location"]["required"] is True
    links = {link["operationId"] for link in created["links"].values()}
    assert {"jobs-get", "jobs-cancel", "jobs-events", "jobs-delete"} <= links


def test_405_lists_every_method_of_the_path(stack: Stack) -> None:
    response = httpx.put(f"{stack.url}/v1/jobs/00000000-0000-4000-8000-000000000000")
    assert response.status_code == 405
    assert response.headers["allow"] == "DELETE, GET"
    assert response.headers["content-type"] == "application/problem+json"
    assert httpx.delete(f"{stack.url}/v1/jobs").headers["allow"] == "GET, POST"
