"""Each pool process of a real worker shares the cores instead of taking them all: torch threads are
the usable cores divided by the pool's processes unless INTERPLAY_WORKER_TORCH_THREADS says."""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest

from clients import Client
from tests.stack import Stack
from workers.runtime import torch_threads


def test_the_cores_are_shared_among_the_pool_processes() -> None:
    cores = len(os.sched_getaffinity(0))
    assert torch_threads(0, 1) == cores
    assert torch_threads(0, cores) == 1
    assert torch_threads(0, 4 * cores) == 1  # never zero
    assert torch_threads(3, 2) == 3  # the setting wins


def threads_in_a_job(client: Client) -> int:
    job = client.jobs.create("debug.sleep", {"seconds": 0.1, "steps": 1})
    finished = client.jobs.wait(job.id, timeout=60)
    assert finished.output is not None
    return int(finished.output["detail"]["torch_threads"])


def test_a_job_runs_with_the_pool_share_of_the_cores(client: Client, stack: Stack) -> None:
    assert threads_in_a_job(client) == torch_threads(0, stack.concurrency)


@pytest.mark.slow
def test_the_setting_overrides_the_share(make_stack: Callable[..., Stack]) -> None:
    stack = make_stack({"INTERPLAY_WORKER_TORCH_THREADS": "3"}).start()
    with Client(stack.url, poll_interval=0.05) as client:
        assert threads_in_a_job(client) == 3
