"""Polling costs: many long polls of big jobs must not slow the API for anyone else.

Starts a Redis of its own and one API process (no workers: the jobs stay queued, so every wait
lasts its full time and the measurement is the polling alone), submits `--jobs` `matrix.solve`
jobs of a `--size` × `--size` payoff matrix (several MB of input each), then holds one
`GET /v1/jobs/{id}` with `Prefer: wait=60` per job, all at once, while it samples `/v1/health`
every 20 ms. Reports the health latency p50 / p99 / max with no waits and under them (target: p99
under 50 ms with 200 waits on 1000 × 1000 jobs), and the waits' own answers.
Usage: python bench/polling.py [--jobs 200] [--size 1000] [--wait 60]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from cli.embedded import EmbeddedRedis, api_command, free_port, stop_process  # noqa: E402


async def health_latencies(http: httpx.AsyncClient, seconds: float) -> list[float]:
    latencies = []
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        started = time.perf_counter()
        response = await http.get("/v1/health")
        assert response.status_code == 200
        latencies.append(time.perf_counter() - started)
        await asyncio.sleep(0.02)
    return latencies


def summary(latencies: list[float]) -> dict[str, float]:
    ordered = sorted(latencies)
    return {
        "samples": len(ordered),
        "p50_ms": round(1000 * statistics.median(ordered), 2),
        "p99_ms": round(1000 * ordered[int(0.99 * (len(ordered) - 1))], 2),
        "max_ms": round(1000 * ordered[-1], 2),
    }


async def drill(url: str, args: argparse.Namespace) -> dict[str, object]:
    rng = np.random.default_rng(0)
    limits = httpx.Limits(max_connections=args.jobs + 20)
    async with httpx.AsyncClient(base_url=url, timeout=args.wait + 30, limits=limits) as http:
        ids = []
        submit_started = time.perf_counter()
        for _ in range(args.jobs):
            payoff = rng.integers(-9, 10, size=(args.size, args.size)).tolist()
            response = await http.post("/v1/jobs", json={"type": "matrix.solve", "input": {"payoff": payoff}})
            assert response.status_code == 202, response.text[:300]
            ids.append(response.json()["id"])
        submit_s = time.perf_counter() - submit_started
        quiet = await health_latencies(http, 10)
        headers = {"Prefer": f"wait={args.wait:g}"}
        waits = [asyncio.create_task(http.get(f"/v1/jobs/{job_id}", headers=headers)) for job_id in ids]
        await asyncio.sleep(1.0)  # every wait is holding
        loaded = await health_latencies(http, min(args.wait - 5, 40))
        answers = await asyncio.gather(*waits)
    return {
        "jobs": args.jobs,
        "matrix": f"{args.size}x{args.size}",
        "input_bytes_each": len(json.dumps(payoff)),
        "submit_s": round(submit_s, 1),
        "health_quiet": summary(quiet),
        "health_under_waits": summary(loaded),
        "waits_answered": {
            str(status): sum(a.status_code == status for a in answers)
            for status in {a.status_code for a in answers}
        },
        "waits_still_queued": sum(a.json()["status"] == "queued" for a in answers),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--wait", type=float, default=60)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as data_dir:
        server = EmbeddedRedis(Path(data_dir), maxmemory="4gb").start()
        port = free_port()
        env = {
            **os.environ,
            "INTERPLAY_REDIS_URL": server.url,
            "INTERPLAY_LOG_LEVEL": "WARNING",
            "INTERPLAY_SUBMIT_BURST": str(args.jobs + 10),
        }
        api = subprocess.Popen(api_command("127.0.0.1", port), env=env, cwd=ROOT, stderr=subprocess.DEVNULL)
        try:
            url = f"http://127.0.0.1:{port}"
            for _ in range(100):
                try:
                    if httpx.get(f"{url}/v1/health").status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            result = asyncio.run(drill(url, args))
        finally:
            stop_process(api)
            server.stop()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
