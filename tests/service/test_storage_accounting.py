"""Every byte an owner stores is charged to it, and comes back when it is deleted (docs/tenancy.md).

Against a real Redis, through the scripts the API and the workers run: what a key is charged is
compared with what Redis itself says it spent (`INFO memory`), and every path that ends a job
(delete, sweep, cancel, exhausted retries) must bring the key's count back to zero.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Awaitable, Callable, Iterator

import pytest
import redis
import redis.asyncio as aioredis

from cli.embedded import EmbeddedRedis
from core import jobstore as js
from core import modelstore
from schemas.problems import Problem
from service.store import ForestStore, JobStore, QuotaExceededError, SubmitLimits
from workers.store import WorkerStore

ROOMY = SubmitLimits(
    max_active=10_000, rate_per_s=1e6, burst=10_000, retention_s=3600, max_stored_bytes=10**12
)
MESSAGE = '{"body": "' + "m" * 1500 + '"}'  # about what a Celery message weighs


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmbeddedRedis]:
    embedded = EmbeddedRedis(tmp_path_factory.mktemp("accounting")).start()
    yield embedded
    embedded.stop()


@pytest.fixture
def sync(server: EmbeddedRedis) -> Iterator[redis.Redis]:
    client = redis.Redis.from_url(server.url)
    # SYNC spelled out: a plain FLUSHALL is lazy under Valkey's default (lazyfree-lazy-user-flush), and
    # a previous case's memory freed after `before` is read made a gain negative
    client.execute_command("FLUSHALL", "SYNC")
    yield client
    client.close()


def run(server: EmbeddedRedis, scenario: Callable[[JobStore, ForestStore], Awaitable[object]]) -> object:
    async def main() -> object:
        client = aioredis.Redis.from_url(server.url)
        try:
            return await scenario(JobStore(client), ForestStore(client))
        finally:
            await client.aclose()

    return asyncio.run(main())


def stored(sync: redis.Redis, owner: str = "o") -> int:
    return int(sync.hget(js.usage_key(owner), "stored_bytes") or 0)


@pytest.mark.parametrize("workload", ["big metadata", "small jobs with long event logs"])
def test_submits_are_charged_at_least_what_redis_spends(
    server: EmbeddedRedis, sync: redis.Redis, workload: str
) -> None:
    """The issue's drill in process (200 submits of 64 KiB metadata each, with Idempotency-Keys),
    and a workload the per-entry costs were not set on: 200 jobs of no metadata that each log 50
    progress events and finish with an output."""
    worker = WorkerStore(sync)
    sync.execute_command("MEMORY PURGE")
    before = int(sync.info("memory")["used_memory"])
    metadata = {"note": "x" * 65536} if workload == "big metadata" else None
    ids = [str(uuid.uuid4()) for _ in range(200)]

    async def scenario(store: JobStore, _forests: ForestStore) -> None:
        for job_id in ids:
            claim = (str(uuid.uuid4()), "h" * 64)
            payoff = {"payoff": [[1.0, -1.0], [-1.0, 1.0]]}
            await store.create(
                job_id, "matrix.solve", payoff, metadata, "o", "q", MESSAGE, ROOMY, idempotency=claim
            )

    run(server, scenario)
    if metadata is None:
        for job_id in ids:
            worker.start(job_id, "w1", 1, 3)
            for step in range(50):
                worker.progress(job_id, 1, step / 50, f"step {step}", {"loss": 1.0 / (step + 1)}, event=True)
            worker.finish(job_id, 1, "succeeded", output={"value": 0.0, "row": [0.5, 0.5]})
    sync.execute_command("MEMORY PURGE")
    gained = int(sync.info("memory")["used_memory"]) - before
    charged = stored(sync)
    if metadata is not None:
        assert gained > 200 * 65536  # the metadata is really stored
    assert charged >= gained, (charged, gained)
    assert charged <= 1.5 * gained, (charged, gained)  # and not wildly more


def test_a_jobs_whole_life_is_charged_and_refunded_on_delete(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    worker = WorkerStore(sync, max_artifact_bytes=10**9, max_stored_bytes=10**12)
    job_id = str(uuid.uuid4())

    async def create(store: JobStore, _forests: ForestStore) -> None:
        claim = ("key-1", "h" * 64)
        await store.create(
            job_id, "matrix.solve", {}, {"run": "a"}, "o", "q", MESSAGE, ROOMY, idempotency=claim
        )

    run(server, create)
    at_submit = stored(sync)
    assert at_submit > len(MESSAGE) + js.JOB_OVERHEAD_BYTES
    assert worker.start(job_id, "w1", 1, 3) == ("run", 1)
    for step in range(20):
        worker.progress(job_id, 1, step / 20, "step", {"loss": float(step)}, event=True)
    worker.log(job_id, 1, "a log line " + "l" * 500, "info", None)
    running = stored(sync)
    assert running > at_submit + 20 * 100  # every event
    assert worker.save_artifact(job_id, "plot.png", b"p" * 50_000, "image/png")
    with_artifact = stored(sync)
    assert with_artifact - running >= 50_000
    assert worker.finish(job_id, 1, "succeeded", output={"value": [0.25] * 5000})
    finished = stored(sync)
    assert finished - with_artifact >= len(js.dumps({"value": [0.25] * 5000}))
    assert int(sync.hget(js.job_key(job_id), "charged")) == finished

    async def delete(store: JobStore, _forests: ForestStore) -> str:
        return await store.delete(job_id)

    assert run(server, delete) == "deleted"
    assert stored(sync) == 0
    assert int(sync.hget(js.usage_key("o"), "artifact_bytes")) == 0
    assert not sync.exists(js.idempotency_key("o", "key-1"))  # the claim goes with its job
    assert sync.keys("ip:job:*") == []


def test_canceled_exhausted_and_swept_jobs_give_everything_back(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    worker = WorkerStore(sync)
    quick = SubmitLimits(max_active=100, rate_per_s=1e6, burst=100, retention_s=1, max_stored_bytes=10**12)
    ids = [str(uuid.uuid4()) for _ in range(3)]

    async def scenario(store: JobStore, _forests: ForestStore) -> int:
        for job_id in ids:
            await store.create(job_id, "matrix.solve", {"payoff": [[2.0]]}, None, "o", "q", MESSAGE, quick)
        assert await store.cancel(ids[0]) == "canceled"  # queued: ends at once
        worker.start(ids[1], "w1", 1, 3)
        assert await store.cancel(ids[1]) == "canceling"
        worker.finish(ids[1], 1, "canceled", error=Problem.make(499, "canceled", "Canceled", "canceled"))
        for _ in range(2):  # its worker died twice: the third delivery fails it
            worker.start(ids[2], "w1", 1, 2)
        assert worker.start(ids[2], "w1", 1, 2)[0] == "exhausted"
        assert stored(sync) > 0
        await asyncio.sleep(2.1)
        return await store.sweep()

    assert run(server, scenario) == 3
    assert stored(sync) == 0


def test_a_key_at_its_quota_is_refused_while_another_keys_submits_succeed(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    small = SubmitLimits(
        max_active=100, rate_per_s=0.001, burst=5, retention_s=3600, max_stored_bytes=230_000
    )

    async def scenario(store: JobStore, _forests: ForestStore) -> None:
        metadata = {"note": "x" * 60_000}
        for _ in range(3):
            await store.create(str(uuid.uuid4()), "matrix.solve", {}, metadata, "a", "q", MESSAGE, small)
        with pytest.raises(QuotaExceededError) as refused:
            await store.create(str(uuid.uuid4()), "matrix.solve", {}, metadata, "a", "q", MESSAGE, small)
        assert refused.value.which == "storage"
        await store.create(str(uuid.uuid4()), "matrix.solve", {}, metadata, "b", "q", MESSAGE, small)
        # the refused submit spent its token: one of five left, and then the rate refuses
        await store.create(str(uuid.uuid4()), "matrix.solve", {}, None, "a", "q", MESSAGE, small)
        with pytest.raises(QuotaExceededError) as limited:
            await store.create(str(uuid.uuid4()), "matrix.solve", {}, None, "a", "q", MESSAGE, small)
        assert limited.value.which == "rate"

    run(server, scenario)
    assert 3 * 60_000 < stored(sync, "a") <= 230_000  # the last small job fit under the cap
    assert stored(sync, "b") > 60_000


def test_forests_and_trained_models_are_charged_and_refunded(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    worker = WorkerStore(sync)
    data = b"\x00" * 200_000

    async def forests(store: JobStore, forest_store: ForestStore) -> None:
        await forest_store.create("f1", "o", "grid", 10.0, data, max_forests=10, max_stored_bytes=10**9)
        assert stored(sync) >= len(data)
        with pytest.raises(QuotaExceededError):  # a second one would pass 300 kB
            await forest_store.create("f2", "o", "grid", 10.0, data, max_forests=10, max_stored_bytes=300_000)
        assert await forest_store.delete("f1", "o")
        assert stored(sync) == 0

    run(server, forests)
    info = {"name": "mine", "kind": "fqa", "dataset": "charges", "parameters": 1000}
    worker.register_model("mine", b"c" * 100_000, info, "o")
    first = stored(sync)
    assert first >= 100_000
    worker.register_model("mine", b"c" * 30_000, info, "o")  # a retrained one replaces it
    assert 30_000 <= stored(sync) < first - 60_000

    async def delete(store: JobStore, _forests: ForestStore) -> int:
        keys = [modelstore.models_key("o"), modelstore.checkpoint_key("o", "mine"), js.usage_key("o")]
        return int(await store.redis.eval(modelstore.DELETE_SCRIPT, 3, *keys, "mine"))

    assert run(server, delete) == 1
    assert stored(sync) == 0


def test_purging_an_owner_leaves_nothing_of_it_and_everything_of_the_others(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    worker = WorkerStore(sync)

    async def fill(store: JobStore, forests: ForestStore) -> None:
        for owner in ("gone", "stays"):
            for index in range(3):
                job_id = str(uuid.uuid4())
                claim = (f"claim-{index}", "h" * 64)
                await store.create(
                    job_id, "matrix.solve", {}, None, owner, "q", MESSAGE, ROOMY, idempotency=claim
                )
                if index == 0:
                    worker.start(job_id, "w1", 1, 3)  # one running, the others queued
            await forests.create(f"forest-{owner}", owner, "grid", 1.0, b"d" * 100, max_forests=5)
        info = {"name": "mine", "kind": "fqa", "dataset": "charges", "parameters": 10}
        worker.register_model("mine", b"c" * 1000, info, "gone")

    run(server, fill)
    before = {key for key in sync.keys("*") if b"stays" in key}
    command = [sys.executable, "-m", "cli", "purge-owner", "--owner", "gone", "--yes"]
    done = subprocess.run(
        command, env={**os.environ, "INTERPLAY_REDIS_URL": server.url}, capture_output=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"owner": "gone", "jobs": 3, "forests": 1, "models": 1}
    left = [key for key in sync.keys("*") if b"gone" in key]
    assert left == []
    owners = [sync.hget(key, "owner") for key in sync.keys("ip:job:*") if sync.type(key) == b"hash"]
    assert owners == [b"stays"] * 3
    assert {key for key in sync.keys("*") if b"stays" in key} == before
    assert stored(sync, "stays") > 0 and stored(sync, "gone") == 0


def test_a_job_stored_before_every_byte_was_charged_is_refunded_what_it_was_charged(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    """The layout before: the owner was charged the input at submit and the output at finish, and
    the job kept no `charged`. Such a job, run and deleted by this code, leaves the count at 0."""
    worker = WorkerStore(sync)
    job_id = str(uuid.uuid4())
    input_json = js.dumps({"payoff": [[0.5] * 100] * 100})
    fields = js.new_job_fields(job_id, "matrix.solve", None, "o", js.index_member(job_id), 3600)
    sync.hset(js.job_key(job_id), mapping=fields)
    sync.set(js.input_key(job_id), input_json)
    sync.hset(js.usage_key("o"), "stored_bytes", len(input_json))
    assert worker.start(job_id, "w1", 1, 3) == ("run", 1)
    worker.progress(job_id, 1, 0.5, "half", {}, event=True)
    assert worker.finish(job_id, 1, "succeeded", output={"value": 0.5})

    async def delete(store: JobStore, _forests: ForestStore) -> str:
        return await store.delete(job_id)

    assert run(server, delete) == "deleted"
    assert stored(sync) == 0


def test_deleting_a_job_keeps_a_newer_jobs_claim_of_the_same_idempotency_key(
    server: EmbeddedRedis, sync: redis.Redis
) -> None:
    first, second = str(uuid.uuid4()), str(uuid.uuid4())

    async def scenario(store: JobStore, _forests: ForestStore) -> None:
        await store.create(first, "matrix.solve", {}, None, "o", "q", MESSAGE, ROOMY, idempotency=("k", "h1"))
        await store.cancel(first)
        sync.delete(js.idempotency_key("o", "k"))  # its 24 h passed; the job's retention has not
        await store.create(
            second, "matrix.solve", {}, None, "o", "q", MESSAGE, ROOMY, idempotency=("k", "h2")
        )
        assert await store.delete(first) == "deleted"

    run(server, scenario)
    assert json.loads(sync.get(js.idempotency_key("o", "k")))["job_id"] == second


def test_purge_refuses_what_is_no_owner_id(server: EmbeddedRedis) -> None:
    command = [sys.executable, "-m", "cli", "purge-owner", "--owner", "*", "--yes"]
    env = {**os.environ, "INTERPLAY_REDIS_URL": server.url}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "no owner id" in done.stderr
