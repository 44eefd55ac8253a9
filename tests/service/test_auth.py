"""API keys: 401 without a valid one, and one key never sees another key's jobs."""

from __future__ import annotations

import httpx
import pytest

from clients import APIError, Client
from tests.stack import Stack


def test_requests_without_a_valid_key_are_401(keyed_stack: Stack) -> None:
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"X-API-Key": "nope"}):
        response = httpx.get(f"{keyed_stack.url}/v1/jobs", headers=headers)
        assert response.status_code == 401
        assert response.headers["content-type"] == "application/problem+json"
        assert response.headers["WWW-Authenticate"] == "Bearer"
    assert httpx.get(f"{keyed_stack.url}/v1/health").status_code == 200  # liveness stays open


def test_a_key_never_sees_another_keys_jobs(keyed_stack: Stack) -> None:
    with (
        Client(keyed_stack.url, api_key="alice-key", poll_interval=0.05) as alice,
        Client(keyed_stack.url, api_key="bob-key", poll_interval=0.05) as bob,
    ):
        job = alice.jobs.create("matrix.solve", {"payoff": [[1.0, 2.0]]})
        alice.jobs.wait(job.id, timeout=60)
        for call in (bob.jobs.get, bob.jobs.cancel, bob.jobs.events, bob.jobs.delete):
            with pytest.raises(APIError) as error:
                call(job.id)
            assert error.value.status == 404
        assert job.id not in {j.id for j in bob.jobs.list(limit=100).data}
        assert job.id in {j.id for j in alice.jobs.list(limit=100).data}
        via_header = httpx.get(f"{keyed_stack.url}/v1/jobs/{job.id}", headers={"X-API-Key": "alice-key"})
        assert via_header.status_code == 200


def test_open_mode_needs_no_key(stack: Stack, client: Client) -> None:
    assert client.solve("matrix.solve", {"payoff": [[0.5]]}, timeout=60)["value"] == 0.5


def test_cancel_of_a_finished_job_is_409(client: Client, stack: Stack) -> None:
    job = client.jobs.create("matrix.solve", {"payoff": [[1.0]]})
    client.jobs.wait(job.id, timeout=60)
    response = httpx.post(f"{stack.url}/v1/jobs/{job.id}/cancel")
    assert response.status_code == 409
