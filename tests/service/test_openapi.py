"""The OpenAPI document is complete; a schemathesis run finds no 5xx and no undocumented status."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import httpx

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


def test_schemathesis_finds_no_server_errors_or_undocumented_statuses(stack: Stack, tmp_path: Path) -> None:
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
