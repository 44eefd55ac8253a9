"""Schemathesis with every check, stateful phase included, against a real stack: the OpenAPI document
is the exact contract. Schema-valid requests are accepted (but for the rules listed, with reasons, in
schemathesis_hooks.py), schema-invalid ones refused, every response documented and conforming, and
the document's links (create a job, then read, cancel, follow or delete it) hold."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.stack import ROOT, Stack

pytestmark = pytest.mark.slow  # the fuzzer: `make test`, not `make check`

SEED = 20261215
MAX_EXAMPLES = 25
"""per operation and phase: ~1,000 requests, about a minute on two cores (150 ran clean in 2 minutes)"""


def test_schemathesis_finds_nothing_with_every_check_and_the_stateful_links(
    make_stack: Callable[..., Stack], tmp_path: Path
) -> None:
    # Its own stack: the run queues real jobs (capped at 16 s each) that must not hold up the shared
    # workers; without debug job types, so the document of a deployment that offers none is tested.
    stack = make_stack({"INTERPLAY_DEBUG_JOBS": "0", "INTERPLAY_PREDICTOR": "1"}).start()
    command = [
        str(Path(sys.executable).with_name("schemathesis")),
        "--config-file",
        str(ROOT / "schemathesis.toml"),
        "run",
        f"{stack.url}/openapi.json",
        "--checks",
        "all",
        "--phases",
        "examples,coverage,fuzzing,stateful",
        "--max-examples",
        str(MAX_EXAMPLES),
        "--seed",
        str(SEED),
        "--generation-database",
        "none",  # no examples replayed from earlier runs: the seed alone decides the run
        "--workers",
        "1",  # see test_openapi.py: hypothesis' lambda descriptions are not thread-safe on 3.11
        "--request-timeout",
        "70",  # a generated `Prefer: wait=N` may hold a request for up to 60 s
        "--suppress-health-check",
        "all",
        "--report",
        "junit",
        "--report-dir",
        str(tmp_path),
    ]
    # From the repository root: schemathesis.toml names its hooks file relative to it.
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=600, cwd=ROOT, env={**os.environ, "NO_COLOR": "1"}
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-8000:]
    for phase in ("Examples", "Coverage", "Fuzzing", "Stateful"):
        assert re.search(rf"✅ {phase}\b", output), output[-4000:]  # each phase ran, and passed
    assert "Unresolvable references" not in output, output[-4000:]
    links = re.search(r"API Links:\s+(\d+) covered", output)
    assert links and int(links.group(1)) >= 5, output[-4000:]  # the stateful phase followed the links
    generated = re.search(r"(\d+) generated", output)
    assert generated and int(generated.group(1)) >= 500, output[-4000:]
