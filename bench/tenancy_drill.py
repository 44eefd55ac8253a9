"""Issue 38's drills, as a hostile key would run them against a calm one (numbers in BENCHMARKS.md,
"Tenancy drills").

One private service (embedded Redis, one worker, one API process) with two keys, then:
1. storage: key A submits 200 jobs carrying 64 KiB of metadata each; Redis's `used_memory` growth
   (INFO memory, purged before and after) against the growth of A's charge (`GET /v1/usage`); then
   A, at a small quota, is refused while B's submits still succeed (a second service, quota 2 MB);
2. decode bomb: a progressive JPEG with 3000 scans (a 4096² picture's last scan repeated) is
   refused, timed; while A uploads such files in a loop from 4 threads, B's small PNG uploads,
   timed (p50 / p99);
3. big bodies: a 20 MB forest.solve body (its type first) gets 413, timed; while A sends such
   bodies in a loop from 4 processes, B's `/v1/health`, timed every 20 ms;
4. big valid submits: while A submits 14 MB 1000 × 1000 matrix games back to back from 2
   processes (each canceled at once), B's `/v1/health`, timed every 20 ms.
Targets (the issue's acceptance): charge >= Redis's growth; the bomb refused in < 100 ms and B's
upload p99 < 200 ms; the 413 without a parse and B's health p99 < 20 ms.

Usage: python bench/tenancy_drill.py [storage decode_bomb big_bodies big_submits quota]  (all by default)
"""

from __future__ import annotations

import io
import json
import multiprocessing
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.polling import summary  # noqa: E402
from tests.stack import Stack  # noqa: E402

A = {"Authorization": "Bearer hostile-key"}
B = {"Authorization": "Bearer calm-key"}
KEYS = {"INTERPLAY_API_KEYS": "hostile:hostile-key,calm:calm-key", "INTERPLAY_LOG_LEVEL": "ERROR"}
LIFTED = {"INTERPLAY_SUBMIT_BURST": "100000", "INTERPLAY_UPLOAD_BURST": "100000", "INTERPLAY_PREDICTOR": "0"}


def many_scan_jpeg(side: int, scans: int) -> bytes:
    picture = Image.new("L", (side, side), 128)  # flat: each repeated scan is ~35 bytes
    buffer = io.BytesIO()
    picture.save(buffer, "JPEG", progressive=True, quality=80)
    base = buffer.getvalue()
    last = base.rfind(b"\xff\xda")
    return base[:-2] + base[last:-2] * scans + b"\xff\xd9"


def small_png() -> bytes:
    picture = Image.new("L", (64, 64), 255)
    picture.paste(0, (20, 20, 44, 44))
    buffer = io.BytesIO()
    picture.save(buffer, "PNG")
    return buffer.getvalue()


def storage(stack: Stack) -> dict[str, object]:
    redis = stack.redis_client()
    job = {
        "type": "matrix.solve",
        "input": {"payoff": [[1.0, -1.0], [-1.0, 1.0]]},
        "metadata": {"note": "x" * 65500},
    }
    with httpx.Client(base_url=stack.url, headers=A, timeout=30) as http:
        redis.execute_command("MEMORY PURGE")
        memory_before = int(redis.info("memory")["used_memory"])
        charged_before = http.get("/v1/usage").json()["stored_bytes"]
        for _ in range(200):
            assert http.post("/v1/jobs", json=job).status_code == 202
        time.sleep(3)  # the jobs run (events, outputs): charged as they are written
        redis.execute_command("MEMORY PURGE")
        gained = int(redis.info("memory")["used_memory"]) - memory_before
        charged = http.get("/v1/usage").json()["stored_bytes"] - charged_before
    return {
        "redis_gained_bytes": gained,
        "charged_bytes": charged,
        "charge_over_gain": round(charged / gained, 3),
    }


def quota(stack: Stack) -> dict[str, object]:
    job = {
        "type": "matrix.solve",
        "input": {"payoff": [[1.0, -1.0], [-1.0, 1.0]]},
        "metadata": {"note": "x" * 65500},
    }
    statuses: dict[str, dict[int, int]] = {"hostile": {}, "calm": {}}
    with httpx.Client(base_url=stack.url, timeout=30) as http:
        for _ in range(40):  # 40 × ~70 KB against a 2 MB quota: A is refused from about the 28th
            code = http.post("/v1/jobs", json=job, headers=A).status_code
            statuses["hostile"][code] = statuses["hostile"].get(code, 0) + 1
        for _ in range(5):
            code = http.post("/v1/jobs", json=job, headers=B).status_code
            statuses["calm"][code] = statuses["calm"].get(code, 0) + 1
    return statuses


def _hammer_loop(url: str, what: str, stop: Any, sent: Any) -> None:
    """Key A's flood, in a process of its own (so the client's own work does not slow the calm
    key's measurements in this one): bomb uploads or 20 MB submits until `stop` is set."""
    if what == "bomb":
        files = {"file": ("bomb.jpg", many_scan_jpeg(4096, 3000), "image/jpeg")}
        send = lambda http: http.post(f"{url}/v1/forests", files=files, headers=A)  # noqa: E731
    elif what == "big":
        body, headers = big_body(), {**A, "Content-Type": "application/json"}
        send = lambda http: http.post(f"{url}/v1/jobs", content=body, headers=headers)  # noqa: E731
    else:  # legit: valid 1000 × 1000 matrix games, canceled at once (the workers stay free)
        body, headers = matrix_body(), {**A, "Content-Type": "application/json"}

        def send(http: httpx.Client) -> None:
            created = http.post(f"{url}/v1/jobs", content=body, headers=headers)
            if created.status_code == 202:
                http.post(f"{url}/v1/jobs/{created.json()['id']}/cancel", headers=A)

    with httpx.Client(timeout=60) as http:
        while not stop.is_set():
            try:
                send(http)
                with sent.get_lock():
                    sent.value += 1
            except httpx.HTTPError:  # the server closed a refused upload mid-send: go on
                pass


def flooded(
    url: str, what: str, measure: Callable[[], list[float]], processes: int = 4
) -> tuple[list[float], int]:
    """`measure()` while key A floods from `processes` processes of its own (`_hammer_loop`), after
    3 s for them to start; its latencies, and how many requests A sent meanwhile."""
    context = multiprocessing.get_context("spawn")
    stop, sent = context.Event(), context.Value("i", 0)
    workers = [context.Process(target=_hammer_loop, args=(url, what, stop, sent)) for _ in range(processes)]
    for worker in workers:
        worker.start()
    try:
        time.sleep(3)
        return measure(), int(sent.value)
    finally:
        stop.set()
        for worker in workers:
            worker.join(120)


def calm_health(url: str, seconds: float) -> list[float]:
    """Key B's `/v1/health` latencies, one request every 20 ms for `seconds`."""
    latencies = []
    with httpx.Client(base_url=url, headers=B, timeout=60) as http:
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            started = time.perf_counter()
            assert http.get("/v1/health").status_code == 200
            latencies.append(time.perf_counter() - started)
            time.sleep(0.02)
    return latencies


def matrix_body() -> bytes:
    payoff = [[(-1) ** (i + j) * 1.2345678901234 * ((i * j) % 7) for j in range(1000)] for i in range(1000)]
    return json.dumps({"type": "matrix.solve", "input": {"payoff": payoff}}).encode()


def big_body() -> bytes:
    return b'{"type": "forest.solve", "input": {"forest": "' + b"x" * 20_000_000 + b'"}}'


def decode_bomb(stack: Stack) -> dict[str, object]:
    bomb = many_scan_jpeg(4096, 3000)
    files = {"file": ("bomb.jpg", bomb, "image/jpeg")}
    refusals = []
    with httpx.Client(base_url=stack.url, headers=A, timeout=60) as http:
        for _ in range(20):
            started = time.perf_counter()
            response = http.post("/v1/forests", files=files)
            refusals.append(time.perf_counter() - started)
            assert response.status_code == 422 and "scans" in response.text, response.text[:200]
    png = small_png()

    def calm_uploads(count: int) -> list[float]:
        latencies = []
        with httpx.Client(base_url=stack.url, headers=B, timeout=60) as http:
            for _ in range(count):
                started = time.perf_counter()
                response = http.post("/v1/forests", files={"file": ("f.png", png, "image/png")})
                latencies.append(time.perf_counter() - started)
                assert response.status_code == 201, response.text[:200]
                http.delete(f"/v1/forests/{response.json()['id']}")
                time.sleep(0.05)
        return latencies

    alone = calm_uploads(30)
    calm, sent = flooded(stack.url, "bomb", lambda: calm_uploads(60))
    return {
        "bomb_bytes": len(bomb),
        "bomb_refused": summary(refusals),
        "calm_png_upload_alone": summary(alone),
        "calm_png_upload_meanwhile": summary(calm),
        "bombs_sent_meanwhile": sent,
    }


def big_bodies(stack: Stack) -> dict[str, object]:
    body = big_body()
    headers = {**A, "Content-Type": "application/json"}
    refusals = []
    with httpx.Client(base_url=stack.url, timeout=60) as http:
        for _ in range(10):
            started = time.perf_counter()
            response = http.post("/v1/jobs", content=body, headers=headers)
            refusals.append(time.perf_counter() - started)
            assert response.status_code == 413, response.text[:200]

    alone = calm_health(stack.url, 5)
    health, sent = flooded(stack.url, "big", lambda: calm_health(stack.url, 10))
    return {
        "body_bytes": len(body),
        "refused_413": summary(refusals),
        "calm_health_alone": summary(alone),
        "calm_health_meanwhile": summary(health),
        "bodies_sent_meanwhile": sent,
    }


def big_submits(stack: Stack) -> dict[str, object]:
    """Valid 14 MB submits back to back from 2 processes: read in the parser's process, not the loop."""
    alone = calm_health(stack.url, 3)
    health, sent = flooded(stack.url, "matrix", lambda: calm_health(stack.url, 15), processes=2)
    return {
        "body_bytes": len(matrix_body()),
        "calm_health_alone": summary(alone),
        "calm_health_meanwhile": summary(health),
        "submits_meanwhile": sent,
    }


DRILLS: dict[str, Callable[[Stack], dict[str, object]]] = {
    "storage": storage,
    "decode_bomb": decode_bomb,
    "big_bodies": big_bodies,
    "big_submits": big_submits,
}


def main() -> int:
    chosen = sys.argv[1:] or [*DRILLS, "quota"]
    unknown = set(chosen) - {*DRILLS, "quota"}
    if unknown:
        raise SystemExit(f"unknown drills {sorted(unknown)}; choose from {[*DRILLS, 'quota']}")
    results: dict[str, object] = {}
    if set(chosen) & set(DRILLS):
        stack = Stack(Path(tempfile.mkdtemp()), {**KEYS, **LIFTED}).start()
        try:
            for name in chosen:
                if name in DRILLS:
                    results[name] = DRILLS[name](stack)
        finally:
            stack.stop()
    if "quota" in chosen:
        small = Stack(Path(tempfile.mkdtemp()), {**KEYS, **LIFTED, "INTERPLAY_MAX_STORED_BYTES": "2000000"})
        try:
            results["quota_statuses"] = quota(small.start())
        finally:
            small.stop()
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
