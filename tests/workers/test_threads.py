"""Each pool process of a real worker shares the cores instead of taking them all: torch threads are
the usable cores divided by the pool's processes unless INTERPLAY_WORKER_TORCH_THREADS says."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

import pytest

from clients import Client
from core.celery_app import QUEUE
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


@pytest.mark.slow
def test_a_plain_celery_worker_shares_the_cores_too(make_stack: Callable[..., Stack]) -> None:
    """`celery -A workers.app worker -c 2`, the entry point workers/app.py documents."""
    stack = make_stack()
    stack.redis.start()
    stack.start_api()
    celery = [sys.executable, "-m", "celery", "-A", "workers.app", "worker", "-c", "2", "-Q", QUEUE]
    stack.start_worker([*celery, "-n", "plain@%h", "--without-gossip", "--without-mingle"])
    stack.wait_ready()
    with Client(stack.url, poll_interval=0.05) as client:
        assert threads_in_a_job(client) == torch_threads(0, 2)
