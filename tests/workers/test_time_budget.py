"""A real worker ends long solves at the job's deadline, inside the soft time limit: a budget past
the job type's time is clamped, and the job succeeds with its strategy so far and stop_reason
'time' instead of failing with time_limit_exceeded. The soft limit stays the last resort (the
drill that ignores the deadline is tests/workers/test_faults.py's)."""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest

from clients import Client
from tests.stack import ROOT, Stack, run_python

MAX_JOB_SECONDS = 20
"""the stack caps every job type's hard limit at this, so the soft one is 19 s and the deadline,
half of that for so short a limit (engine/jobs/context.py `loop_deadline`), 9.5 s in"""
RPS = [[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]


SOFT_LIMIT_PROBE = """
from types import SimpleNamespace
from core.config import get_settings
from schemas.job_types import JOB_TYPES, time_limits
from workers.tasks import soft_time_limit

def task(timelimit):
    return SimpleNamespace(request=SimpleNamespace(timelimit=timelimit))

assert soft_time_limit(task([20, 19]), "matrix.solve") == 19  # Celery's (hard, soft), from the message
assert soft_time_limit(task((630, 600)), "matrix.solve") == 600
expected = time_limits(JOB_TYPES["forest.solve"], get_settings().max_job_seconds)[0]
assert soft_time_limit(task(None), "forest.solve") == expected
assert soft_time_limit(task([None, None]), "forest.solve") == expected
assert soft_time_limit(task(None), "no.such.type") is None
"""


def test_the_soft_limit_is_the_messages_else_the_job_types() -> None:
    # in a process of its own: workers.tasks builds the workers' Celery app as it is imported
    env = {**os.environ, "INTERPLAY_REDIS_URL": "redis://127.0.0.1:1/0", "PYTHONPATH": str(ROOT)}
    env.pop("INTERPLAY_MAX_JOB_SECONDS", None)
    result = run_python(["-c", SOFT_LIMIT_PROBE], env)
    assert result.returncode == 0, result.stderr


@pytest.mark.slow
def test_a_solve_past_the_time_limit_succeeds_at_the_deadline(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(env={"INTERPLAY_MAX_JOB_SECONDS": str(MAX_JOB_SECONDS)}).start()
    with Client(stack.url, poll_interval=0.1) as client:
        # ~60 s of fictitious play asked for, and 600 s (matrix.solve's own limit), under a 19 s soft limit
        solve = client.jobs.create(
            "matrix.solve",
            {"payoff": RPS, "algorithm": "fictitious_play", "iterations": 2_000_000, "max_seconds": 600},
        )
        drill = client.jobs.create("debug.sleep", {"seconds": 60, "steps": 120})
        done = client.jobs.wait(solve.id, timeout=60)
        slept = client.jobs.wait(drill.id, timeout=60)
        events = client.jobs.events(solve.id)
    assert done.status == "succeeded" and done.attempt == 1
    output = done.output
    assert output is not None and output["stop_reason"] == "time"
    assert 0 < output["iterations"] < 2_000_000 and output["duality_gap"] < 0.1
    assert 8 < output["wall_time_s"] < 12  # the deadline, well inside the 19 s soft limit
    assert done.started_at is not None and done.completed_at is not None
    assert (done.completed_at - done.started_at).total_seconds() < 15
    assert done.progress.fraction == 1.0
    clamped = [event for event in events if event.type == "log" and "clamped" in event.message]
    assert clamped and clamped[0].level == "warning"
    assert slept.status == "succeeded" and slept.output is not None
    assert slept.output["detail"]["stop_reason"] == "time" and slept.output["detail"]["slept_s"] < 12
