"""The reaper for lost workers (issue 40 item 3): a worker's running jobs go back to their queue
when its heartbeat stops, cancel and DELETE end such a job at once; the scripts on a real Redis,
then a drill with real worker processes killed by SIGKILL."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
import uuid
from pathlib import Path

import httpx
import redis
import redis.asyncio as aioredis

from cli.embedded import EmbeddedRedis, worker_command
from core import jobstore as js
from core.config import Settings
from schemas.job_types import JOB_TYPES
from service.queue import TaskMessages
from service.store import JobStore, SubmitLimits
from tests.stack import Stack
from workers.store import UNACKED_INDEX_KEY, UNACKED_KEY, WorkerStore

LIMITS = SubmitLimits(max_active=100, rate_per_s=1e6, burst=100, retention_s=60, max_stored_bytes=10**12)


def test_a_lost_workers_jobs_are_requeued_canceled_or_failed_and_cancel_and_delete_end_them(
    tmp_path: Path,
) -> None:
    server = EmbeddedRedis(tmp_path).start()
    try:
        sync = redis.Redis.from_url(server.url)
        messages = TaskMessages(Settings(redis_url=server.url), server.url)
        spec = JOB_TYPES["matrix.solve"]
        queue = messages.queue(spec)
        ids = [str(uuid.uuid4()) for _ in range(5)]
        sent = {}

        async def create() -> None:
            store = JobStore(aioredis.Redis.from_url(server.url))
            for job_id in ids:
                sent[job_id] = messages.build(spec, job_id)
                await store.create(
                    job_id, spec.name, {"payoff": [[1.0]]}, None, "o", queue, sent[job_id], LIMITS
                )

        asyncio.run(create())
        sync.delete(queue)  # delivered, as kombu would: each message into its unacked hash
        worker = WorkerStore(sync)
        now = time.time()
        sync.zadd(js.WORKERS_KEY, {"lost": now - 100, "live": now})
        for job_id in ids:
            assert worker.start(job_id, "live" if job_id == ids[4] else "lost", 1, 3) == ("run", 1)
            if job_id != ids[2]:  # ids[2]'s message is gone
                sync.hset(UNACKED_KEY, job_id, json.dumps([json.loads(sent[job_id]), "", queue]))
                sync.zadd(UNACKED_INDEX_KEY, {job_id: now})

        async def cancel_and_delete() -> tuple[str, str, str]:
            store = JobStore(aioredis.Redis.from_url(server.url))
            canceled = await store.cancel(ids[1], worker_lost_s=15)  # lost: at once
            deleted = await store.delete(ids[3], worker_lost_s=15)
            live = await store.cancel(ids[4], worker_lost_s=15)  # a live worker's: at its next check
            return canceled, deleted, live

        assert asyncio.run(cancel_and_delete()) == ("canceled", "deleted", "canceling")
        assert worker.requeue_lost(15, own="live") == {ids[0]: "requeued", ids[2]: "failed"}
        job = {key.decode(): value.decode() for key, value in sync.hgetall(js.job_key(ids[0])).items()}
        assert job["status"] == "queued" and job["attempt"] == "1"
        requeued = [json.loads(message) for message in sync.lrange(queue, 0, -1)]
        assert [m["properties"]["delivery_tag"] for m in requeued] == [ids[0]]
        assert (
            requeued[0]["headers"]["redelivered"] and requeued[0]["body"] == json.loads(sent[ids[0]])["body"]
        )
        assert not sync.hexists(UNACKED_KEY, ids[0]) and sync.hexists(UNACKED_KEY, ids[4])
        assert worker.start(ids[0], "live", 2, 3) == ("run", 2)  # its next attempt
        failed = json.loads(sync.hget(js.job_key(ids[2]), "error"))
        assert sync.hget(js.job_key(ids[2]), "status") == b"failed" and failed["code"] == "worker_lost"
        assert sync.hget(js.job_key(ids[1]), "status") == b"canceled" and not sync.exists(js.job_key(ids[3]))
        assert sync.smembers(js.RUNNING_KEY) == {ids[0].encode(), ids[4].encode()}
        assert sync.zrange(js.WORKERS_KEY, 0, -1) == [b"live"]  # the lost one left the registry
    finally:
        server.stop()


def job(stack: Stack, job_id: str) -> dict:
    return httpx.get(f"{stack.url}/v1/jobs/{job_id}", timeout=10).json()


def wait_for(stack: Stack, job_id: str, statuses: set[str], seconds: float) -> dict:
    deadline = time.monotonic() + seconds
    while (found := job(stack, job_id))["status"] not in statuses:
        assert time.monotonic() < deadline, f"still {found['status']}"
        time.sleep(0.1)
    return found


def submit_sleep(stack: Stack, seconds: float) -> str:
    body = {"type": "debug.sleep", "input": {"seconds": seconds, "steps": int(seconds * 10)}}
    response = httpx.post(f"{stack.url}/v1/jobs", json=body, timeout=10)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def kill_worker_of(stack: Stack, job_id: str) -> None:
    """SIGKILL the whole process group (main process, pool, predictor) of the worker running it."""
    name = stack.redis_client().hget(js.job_key(job_id), "worker").decode()
    main = int(name.rsplit("-", 2)[1])
    process = next(p for p in stack.workers if p.pid == main)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(10)


def test_a_job_whose_worker_is_killed_runs_again_on_another_within_the_reaper_interval(make_stack) -> None:  # type: ignore[no-untyped-def]
    stack: Stack = make_stack(env={"INTERPLAY_WORKER_LOST_S": "5"}, concurrency=1)
    stack.start(commands=[worker_command(1), worker_command(1)])
    job_id = submit_sleep(stack, 6)
    wait_for(stack, job_id, {"running"}, 30)
    kill_worker_of(stack, job_id)
    killed = time.monotonic()
    done = wait_for(stack, job_id, {"succeeded", "failed"}, 40)
    assert done["status"] == "succeeded" and done["attempt"] == 2
    # lost after 5 s, found by the next heartbeat (2 s), then the whole 6 s job again
    assert time.monotonic() - killed < 5 + 2 + 6 + 6


def test_cancel_and_delete_end_a_job_whose_worker_is_gone_at_once(make_stack) -> None:  # type: ignore[no-untyped-def]
    stack: Stack = make_stack(env={"INTERPLAY_WORKER_LOST_S": "4"}, concurrency=1)
    stack.start(commands=[worker_command(1)])
    job_id = submit_sleep(stack, 60)
    wait_for(stack, job_id, {"running"}, 30)
    kill_worker_of(stack, job_id)
    time.sleep(4 + 2.5)  # its last heartbeat is now older than the lost interval; no reaper is left
    asked = time.monotonic()
    httpx.post(f"{stack.url}/v1/jobs/{job_id}/cancel", timeout=10)
    assert wait_for(stack, job_id, {"canceled"}, 2)["status"] == "canceled"
    assert time.monotonic() - asked < 2
    assert httpx.delete(f"{stack.url}/v1/jobs/{job_id}", timeout=10).status_code == 204
