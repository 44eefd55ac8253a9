"""Load benchmark: 1000 small jobs from 50 concurrent clients against the embedded service.

Starts `interplay serve` (embedded Valkey, one worker process, the API) in a temporary data dir,
submits RPS `matrix.solve` jobs from 50 concurrent asyncio clients, waits for all of them, then
checks every job succeeded exactly once (attempt 1, one `succeeded` event). Prints submit latency
p50/p99 and end-to-end jobs/s (first submit to the last job's `completed_at`), for a closed-loop
run (each client submits back to back: maximum pressure) and a paced one (clients staggered,
a fixed total rate: the latency a user sees at a sustained load).
Usage: python bench/load.py [--jobs 1000] [--clients 50] [--paced-rate 200]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rawhttp import RawConnection

ROOT = Path(__file__).resolve().parents[1]
RPS = [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]
JOB = {"type": "matrix.solve", "input": {"payoff": RPS}}


def start_service(
    port: int, data_dir: str, concurrency: int, env_overrides: dict[str, str] | None = None
) -> subprocess.Popen[bytes]:
    """`interplay serve` on `port`, returned once it printed that it is ready (`env_overrides`
    last: e.g. a Redis of the caller's own, keys, limits)."""
    env = {
        **os.environ,
        "INTERPLAY_PORT": str(port),
        "INTERPLAY_DATA_DIR": data_dir,
        "INTERPLAY_LOG_LEVEL": "WARNING",
        "INTERPLAY_WORKER_CONCURRENCY": str(concurrency),
        # a throughput benchmark from one owner: lift the per-key limits it would otherwise meet
        "INTERPLAY_SUBMIT_BURST": "1000000",
        "INTERPLAY_SUBMIT_RATE": "1000000",
        "INTERPLAY_MAX_ACTIVE_JOBS": "1000000",
    }
    env.pop("INTERPLAY_REDIS_URL", None)  # the embedded default
    env.update(env_overrides or {})
    process = subprocess.Popen(
        [sys.executable, "-m", "cli", "serve"],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert process.stdout is not None
    for line in process.stdout:
        if b"ready at" in line:
            return process
    raise RuntimeError("the service did not start")


async def submitter(
    port: int, count: int, interval_s: float, offset_s: float, latencies: list[float], ids: list[str]
) -> None:
    """One client on its own keep-alive connection: a job every `interval_s` (0 = back to back)."""
    async with RawConnection("127.0.0.1", port) as connection:
        next_at = time.perf_counter() + offset_s - interval_s
        for _ in range(count):
            if interval_s:
                next_at += interval_s
                await asyncio.sleep(max(next_at - time.perf_counter(), 0))
            started = time.perf_counter()
            status, job = await connection.request("POST", "/v1/jobs", JOB)
            latencies.append(time.perf_counter() - started)
            if status != 202:
                raise RuntimeError(f"submit answered {status}: {job}")
            ids.append(job["id"])


async def run(port: int, jobs: int, clients: int, rate: float | None) -> dict[str, float]:
    """Submit `jobs` from `clients` concurrent clients, closed-loop or paced at `rate` jobs/s in all."""
    latencies: list[float] = []
    ids: list[str] = []
    limits = httpx.Limits(max_connections=clients + 10)
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=60, limits=limits) as http:
        await http.post("/v1/jobs", json=JOB)  # warm up
        started = time.perf_counter()
        per_client = [jobs // clients + (1 if i < jobs % clients else 0) for i in range(clients)]
        interval = clients / rate if rate else 0.0
        # Paced clients are staggered evenly over one interval, as independent users would be.
        await asyncio.gather(
            *(
                submitter(port, n, interval, interval * i / clients, latencies, ids)
                for i, n in enumerate(per_client)
            )
        )
        submitted = time.perf_counter()
        # Wait lazily (polling must not steal CPU from the workers being measured); the end time
        # is the last job's own completed_at, on this machine's clock.
        started_at = datetime.now(UTC) - timedelta(seconds=time.perf_counter() - started)
        last_completed = started_at
        once = 0
        for job_id in ids:
            while True:
                job = (await http.get(f"/v1/jobs/{job_id}")).json()
                if job["status"] in ("succeeded", "failed", "canceled"):
                    break
                await asyncio.sleep(0.2)
            events = (await http.get(f"/v1/jobs/{job_id}/events")).json()
            succeeded = [event for event in events if event["type"] == "succeeded"]
            once += job["status"] == "succeeded" and job["attempt"] == 1 and len(succeeded) == 1
            last_completed = max(last_completed, datetime.fromisoformat(job["completed_at"]))
        wall_s = (last_completed - started_at).total_seconds()
    latencies.sort()
    return {
        "jobs": len(ids),
        "succeeded_exactly_once": once,
        "submit_p50_ms": 1000 * statistics.median(latencies),
        "submit_p99_ms": 1000 * latencies[int(0.99 * (len(latencies) - 1))],
        "submit_rate_per_s": len(ids) / (submitted - started),
        "end_to_end_jobs_per_s": len(ids) / wall_s,
        "wall_s": wall_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=1000)
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--concurrency", type=int, default=2, help="worker processes")
    parser.add_argument("--port", type=int, default=8765)
    parser.add_argument("--paced-rate", type=float, default=200.0, help="jobs/s of the paced scenario")
    args = parser.parse_args()
    scenarios = {"closed-loop": None, f"paced {args.paced_rate:g}/s": args.paced_rate}
    results = {}
    with tempfile.TemporaryDirectory() as data_dir:
        service = start_service(args.port, data_dir, args.concurrency)
        try:
            for name, rate in scenarios.items():
                results[name] = asyncio.run(run(args.port, args.jobs, args.clients, rate))
        finally:
            service.terminate()
            service.wait(30)
    print(f"{args.jobs} RPS matrix.solve jobs, {args.clients} clients, {args.concurrency} worker processes")
    print(f"{'metric':<24}" + "".join(f"{name:>18}" for name in results))
    for metric in next(iter(results.values())):
        row = "".join(
            f"{r[metric]:18.1f}" if isinstance(r[metric], float) else f"{r[metric]:18d}"
            for r in results.values()
        )
        print(f"{metric:<24}{row}")
    for name, result in results.items():
        print(
            f"{name}: submit p99 / 50 ms target = {result['submit_p99_ms'] / 50:.2f}; "
            f"end-to-end / 100 jobs/s target = {result['end_to_end_jobs_per_s'] / 100:.2f}"
        )
    ok = all(r["succeeded_exactly_once"] == r["jobs"] for r in results.values())
    print("every job succeeded exactly once" if ok else "SOME JOBS DID NOT SUCCEED EXACTLY ONCE")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
