"""Queues per workload (issue 40): trainings run on the `train` queue's workers only, so a solve
submitted behind a backlog of hour-long trainings runs at once on a `solve` worker."""

from __future__ import annotations

import time

import httpx

from cli.embedded import worker_command
from core.celery_app import QUEUES
from schemas.job_types import JOB_TYPES
from tests.stack import Stack

TRAINING = {
    "dataset": "charges",
    "model": "gsage",
    "synthetic_scenes": 40,
    "training": {"min_epochs": 1000, "max_epochs": 1000, "batch_size": 4},
}
"""a training that would run for its whole limit (16 s in these stacks): a long job"""


def submit(stack: Stack, job_type: str, job_input: dict) -> str:
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": job_type, "input": job_input}, timeout=10)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def status(stack: Stack, job_id: str) -> str:
    return httpx.get(f"{stack.url}/v1/jobs/{job_id}", timeout=10).json()["status"]


def test_every_job_type_has_a_workload_and_only_trainings_are_on_train() -> None:
    assert {name for name, spec in JOB_TYPES.items() if spec.queue == "train"} == {
        "trajectory.train",
        "policy.train",
    }
    assert set(QUEUES) == {spec.queue for spec in JOB_TYPES.values()}


def test_a_solve_behind_twenty_trainings_runs_at_once_on_a_solve_worker(make_stack) -> None:  # type: ignore[no-untyped-def]
    stack: Stack = make_stack(concurrency=1)
    stack.start(
        commands=[[*worker_command(1), "--queues", "train"], [*worker_command(1), "--queues", "solve"]]
    )
    trainings = [submit(stack, "trajectory.train", TRAINING) for _ in range(20)]
    deadline = time.monotonic() + 60
    while status(stack, trainings[0]) != "running":  # the train worker is busy
        assert time.monotonic() < deadline, "no training started"
        time.sleep(0.2)
    started = time.monotonic()
    solve = submit(stack, "matrix.solve", {"payoff": [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]})
    while status(stack, solve) != "succeeded":
        assert time.monotonic() - started < 5, f"the solve waited: {status(stack, solve)}"
        time.sleep(0.05)
    value = httpx.get(f"{stack.url}/v1/jobs/{solve}", timeout=10).json()["output"]["value"]
    assert abs(value) < 1e-6  # rock-paper-scissors
    # the solve worker took none of the trainings: all but the running one still wait
    assert [status(stack, job) for job in trainings[1:]] == ["queued"] * 19
    for job in trainings:
        httpx.post(f"{stack.url}/v1/jobs/{job}/cancel", timeout=10)
