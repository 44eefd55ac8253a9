"""The API's job store against a real Redis: pagination edges and atomic create + enqueue."""

from __future__ import annotations

import asyncio
from pathlib import Path

import redis.asyncio as aioredis

from cli.embedded import EmbeddedRedis
from core import jobstore as js
from service.store import JobStore, QuotaExceededError, SubmitLimits

ROOMY = SubmitLimits(max_active=1000, rate_per_s=1000.0, burst=1000, retention_s=3600)


def _id(index: int) -> str:
    return f"00000000-0000-4000-8000-{index:012d}"


def run_with_store(tmp_path: Path, scenario) -> object:
    server = EmbeddedRedis(tmp_path).start()

    async def main() -> object:
        client = aioredis.Redis.from_url(server.url)
        try:
            return await scenario(JobStore(client), client)
        finally:
            await client.aclose()

    try:
        return asyncio.run(main())
    finally:
        server.stop()


async def _create(store: JobStore, count: int, owner: str = "o") -> list[str]:
    ids = []
    for index in range(count):
        job_id = f"00000000-0000-4000-8000-{index:012d}"
        await store.create(job_id, "matrix.solve", {"payoff": [[index]]}, None, owner, "q", "message", ROOMY)
        ids.append(job_id)
    return ids


def test_pages_walk_newest_first_and_end_without_an_empty_page(tmp_path: Path) -> None:
    async def scenario(store: JobStore, _client: object) -> None:
        ids = await _create(store, 5)
        first, cursor = await store.list("o", None, None, 2, None)
        second, cursor2 = await store.list("o", None, None, 2, cursor)
        third, cursor3 = await store.list("o", None, None, 2, cursor2)
        assert [j.id for j in first + second + third] == list(reversed(ids))
        assert cursor and cursor2 and cursor3 is None
        exact, none = await store.list("o", None, None, 5, None)
        assert len(exact) == 5 and none is None  # a full last page has no cursor to an empty one

    run_with_store(tmp_path, scenario)


def test_create_enqueues_exactly_one_message_and_honours_idempotency(tmp_path: Path) -> None:
    async def scenario(store: JobStore, client: aioredis.Redis) -> None:
        job, earlier = await store.create(
            _id(1), "matrix.solve", {}, None, "o", "q", "m1", ROOMY, ("key", "hash")
        )
        assert earlier is None and await client.llen("q") == 1
        again, earlier = await store.create(
            _id(2), "matrix.solve", {}, None, "o", "q", "m2", ROOMY, ("key", "hash")
        )
        assert earlier == {"job_id": job["id"], "body_hash": "hash"}
        assert await client.llen("q") == 1  # nothing written the second time
        assert await store.get(again["id"], "o") is None
        assert await store.get(job["id"], "someone else") is None

    run_with_store(tmp_path, scenario)


def test_the_submit_rate_is_a_token_bucket_per_owner(tmp_path: Path) -> None:
    limits = SubmitLimits(max_active=1000, rate_per_s=2.0, burst=3, retention_s=3600)

    async def scenario(store: JobStore, client: aioredis.Redis) -> None:
        for index in range(3):  # the burst
            await store.create(_id(index), "matrix.solve", {}, None, "o", "q", "m", limits)
        try:
            await store.create(_id(9), "matrix.solve", {}, None, "o", "q", "m", limits)
            raise AssertionError("a fourth submit inside the burst's second was accepted")
        except QuotaExceededError as error:
            assert error.which == "rate" and 0 < (error.retry_after_s or 0) <= 0.5 + 1e-6
        assert await client.llen("q") == 3 and not await client.exists(js.job_key(_id(9)))
        await store.create(_id(10), "matrix.solve", {}, None, "other", "q", "m", limits)  # its own bucket
        await asyncio.sleep(0.55)  # one token back at 2 per second
        await store.create(_id(11), "matrix.solve", {}, None, "o", "q", "m", limits)

    run_with_store(tmp_path, scenario)


def test_active_jobs_are_capped_and_a_finished_one_frees_its_slot(tmp_path: Path) -> None:
    limits = SubmitLimits(max_active=2, rate_per_s=1000.0, burst=1000, retention_s=3600)

    async def scenario(store: JobStore, client: aioredis.Redis) -> None:
        for index in range(2):
            await store.create(_id(index), "matrix.solve", {}, None, "o", "q", "m", limits)
        try:
            await store.create(_id(2), "matrix.solve", {}, None, "o", "q", "m", limits)
            raise AssertionError("a third active job was accepted")
        except QuotaExceededError as error:
            assert error.which == "active"
        assert await store.cancel(_id(0)) == "canceled"  # queued: canceled at once, slot freed
        await store.create(_id(3), "matrix.solve", {}, None, "o", "q", "m", limits)
        assert await client.scard(js.active_key("o")) == 2

    run_with_store(tmp_path, scenario)


def test_finished_jobs_are_swept_after_their_retention_with_everything_they_hold(tmp_path: Path) -> None:
    limits = SubmitLimits(max_active=10, rate_per_s=1000.0, burst=1000, retention_s=1)

    async def scenario(store: JobStore, client: aioredis.Redis) -> None:
        await store.create(_id(1), "matrix.solve", {"payoff": [[1]]}, None, "o", "q", "m", limits)
        await store.create(_id(2), "matrix.solve", {}, None, "o", "q", "m", limits)
        await client.hset(js.artifacts_key(_id(1)), "plot.png", b"x" * 100)
        await client.hset(js.usage_key("o"), "artifact_bytes", 100)
        await store.cancel(_id(1))
        assert await store.sweep() == 0  # not yet due
        await asyncio.sleep(2.1)
        assert await store.sweep() == 1
        for key in (js.job_key, js.input_key, js.events_key, js.artifacts_key):
            assert not await client.exists(key(_id(1))), key
        assert int(await client.hget(js.usage_key("o"), "artifact_bytes")) == 0
        listed, _ = await store.list("o", None, None, 10, None)
        assert [job.id for job in listed] == [_id(2)]  # the queued one stays
        assert await client.zcard(js.index_key("o")) == 1

    run_with_store(tmp_path, scenario)


def test_the_status_hash_holds_neither_input_nor_output(tmp_path: Path) -> None:
    async def scenario(store: JobStore, client: aioredis.Redis) -> None:
        big = {"payoff": [[float(i) for i in range(1000)]]}
        await store.create(_id(1), "matrix.solve", big, None, "o", "q", "m", ROOMY)
        status_hash = await client.hgetall(js.job_key(_id(1)))
        assert b"input" not in status_hash and sum(len(v) for v in status_hash.values()) < 1000
        job = await store.get(_id(1), "o")
        assert job is not None and job.input == big
        assert await store.status(_id(1), "o") == "queued" and await store.status(_id(1), "x") is None
        listed, _ = await store.list("o", None, None, 10, None)
        assert "input" not in listed[0].model_dump()

    run_with_store(tmp_path, scenario)
