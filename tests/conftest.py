from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch

from clients import Client
from tests.stack import Stack
from workers.folders import use_settings_folders


def pytest_configure(config: pytest.Config) -> None:
    """One torch thread in every pytest process (each xdist worker too), for the whole run.

    Most of the engine's work is many small ops: a second thread only waits on a shared core, and
    beside one busy process a DeepFP test took 838 s at two threads against 48 s alone. Seeded
    training is also reproducible only with the float sums in one order.
    """
    torch.set_num_threads(1)
    use_settings_folders()  # the engine tests in this process see the folders a worker would

SUITE_LIMITS = {
    "INTERPLAY_SUBMIT_BURST": "100000",
    "INTERPLAY_MAX_ACTIVE_JOBS": "100000",
    "INTERPLAY_MAX_FORESTS": "100000",
    "INTERPLAY_UPLOAD_BURST": "100000",
}
"""the whole suite (the API fuzzer included) shares one owner per stack: more than one user makes;
the limits themselves are tested on stacks of their own (tests/service/test_limits.py)"""


@pytest.fixture(scope="session")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """One shared service (Redis + API + one worker of 2 processes) for tests that do not break it."""
    service = Stack(tmp_path_factory.mktemp("stack"), env=SUITE_LIMITS).start()
    yield service
    service.stop()


@pytest.fixture(scope="session")
def keyed_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A service with alice's and bob's bare keys and carol's two (owner:key), for tests of what one
    key may see of another's."""
    keys = "alice-key, bob-key, carol:carol-old, carol:carol-new"
    env = {"INTERPLAY_API_KEYS": keys, **SUITE_LIMITS}
    service = Stack(tmp_path_factory.mktemp("keyed"), env=env).start()
    yield service
    service.stop()


@pytest.fixture
def client(stack: Stack) -> Iterator[Client]:
    with Client(stack.url, poll_interval=0.05) as api:
        yield api


@pytest.fixture
def make_stack(tmp_path: Path) -> Iterator[Callable[..., Stack]]:
    """Private services for fault tests that kill or restart their parts; stopped afterwards.

    Job limits are capped at 16 s by default, so the broker's visibility timeout (derived from
    the cap) is 30 s and a lost message comes back within a test's patience.
    """
    stacks: list[Stack] = []

    def make(env: dict[str, str] | None = None, concurrency: int = 2) -> Stack:
        service = Stack(
            tmp_path / f"stack{len(stacks)}",
            {"INTERPLAY_MAX_JOB_SECONDS": "16", "INTERPLAY_PREDICTOR": "0", **(env or {})},
            concurrency=concurrency,
        )
        stacks.append(service)
        return service

    yield make
    for service in stacks:
        service.stop()
