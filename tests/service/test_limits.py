"""Per-key limits on a real stack: submit rate (429 + Retry-After), active jobs, trained models and
artifact bytes; retention of finished jobs; a full store answers 503; and the access guard (a
missing key is refused before the body is read, open mode answers only to localhost)."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from collections.abc import Iterator
from datetime import datetime

import httpx
import pytest

from cli.embedded import api_command, free_port
from service.store import owner_of
from tests.stack import ROOT, Stack

pytestmark = pytest.mark.slow  # private stacks: `make test`, not `make check`

ALICE = {"X-API-Key": "alice-key"}
BOB = {"X-API-Key": "bob-key"}
CAROL = {"X-API-Key": "carol-key"}  # keys of their own: alice's bucket is spent by the rate test
DAVE = {"X-API-Key": "dave-key"}
ERIN = {"X-API-Key": "erin-key"}  # spends its bucket on refused bodies
SLEEP = {"type": "debug.sleep", "input": {"seconds": 30, "steps": 300}}


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    service = Stack(
        tmp_path_factory.mktemp("limited"),
        concurrency=3,  # alice's two active jobs hold two processes; bob's run on the third
        env={
            "INTERPLAY_API_KEYS": "alice-key,bob-key,carol-key,dave-key,erin-key",
            "INTERPLAY_MAX_ACTIVE_JOBS": "2",
            "INTERPLAY_SUBMIT_BURST": "8",
            "INTERPLAY_SUBMIT_RATE": "0.2",
            "INTERPLAY_MAX_MODELS": "1",
            "INTERPLAY_MAX_ARTIFACT_BYTES": "1000",
            "INTERPLAY_RETENTION_DAYS": str(2 / 86400),  # 2 s
            "INTERPLAY_MAX_WAITS_IN_FLIGHT": "2",
            "INTERPLAY_MAX_STORED_BYTES": "1300000",  # one policy checkpoint (~410 kB) fits
            "INTERPLAY_PREDICTOR": "0",
        },
    ).start()
    yield service
    service.stop()


def post_job(stack: Stack, body: dict, headers: dict[str, str]) -> httpx.Response:
    return httpx.post(f"{stack.url}/v1/jobs", json=body, headers=headers, timeout=30)


def wait_finished(stack: Stack, job_id: str, headers: dict[str, str], timeout_s: float = 60) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = httpx.get(f"{stack.url}/v1/jobs/{job_id}", headers=headers).json()
        if job["status"] in ("succeeded", "failed", "canceled"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish")


def test_active_jobs_rate_and_retention_per_key(limited: Stack) -> None:
    first, second = (post_job(limited, SLEEP, ALICE) for _ in range(2))
    assert first.status_code == second.status_code == 202
    refused = post_job(limited, SLEEP, ALICE)
    assert refused.status_code == 429 and refused.json()["code"] == "too_many_active_jobs"
    assert int(refused.headers["Retry-After"]) > 0
    # bob is not alice: his jobs run while she is at her limit
    started = time.monotonic()
    bobs = post_job(limited, {"type": "matrix.solve", "input": {"payoff": [[1.0]]}}, BOB)
    assert wait_finished(limited, bobs.json()["id"], BOB)["status"] == "succeeded"
    assert time.monotonic() - started < 30
    for job in (first, second):
        httpx.post(f"{limited.url}/v1/jobs/{job.json()['id']}/cancel", headers=ALICE)
        wait_finished(limited, job.json()["id"], ALICE)
    # the burst of 8 is spent (2 accepted + bob's own bucket aside); keep submitting until refused
    statuses = []
    for _ in range(10):
        response = post_job(limited, {"type": "matrix.solve", "input": {"payoff": [[2.0]]}}, ALICE)
        statuses.append(response.status_code)
        if response.status_code == 429 and response.json()["code"] == "rate_limited":
            assert 1 <= int(response.headers["Retry-After"]) <= 5  # one token per 5 s
            break
    assert statuses.count(202) <= 8 and statuses[-1] == 429, statuses  # at most the burst
    # retention: a finished job is gone about 2 s after it finished, events and all
    done = first.json()["id"]
    deadline = time.monotonic() + 15
    while httpx.get(f"{limited.url}/v1/jobs/{done}", headers=ALICE).status_code == 200:
        assert time.monotonic() < deadline, "the finished job outlived its retention"
        time.sleep(0.25)
    assert httpx.get(f"{limited.url}/v1/jobs/{done}/events", headers=ALICE).status_code == 404
    assert not limited.redis_client().exists(f"ip:job:{done}:events")


def test_model_and_artifact_quotas(limited: Stack) -> None:
    tiny = {
        "forests": {"generated": 4, "validation": 1},
        "training": {"episodes": 2, "forests_per_episode": 2},
    }
    trained = post_job(limited, {"type": "policy.train", "input": {"name": "one", **tiny}}, BOB)
    assert trained.status_code == 202, trained.text
    job = wait_finished(limited, trained.json()["id"], BOB, timeout_s=300)
    assert job["status"] == "succeeded", job
    # its convergence plot is far over the 1000-byte artifact quota: dropped, with a warning
    assert job["artifacts"] == []
    events = httpx.get(f"{limited.url}/v1/jobs/{job['id']}/events", headers=BOB).json()
    assert any("dropped" in event["message"] and event["level"] == "warning" for event in events)
    # the checkpoint is charged to bob's storage (at what Redis spends on it: at least its bytes)
    redis = limited.redis_client()
    checkpoint_bytes = redis.strlen("ip:model:" + owner_of("bob-key") + ":one")
    usage = httpx.get(f"{limited.url}/v1/usage", headers=BOB).json()
    assert usage["models"] == 1 and usage["stored_bytes"] >= checkpoint_bytes > 100_000, usage
    # a second model is past the quota of one; retraining "one" replaces it and is allowed
    second = post_job(limited, {"type": "policy.train", "input": {"name": "two", **tiny}}, BOB)
    assert second.status_code == 429 and second.json()["code"] == "model_quota_exceeded"
    again = post_job(limited, {"type": "policy.train", "input": {"name": "one", **tiny}}, BOB)
    assert again.status_code == 202, again.text
    httpx.post(f"{limited.url}/v1/jobs/{again.json()['id']}/cancel", headers=BOB)
    # deleting the model refunds what it was charged
    assert httpx.delete(f"{limited.url}/v1/models/one", headers=BOB).status_code == 204
    after = httpx.get(f"{limited.url}/v1/usage", headers=BOB).json()
    assert after["models"] == 0
    assert usage["stored_bytes"] - after["stored_bytes"] >= checkpoint_bytes, (usage, after)


def test_a_full_store_answers_503_and_keeps_what_it_has(limited: Stack) -> None:
    redis = limited.redis_client()
    finished = post_job(limited, {"type": "matrix.solve", "input": {"payoff": [[3.0]]}}, BOB).json()["id"]
    wait_finished(limited, finished, BOB)
    redis.config_set("maxmemory", 1024)  # far below what it holds: full, with noeviction
    try:
        # reads go on, and so does what frees memory (deleting a finished job)
        assert httpx.get(f"{limited.url}/v1/jobs", headers=BOB).status_code == 200
        deleted = httpx.delete(f"{limited.url}/v1/jobs/{finished}", headers=BOB)
        assert deleted.status_code == 204, deleted.text
        response = post_job(limited, {"type": "matrix.solve", "input": {"payoff": [[5.0]]}}, BOB)
        assert response.status_code == 503, response.text
        assert response.headers["Retry-After"]
    finally:
        redis.config_set("maxmemory", 0)
    assert httpx.get(f"{limited.url}/v1/ready").status_code == 200


def raw_exchange(stack: Stack, head: bytes, body: bytes = b"") -> tuple[bytes, float]:
    """Send a request's head and the start of its body, never the rest; the reply and how long it took."""
    host, port = "127.0.0.1", int(stack.url.rsplit(":", 1)[1])
    started = time.monotonic()
    with socket.create_connection((host, port), timeout=5) as sock:
        sock.sendall(head + body)
        reply = b""
        while chunk := sock.recv(65536):  # the server answers and closes without waiting
            reply += chunk
    return reply, time.monotonic() - started


def test_a_submit_past_its_types_limit_is_413_before_its_body_is_read_and_spends_a_token(
    limited: Stack,
) -> None:
    """forest.solve takes at most 1 MiB: 5 MB announced with the type first, nothing more sent."""
    start = b'{"type": "forest.solve", "input": {"trees": ['
    head = (
        b"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"X-API-Key: erin-key\r\nContent-Length: 5000000\r\n\r\n"
    )
    reply, seconds = raw_exchange(limited, head, start)
    assert reply.startswith(b"HTTP/1.1 413"), reply[:300]
    assert b"a forest.solve request is at most 1048576 bytes" in reply and seconds < 5
    # a cancel has no body: 100 kB there is refused at the route's small limit
    cancel = httpx.post(
        f"{limited.url}/v1/jobs/00000000-0000-4000-8000-000000000000/cancel",
        content=b"x" * 100_000,
        headers=ERIN,
    )
    assert cancel.status_code == 413 and cancel.json()["code"] == "body_too_large", cancel.text
    # every refused body spent a token (burst 8): malformed and invalid ones too, until the rate says no
    statuses = [post_job(limited, {"type": "matrix.solve", "input": {"payoff": "no"}}, ERIN).status_code]
    while statuses[-1] == 422 and len(statuses) < 12:
        statuses.append(post_job(limited, {"type": "matrix.solve", "input": {}}, ERIN).status_code)
    assert statuses[-1] == 429 and len(statuses) == 8, statuses  # 7 refused bodies + the 413 above


def test_a_wait_is_a_wait_to_the_route_and_to_the_fair_share_alike(limited: Stack) -> None:
    """A no-break space is not HTTP whitespace: `x\\xa0wait=5` asks for no wait, for both readers."""
    sleepy = {"type": "debug.sleep", "input": {"seconds": 3, "steps": 3}}
    started = time.monotonic()
    response = httpx.post(
        f"{limited.url}/v1/jobs", json=sleepy, headers={**DAVE, "Prefer": b"x\xa0wait=5"}, timeout=30
    )
    assert response.status_code == 202 and time.monotonic() - started < 2.5, response.text
    httpx.post(f"{limited.url}/v1/jobs/{response.json()['id']}/cancel", headers=DAVE)
    wait_finished(limited, response.json()["id"], DAVE)


def test_a_keyless_request_is_refused_before_its_body_is_read(limited: Stack) -> None:
    """20 MB announced, nothing sent: a server that read the body first would wait for it."""
    host, port = "127.0.0.1", int(limited.url.rsplit(":", 1)[1])
    with socket.create_connection((host, port), timeout=5) as sock:
        sock.sendall(
            b"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b"Content-Length: 20000000\r\n\r\n"
        )
        reply = b""
        while chunk := sock.recv(65536):  # the server answers and closes without waiting
            reply += chunk
    assert reply.startswith(b"HTTP/1.1 401"), reply[:200]
    assert b"invalid_api_key" in reply


def test_open_mode_answers_only_to_localhost(stack: Stack) -> None:
    port = stack.url.rsplit(":", 1)[1]
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "[::1]"):
        assert httpx.get(f"{stack.url}/v1/jobs", headers={"Host": host}).status_code == 200, host
    for host in ("attacker.example", f"attacker.example:{port}", "10.0.0.5", "[::1]x", "127.0.0.1:x"):
        response = httpx.get(f"{stack.url}/v1/jobs", headers={"Host": host})
        assert response.status_code == 403 and response.json()["code"] == "host_not_allowed", host
    # another site's page in the user's browser, or a proxy in front that would expose it
    for headers in (
        {"Origin": "https://attacker.example"},
        {"Sec-Fetch-Site": "cross-site"},
        {"X-Forwarded-For": "203.0.113.9"},
        {"Forwarded": "for=203.0.113.9"},
    ):
        response = httpx.get(f"{stack.url}/v1/jobs", headers=headers)
        assert response.status_code == 403, headers
    same_origin = {"Origin": stack.url, "Sec-Fetch-Site": "same-origin"}
    assert httpx.get(f"{stack.url}/v1/jobs", headers=same_origin).status_code == 200


def test_a_keys_waiting_requests_are_capped(limited: Stack) -> None:
    """Two waiting requests at once are the limit here: a third is 429 while they hold."""
    # a sleeping job: its streams stay open while it runs (a finished job's would end at once)
    sleeper = post_job(limited, {"type": "debug.sleep", "input": {"seconds": 10, "steps": 10}}, CAROL).json()
    url = f"{limited.url}/v1/jobs/{sleeper['id']}"
    with (
        httpx.stream("GET", f"{url}/events/stream", headers=CAROL, timeout=60) as first,
        httpx.stream("GET", f"{url}/events/stream", headers=CAROL, timeout=60) as second,
    ):
        # both open on the server: each has sent its first event (the line iterators stay
        # referenced: one dropped closes its stream)
        lines = [stream.iter_lines() for stream in (first, second)]
        assert first.status_code == second.status_code == 200
        assert all(next(line).startswith("id: ") for line in lines)
        third = httpx.get(url, headers={**CAROL, "Prefer": "wait=1"})
        assert third.status_code == 429 and third.json()["code"] == "too_many_waits", third.text[:300]
        assert httpx.get(url, headers=CAROL).status_code == 200  # a plain read is no wait
    assert httpx.get(url, headers={**CAROL, "Prefer": "wait=1"}).status_code == 200  # room again


def test_a_keys_stored_bytes_are_capped(limited: Stack) -> None:
    """1.3 MB of what the key stores: a 720 kB input fits once; deleting the job refunds all of it."""
    big = {
        "type": "matrix.solve",
        "input": {"payoff": [[float(i % 7) for i in range(600)] for _ in range(300)]},
    }
    assert httpx.get(f"{limited.url}/v1/usage", headers=DAVE).json()["stored_bytes"] == 0
    first = post_job(limited, big, DAVE)
    assert first.status_code == 202, first.text[:300]
    refused = post_job(limited, big, DAVE)
    assert refused.status_code == 429, refused.text[:300]
    assert refused.json()["code"] == "storage_quota_exceeded"
    assert "Retry-After" not in refused.headers
    wait_finished(limited, first.json()["id"], DAVE)
    charged = httpx.get(f"{limited.url}/v1/usage", headers=DAVE).json()["stored_bytes"]
    assert charged > 720_000, charged  # input, output, events, the job's entries
    assert httpx.delete(f"{limited.url}/v1/jobs/{first.json()['id']}", headers=DAVE).status_code == 204
    assert httpx.get(f"{limited.url}/v1/usage", headers=DAVE).json()["stored_bytes"] == 0
    again = post_job(limited, big, DAVE)
    assert again.status_code == 202, again.text[:300]


def test_a_flood_from_one_key_gets_429s_and_does_not_delay_another_keys_jobs(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """The quota drill, small: the flood key's backlog sinks to the low-priority lists (its owner
    has many jobs active), so the calm key's job waits at most for a worker to free up, not for
    the backlog (BENCHMARKS has the 10,000-submit run)."""
    service = Stack(
        tmp_path_factory.mktemp("drill"),
        env={
            "INTERPLAY_API_KEYS": "flood-key,calm-key",
            "INTERPLAY_SUBMIT_BURST": "150",
            "INTERPLAY_SUBMIT_RATE": "5",
            "INTERPLAY_MAX_ACTIVE_JOBS": "400",
            "INTERPLAY_PREDICTOR": "0",
        },
    ).start()
    try:
        flood = {"X-API-Key": "flood-key"}
        calm = {"X-API-Key": "calm-key"}
        sleepy = {"type": "debug.sleep", "input": {"seconds": 0.5, "steps": 2}}
        statuses: dict[int, int] = {}
        started = time.monotonic()
        with httpx.Client(base_url=service.url, headers=flood, timeout=30) as http:
            for _ in range(400):
                status = http.post("/v1/jobs", json=sleepy).status_code
                statuses[status] = statuses.get(status, 0) + 1
        refilled = 5 * (time.monotonic() - started)  # tokens the bucket gained meanwhile
        accepted = statuses.get(202, 0)
        assert 150 <= accepted <= 150 + refilled + 1 and accepted + statuses.get(429, 0) == 400, statuses
        backlog = service.redis_client().scard("ip:active:" + owner_of("flood-key"))
        assert backlog > 100  # the flood's jobs wait: 2 processes, 0.5 s each
        waits = []
        for _ in range(3):
            job = post_job(service, {"type": "matrix.solve", "input": {"payoff": [[1.0]]}}, calm).json()
            done = wait_finished(service, job["id"], calm)
            assert done["status"] == "succeeded"
            waits.append(
                (
                    datetime.fromisoformat(done["started_at"]) - datetime.fromisoformat(done["created_at"])
                ).total_seconds()
            )
        # FIFO would have put each behind > 100 sleeps of 0.5 s on 2 processes (> 25 s)
        assert max(waits) < 2.0, waits
        assert service.redis_client().scard("ip:active:" + owner_of("flood-key")) > 50  # still flooded
    finally:
        service.stop()


def test_an_api_process_told_it_serves_openly_refuses_to_start() -> None:
    """No keys, INTERPLAY_HOST=0.0.0.0 (as in the image) and no opt-in: the process exits at start."""
    env = {
        **os.environ,
        "INTERPLAY_REDIS_URL": "redis://127.0.0.1:1/0",
        "INTERPLAY_HOST": "0.0.0.0",
        "INTERPLAY_API_KEYS": "",
        "INTERPLAY_ALLOW_OPEN": "0",
    }
    process = subprocess.run(
        api_command("127.0.0.1", free_port()), env=env, cwd=ROOT, capture_output=True, timeout=60
    )
    assert process.returncode != 0
    assert b"refusing to serve without API keys" in process.stderr + process.stdout


def test_each_job_type_caps_its_request_body(stack: Stack) -> None:
    """A forest.solve input is a forest id and settings: past 1 MiB it is refused before parsing."""
    types = {entry["name"]: entry for entry in httpx.get(f"{stack.url}/v1/job-types").json()["data"]}
    assert types["forest.solve"]["max_input_bytes"] == 1024 * 1024
    assert types["matrix.solve"]["max_input_bytes"] >= 4 * 1024 * 1024  # a 1000 × 1000 matrix fits
    body = {"type": "forest.solve", "input": {"forest": "x" * (1024 * 1024 + 1)}}
    response = httpx.post(f"{stack.url}/v1/jobs", json=body, timeout=30)
    assert response.status_code == 413 and response.json()["code"] == "body_too_large", response.text
    assert "forest.solve" in response.json()["detail"]
