"""Quota drill: one key floods the service with submits while another key goes on working.

Starts a Redis of its own (a memory cap, a password) and `interplay serve` against it, with two
API keys and the default per-key limits. First the calm key's latency alone: `--probes` small
`matrix.solve` jobs, one at a time, each submit to finished. Then the flood key sends `--flood`
submits from `--clients` concurrent connections as fast as they go, while the calm key repeats
its probes. Reports the flood's 202s and 429s (with the Retry-After range), the store's peak
memory beside its cap, and the calm key's latency p50 / p95 alone and under the flood.
Usage: python bench/quota_drill.py [--flood 10000] [--clients 50] [--probes 30]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import httpx
import redis

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from cli.embedded import EmbeddedRedis, free_port  # noqa: E402
from core.config import Settings  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from load import start_service  # noqa: E402

LIMITS = {
    "INTERPLAY_SUBMIT_BURST": "submit_burst",
    "INTERPLAY_SUBMIT_RATE": "submit_rate",
    "INTERPLAY_MAX_ACTIVE_JOBS": "max_active_jobs",
}

FLOOD_KEY, CALM_KEY = "flood-key", "calm-key"
PROBE_PARTS = ("submit", "finished", "queued")
JOB = {"type": "matrix.solve", "input": {"payoff": [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]}}


async def probe(http: httpx.AsyncClient, count: int) -> tuple[list[float], list[float], list[float]]:
    """The calm key's jobs, one at a time: seconds from submit to its 202, from submit to finished,
    and from created to started (how long it waited in the queue, on the service's clock)."""
    submits, finished, queued = [], [], []
    for _ in range(count):
        started = time.perf_counter()
        response = await http.post("/v1/jobs", json=JOB, headers={"X-API-Key": CALM_KEY})
        submits.append(time.perf_counter() - started)
        if response.status_code != 202:
            raise RuntimeError(f"a calm submit failed: {response.status_code} {response.text[:200]}")
        job_id = response.json()["id"]
        while True:
            job = (await http.get(f"/v1/jobs/{job_id}", headers={"X-API-Key": CALM_KEY})).json()
            if job["status"] == "succeeded":
                break
            if time.perf_counter() - started > 30:
                raise RuntimeError("a calm job did not finish in 30 s")
            await asyncio.sleep(0.005)
        finished.append(time.perf_counter() - started)
        created, begun = (datetime.fromisoformat(job[name]) for name in ("created_at", "started_at"))
        queued.append((begun - created).total_seconds())
        await asyncio.sleep(0.05)
    return submits, finished, queued


async def flood(http: httpx.AsyncClient, total: int, clients: int) -> dict[str, object]:
    statuses: dict[int, int] = {}
    retry_after: list[int] = []
    remaining = total

    async def one_client() -> None:
        nonlocal remaining
        while remaining > 0:
            remaining -= 1
            response = await http.post("/v1/jobs", json=JOB, headers={"X-API-Key": FLOOD_KEY})
            statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
            if response.status_code == 429:
                retry_after.append(int(response.headers["Retry-After"]))

    started = time.perf_counter()
    await asyncio.gather(*(one_client() for _ in range(clients)))
    return {
        "seconds": round(time.perf_counter() - started, 1),
        "statuses": statuses,
        "retry_after_s": [min(retry_after), max(retry_after)] if retry_after else None,
    }


async def memory_sampler(client: redis.Redis, peak: list[int], stop: asyncio.Event) -> None:
    while not stop.is_set():
        peak[0] = max(peak[0], int(client.info("memory")["used_memory"]))
        await asyncio.sleep(0.2)


def summary(latencies: list[float]) -> dict[str, float]:
    ordered = sorted(latencies)
    return {
        "p50_ms": round(1000 * statistics.median(ordered), 1),
        "p95_ms": round(1000 * ordered[int(0.95 * (len(ordered) - 1))], 1),
        "max_ms": round(1000 * ordered[-1], 1),
    }


async def drill(port: int, store: redis.Redis, args: argparse.Namespace) -> dict[str, object]:
    limits = httpx.Limits(max_connections=args.clients + 10)
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=60, limits=limits) as http:
        await probe(http, 3)  # warm up
        alone = await probe(http, args.probes)
        peak = [0]
        stop = asyncio.Event()
        sampler = asyncio.create_task(memory_sampler(store, peak, stop))
        flood_task = asyncio.create_task(flood(http, args.flood, args.clients))
        await asyncio.sleep(0.5)  # the flood is under way
        under_flood = await probe(http, args.probes)
        flooded = await flood_task
        stop.set()
        await sampler
    return {
        "flood": flooded,
        "store_peak_bytes": peak[0],
        "store_maxmemory_bytes": int(store.config_get("maxmemory")["maxmemory"]),
        "calm_alone": {name: summary(values) for name, values in zip(PROBE_PARTS, alone, strict=True)},
        "calm_under_flood": {
            name: summary(values) for name, values in zip(PROBE_PARTS, under_flood, strict=True)
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flood", type=int, default=10_000)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--probes", type=int, default=30)
    parser.add_argument("--concurrency", type=int, default=2, help="worker processes")
    parser.add_argument("--maxmemory", default="256mb")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as data_dir:
        server = EmbeddedRedis(Path(data_dir), maxmemory=args.maxmemory).start()
        port = free_port()
        overrides = {
            "INTERPLAY_REDIS_URL": server.url,
            "INTERPLAY_API_KEYS": f"{FLOOD_KEY},{CALM_KEY}",
            "INTERPLAY_PREDICTOR": "0",
            # the drill measures the default limits, which load.py lifts
            **{name: str(Settings.model_fields[field].default) for name, field in LIMITS.items()},
        }
        api = start_service(port, data_dir, args.concurrency, overrides)
        try:
            result = asyncio.run(drill(port, redis.Redis.from_url(server.url), args))
        finally:
            api.terminate()
            api.wait(30)
            server.stop()
    print(json.dumps({"flood_submits": args.flood, "clients": args.clients, **result}, indent=2))


if __name__ == "__main__":
    main()
