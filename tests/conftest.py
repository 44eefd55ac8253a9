from __future__ import annotations

from collections.abc import Iterator

import pytest

from clients import Client
from tests.stack import Stack


@pytest.fixture(scope="session")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """One shared service (Redis + API + one worker of 2 processes) for tests that do not break it."""
    service = Stack(tmp_path_factory.mktemp("stack")).start()
    yield service
    service.stop()


@pytest.fixture
def client(stack: Stack) -> Iterator[Client]:
    with Client(stack.url, poll_interval=0.05) as api:
        yield api


@pytest.fixture
def fresh_stack(tmp_path) -> Iterator[Stack]:
    """A private service for fault tests that kill or restart its parts (started by the test)."""
    service = Stack(tmp_path, env={"INTERPLAY_MAX_JOB_SECONDS": "16"})
    yield service
    service.stop()
