"""The API's job store against a real Redis: pagination edges and atomic create + enqueue."""

from __future__ import annotations

import asyncio
from pathlib import Path

import redis.asyncio as aioredis

from cli.embedded import EmbeddedRedis
from service.store import JobStore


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
        await store.create(job_id, "matrix.solve", {"payoff": [[index]]}, None, owner, "q", "message")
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
            "00000000-0000-4000-8000-000000000001", "matrix.solve", {}, None, "o", "q", "m1", ("key", "hash")
        )
        assert earlier is None and await client.llen("q") == 1
        again, earlier = await store.create(
            "00000000-0000-4000-8000-000000000002", "matrix.solve", {}, None, "o", "q", "m2", ("key", "hash")
        )
        assert earlier == {"job_id": job.id, "body_hash": "hash"}
        assert await client.llen("q") == 1  # nothing written the second time
        assert await store.get(again.id, "o") is None
        assert await store.get(job.id, "someone else") is None

    run_with_store(tmp_path, scenario)
