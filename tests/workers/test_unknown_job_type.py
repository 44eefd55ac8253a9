"""A worker without a handler for a job's type (an older or trimmed deployment) fails the job clearly."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import pytest

from clients import Client
from tests.stack import Stack

# A real worker whose handler table lacks debug.sleep: the task is still registered (JOB_TYPES
# has the type), as when the API runs a newer version than the workers.
TRIMMED_WORKER = (
    "import engine.registry; del engine.registry.HANDLERS['debug.sleep']; "
    "from cli.main import main; raise SystemExit(main(['worker', '--concurrency', '1', '--no-predictor']))"
)


@pytest.mark.slow
def test_a_job_whose_type_has_no_handler_ends_failed_not_running(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack()
    stack.redis.start()
    stack.start_api()
    stack.workers.append(stack._spawn([sys.executable, "-c", TRIMMED_WORKER], "trimmed-worker"))
    stack.wait_ready()
    with Client(stack.url, poll_interval=0.05) as client:
        job = client.jobs.create("debug.sleep", {"seconds": 0.1, "steps": 1})
        deadline = time.monotonic() + 60
        while not (job := client.jobs.get(job.id)).finished and time.monotonic() < deadline:
            time.sleep(0.1)
        assert job.status == "failed"
        assert job.error is not None and job.error.code == "unknown_job_type"
        assert "no handler for job type 'debug.sleep'" in (job.error.detail or "")
        # the worker lives on and still runs the types it has
        output = client.solve("matrix.solve", {"payoff": [[1, -1], [-1, 1]], "algorithm": "lp"})
        assert abs(output["value"]) < 1e-9
