"""API keys: 401 without a valid one, and one key never sees another key's jobs."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from clients import APIError, Client
from core.config import Settings
from core.exposure import open_refusal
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


def test_an_owners_keys_share_its_data_so_a_key_rotates_under_it(keyed_stack: Stack) -> None:
    with (
        Client(keyed_stack.url, api_key="carol-old", poll_interval=0.05) as old,
        Client(keyed_stack.url, api_key="carol-new", poll_interval=0.05) as new,
        Client(keyed_stack.url, api_key="alice-key", poll_interval=0.05) as alice,
    ):
        job = old.jobs.create("matrix.solve", {"payoff": [[1.0, 2.0]]})
        assert new.jobs.wait(job.id, timeout=60).status == "succeeded"
        assert job.id in {j.id for j in new.jobs.list(limit=100).data}
        with pytest.raises(APIError) as error:
            alice.jobs.get(job.id)
        assert error.value.status == 404
    owner = keyed_stack.redis_client().hget(f"ip:job:{job.id}", "owner")
    assert owner == b"carol"  # the configured name, not a hash of either key


@pytest.mark.parametrize("keys", ["public:k", "0123456789abcdef01234567:k", "bad name:k", "carol:", "a/b:k"])
def test_malformed_owner_names_are_refused_at_start_without_echoing_keys(keys: str) -> None:
    settings = Settings(api_keys=keys, host="0.0.0.0")
    refusal = open_refusal(settings)
    assert refusal is not None and "INTERPLAY_API_KEYS" in refusal
    assert ":k" not in refusal


def test_bare_and_named_keys_parse() -> None:
    settings = Settings(api_keys=" a-key , team.x:k1,team.x:k2 ")
    assert settings.api_key_owners == {"a-key": None, "k1": "team.x", "k2": "team.x"}
    assert open_refusal(settings, host="0.0.0.0") is None


def test_open_mode_needs_no_key(stack: Stack, client: Client) -> None:
    assert client.solve("matrix.solve", {"payoff": [[0.5]]}, timeout=60)["value"] == 0.5


def test_cancel_of_a_finished_job_is_409(client: Client, stack: Stack) -> None:
    job = client.jobs.create("matrix.solve", {"payoff": [[1.0]]})
    client.jobs.wait(job.id, timeout=60)
    response = httpx.post(f"{stack.url}/v1/jobs/{job.id}/cancel")
    assert response.status_code == 409


def test_a_redis_password_file_goes_into_the_url(tmp_path: Path) -> None:
    secret = tmp_path / "redis_password"
    secret.write_text("p@ss/word\r\n")  # a CRLF line: the line ending is no part of it
    for url, expected in (
        ("redis://interplay@redis:6379/0", "redis://interplay:p%40ss%2Fword@redis:6379/0"),
        ("redis://:old@[::1]:6380/1", "redis://:p%40ss%2Fword@[::1]:6380/1"),
    ):
        assert Settings(redis_password_file=secret, redis_url=url).redis_url == expected
    with pytest.raises(ValueError, match="cannot read"):
        Settings(redis_password_file=tmp_path / "missing", redis_url="redis://redis:6379/0")
