"""Fault drills with real processes: killed workers, a restarted Redis and API, poison jobs, cancels."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable

import httpx
import pytest

from clients import Client, JobCanceled, JobFailed
from core import jobstore
from tests.service.test_bad_input import assert_no_internals
from tests.stack import Stack, worker_children

pytestmark = pytest.mark.slow


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


SHORT_LIMIT = {"INTERPLAY_MAX_JOB_SECONDS": "8"}
"""for the drills that wait on a lost message's redelivery: the broker's visibility timeout derives
from the job cap (8 × 1.25 + 10 = 20 s instead of make_stack's 30 s), and their jobs take at most 4 s"""


def job_field(stack: Stack, job_id: str, field: str) -> str | None:
    value = stack.redis_client().hget(jobstore.job_key(job_id), field)
    return value.decode() if value else None


def test_killing_the_pool_process_mid_job_reruns_it_as_attempt_2(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack().start()
    with Client(stack.url, poll_interval=0.05) as client:
        job = client.jobs.create("debug.sleep", {"seconds": 3, "steps": 30})
        wait_for(lambda: client.jobs.get(job.id).progress.fraction > 0.1, 20, "the job to make progress")
        victim = int(job_field(stack, job.id, "worker_pid"))
        os.kill(victim, signal.SIGKILL)
        finished = client.jobs.wait(job.id, timeout=60)
        assert finished.status == "succeeded"
        assert finished.attempt == 2
        assert int(job_field(stack, job.id, "worker_pid")) != victim
        assert job_field(stack, job.id, "completions") == "1"


def test_killing_the_whole_worker_hands_the_job_to_a_new_worker(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(SHORT_LIMIT).start()
    with Client(stack.url, poll_interval=0.1) as client:
        job = client.jobs.create("debug.sleep", {"seconds": 4, "steps": 40})
        wait_for(lambda: client.jobs.get(job.id).status == "running", 20, "the job to start")
        worker = stack.workers[0]
        for pid in [*worker_children(worker), worker.pid]:
            os.kill(pid, signal.SIGKILL)
        worker.wait()
        stack.start_worker()  # a new worker; the unacked message returns after the visibility timeout
        finished = client.jobs.wait(job.id, timeout=90)
        assert finished.status == "succeeded"
        assert finished.attempt == 2


def test_a_job_that_always_kills_its_worker_fails_after_3_attempts(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack().start()
    with Client(stack.url, poll_interval=0.05) as client:
        job = client.jobs.create("debug.crash", {})
        with pytest.raises(JobFailed) as failure:
            client.jobs.wait(job.id, timeout=90)
        failed = failure.value.job
        assert failed.attempt == 3
        assert failed.error.code == "worker_lost"
        # the worker survived the poison job and still runs others
        assert client.solve("matrix.solve", {"payoff": [[2.0]]}, timeout=60)["value"] == 2.0


def test_cancelling_a_running_job_stops_it_within_seconds(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(concurrency=1).start()
    with Client(stack.url, poll_interval=0.05) as client:
        job = client.jobs.create("debug.sleep", {"seconds": 60, "steps": 600})
        wait_for(lambda: client.jobs.get(job.id).status == "running", 20, "the job to start")
        requested = time.monotonic()
        assert client.jobs.cancel(job.id).status in ("canceling", "canceled")
        with pytest.raises(JobCanceled):
            client.jobs.wait(job.id, timeout=10)
        assert time.monotonic() - requested < 3
        # the single worker process is free again
        assert client.solve("matrix.solve", {"payoff": [[1.0]]}, timeout=30)["value"] == 1.0


def test_redis_restart_with_jobs_queued_completes_every_job_once(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(SHORT_LIMIT, concurrency=1).start()
    with Client(stack.url, poll_interval=0.1) as client:
        ids = [client.jobs.create("debug.sleep", {"seconds": 0.3, "steps": 3}).id for _ in range(12)]
        stack.redis.stop()
        started = time.monotonic()
        down = httpx.post(
            f"{stack.url}/v1/jobs", json={"type": "matrix.solve", "input": {"payoff": [[1]]}}, timeout=30
        )
        assert down.status_code == 503 and "Retry-After" in down.headers
        assert_no_internals(down.text)  # the store's host and port stay in the API's log
        assert time.monotonic() - started < 6  # fails fast, does not hang
        time.sleep(2)
        stack.redis.start()
        for job_id in ids:
            assert client.jobs.wait(job_id, timeout=120).status == "succeeded"
        assert all(job_field(stack, job_id, "completions") == "1" for job_id in ids)


def test_restarting_the_api_loses_nothing(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack().start()
    with Client(stack.url, poll_interval=0.05) as client:
        ids = [client.jobs.create("debug.sleep", {"seconds": 1, "steps": 5}).id for _ in range(4)]
        stack.stop_api()
        stack.start_api()
        assert [client.jobs.get(job_id).id for job_id in ids] == ids
        for job_id in ids:
            assert client.jobs.wait(job_id, timeout=60).status == "succeeded"


def test_soft_time_limit_fails_the_job_cleanly(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(env={"INTERPLAY_MAX_JOB_SECONDS": "3"}).start()
    with Client(stack.url, poll_interval=0.05) as client:
        # past the deadline the sleep would end with its result so far, as every loop: the drill sleeps on
        job = client.jobs.create("debug.sleep", {"seconds": 30, "steps": 30, "ignore_deadline": True})
        with pytest.raises(JobFailed) as failure:
            client.jobs.wait(job.id, timeout=30)
        assert failure.value.job.error.code == "time_limit_exceeded"
        assert failure.value.job.attempt == 1


def test_client_create_rides_out_a_redis_restart(make_stack: Callable[..., Stack]) -> None:
    """The client retries a create on 503 with one Idempotency-Key; the job runs exactly once."""
    stack = make_stack().start()
    stack.redis.stop()
    threading.Timer(1.5, stack.redis.start).start()
    with Client(stack.url, poll_interval=0.05, max_retries=8) as client:
        job = client.jobs.create("matrix.solve", {"payoff": [[3.0]]})
        assert client.jobs.wait(job.id, timeout=60).output["value"] == 3.0
        assert len([j for j in client.jobs.list(limit=100).data if j.type == "matrix.solve"]) == 1


def test_one_job_can_be_followed_through_the_logs(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(env={"INTERPLAY_LOG_LEVEL": "INFO"}).start()
    with Client(stack.url, poll_interval=0.05) as client:
        job_id = client.jobs.create("matrix.solve", {"payoff": [[1.0]]}).id
        client.jobs.wait(job_id, timeout=60)
    time.sleep(0.5)
    lines = [
        json.loads(line)
        for path in stack.log_dir.glob("*.log")
        for line in path.read_text().splitlines()
        if line.startswith("{")
    ]
    ours = [line for line in lines if line.get("job_id") == job_id]
    components = {line["component"] for line in ours}
    assert components >= {"api", "worker"}
    assert {"job created", "job started", "job succeeded"} <= {line["message"] for line in ours}


def test_a_redis_outage_during_a_running_job_does_not_lose_it(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack(SHORT_LIMIT, concurrency=1).start()
    with Client(stack.url, poll_interval=0.1, max_retries=8) as client:
        job = client.jobs.create("debug.sleep", {"seconds": 4, "steps": 40})
        wait_for(lambda: client.jobs.get(job.id).progress.fraction > 0.1, 20, "the job to make progress")
        stack.redis.stop()
        time.sleep(3)
        stack.redis.start()
        finished = client.jobs.wait(job.id, timeout=120)
        assert finished.status == "succeeded"
        assert job_field(stack, job.id, "completions") == "1"
