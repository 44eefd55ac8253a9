"""The Python client against the real service, and its retry rules against a deliberately flaky server."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import ClassVar

import pytest

from clients import APIError, AsyncClient, Client, JobCanceled, JobFailed, JobTimeout
from tests.stack import Stack, run_python

RPS = [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]


def test_solve_rps_with_the_sync_client(client: Client) -> None:
    output = client.solve("matrix.solve", {"payoff": RPS}, timeout=60)
    assert output["row_strategy"] == pytest.approx([1 / 3] * 3, abs=1e-6)
    assert abs(output["value"]) <= 1e-6


def test_async_client_runs_jobs_concurrently(stack: Stack) -> None:
    async def main() -> list[dict]:
        async with AsyncClient(stack.url, poll_interval=0.05) as api:
            return await asyncio.gather(
                *(
                    api.solve("continuous.solve", {"game": "cournot", "params": {"a": a, "c": 1}}, timeout=60)
                    for a in (2, 3, 4)
                )
            )

    outputs = asyncio.run(main())
    assert [round(o["equilibrium"][0], 3) for o in outputs] == [
        pytest.approx((a - 1) / 3, abs=1e-3) for a in (2, 3, 4)
    ]


def test_api_errors_carry_the_problem(client: Client) -> None:
    with pytest.raises(APIError) as error:
        client.jobs.create("matrix.solve", {"payoff": [[1, 2], [3]]})
    assert error.value.status == 422
    assert error.value.problem.errors[0].pointer == "/input/payoff"


def test_wait_raises_on_cancel_and_timeout(client: Client) -> None:
    job = client.jobs.create("debug.sleep", {"seconds": 20, "steps": 200})
    with pytest.raises(JobTimeout):
        client.jobs.wait(job.id, timeout=0.3)
    client.jobs.cancel(job.id)
    with pytest.raises(JobCanceled):
        client.jobs.wait(job.id, timeout=30)


@pytest.mark.slow
def test_wait_raises_job_failed_with_its_problem(client: Client) -> None:
    with pytest.raises(JobFailed) as failure:
        client.jobs.wait(client.jobs.create("debug.crash", {}).id, timeout=90)
    assert failure.value.problem.code == "worker_lost"


def test_cli_submit_wait_prints_output_and_progress(stack: Stack) -> None:
    result = run_python(
        [
            "-m",
            "clients.cli",
            "submit",
            "matrix.solve",
            "--input",
            json.dumps({"payoff": RPS}),
            "--wait",
            "--url",
            stack.url,
        ],
        env={"PATH": "/usr/bin", "INTERPLAY_POLL_INTERVAL": "0.05"},
    )
    assert result.returncode == 0, result.stderr
    job = json.loads(result.stdout)
    assert job["status"] == "succeeded" and abs(job["output"]["value"]) <= 1e-6
    assert "100.0%" in result.stderr


def test_cli_reports_bad_input_with_the_field(stack: Stack) -> None:
    result = run_python(
        ["-m", "clients.cli", "submit", "matrix.solve", "--input", '{"payoff": "x"}', "--url", stack.url],
        env={"PATH": "/usr/bin"},
    )
    assert result.returncode == 2
    assert "/input/payoff" in result.stderr


# --- retry rules, against a server that fails on purpose -------------------------------------------


class Flaky(BaseHTTPRequestHandler):
    failures_left = 0
    seen: ClassVar[list[tuple[str, str | None]]] = []

    def _answer(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        self.rfile.read(length)
        Flaky.seen.append((self.command, self.headers.get("Idempotency-Key")))
        if Flaky.failures_left > 0:
            Flaky.failures_left -= 1
            body = json.dumps(
                {
                    "type": "x",
                    "title": "Service unavailable",
                    "status": 503,
                    "detail": "down",
                    "code": "unavailable",
                }
            ).encode()
            self.send_response(503)
            self.send_header("Retry-After", "0")
            self.send_header("Content-Type", "application/problem+json")
        else:
            body = json.dumps(
                {
                    "id": "j1",
                    "type": "matrix.solve",
                    "status": "queued",
                    "input": {},
                    "created_at": "2026-01-01T00:00:00Z",
                }
            ).encode()
            self.send_response(202)
            self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = _answer  # noqa: N815

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def flaky_url() -> Iterator[str]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), Flaky)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    Flaky.seen = []
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


def test_get_is_retried_on_503(flaky_url: str) -> None:
    Flaky.failures_left = 2
    with Client(flaky_url) as api:
        assert api.jobs.get("j1").id == "j1"
    assert [method for method, _ in Flaky.seen] == ["GET"] * 3


def test_create_is_retried_with_one_automatic_idempotency_key(flaky_url: str) -> None:
    Flaky.failures_left = 2
    with Client(flaky_url) as api:
        api.jobs.create("matrix.solve", {"payoff": [[1]]})
    keys = {key for _, key in Flaky.seen}
    assert len(Flaky.seen) == 3 and len(keys) == 1 and None not in keys


def test_other_posts_are_not_retried(flaky_url: str) -> None:
    Flaky.failures_left = 1
    with Client(flaky_url) as api, pytest.raises(APIError) as error:
        api.jobs.cancel("j1")
    assert error.value.status == 503
    assert len(Flaky.seen) == 1


def test_retries_give_up_after_max_retries(flaky_url: str) -> None:
    Flaky.failures_left = 10
    with Client(flaky_url, max_retries=2) as api, pytest.raises(APIError):
        api.jobs.get("j1")
    assert len(Flaky.seen) == 3
