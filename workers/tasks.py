"""`execute`: the one Celery task body. Input -> engine handler -> output, via the job store."""

from __future__ import annotations

import logging
import os
import signal
import time
from typing import Any

import redis
from billiard.exceptions import SoftTimeLimitExceeded
from celery import Task
from celery.exceptions import Reject
from pydantic import BaseModel, ValidationError

from engine.jobs import HANDLERS, JobCanceledError
from schemas.job_types import JOB_TYPES
from schemas.problems import Problem
from service.config import get_settings
from service.jobstore import dumps
from service.logs import job_context
from workers.context import TaskContext
from workers.store import WorkerStore

log = logging.getLogger(__name__)


def _crash(_params: Any, _context: TaskContext) -> None:
    """debug.crash: die the way a segfault or the OOM killer would, mid-job."""
    os.kill(os.getpid(), signal.SIGKILL)


class NonFiniteOutputError(ValueError):
    pass


def _finish(store: WorkerStore, job_id: str, attempt: int, status: str, **fields: Any) -> None:
    """Record the outcome, riding out a short Redis outage (the work is done; do not lose it)."""
    delay = 0.5
    for _ in range(8):  # ~1 minute in all
        try:
            store.finish(job_id, attempt, status, **fields)
            return
        except redis.RedisError as error:
            log.warning("could not record %s yet: %s", status, error)
            time.sleep(delay)
            delay = min(delay * 2, 15.0)
    store.finish(job_id, attempt, status, **fields)  # the last try raises to the caller


def _checked_output(output: BaseModel) -> dict[str, Any]:
    result = output.model_dump(mode="json")
    try:
        dumps(result)
    except ValueError as error:
        raise NonFiniteOutputError(
            "the result overflowed to a non-finite number; rescale the input (e.g. smaller payoffs)"
        ) from error
    return result


def execute(task: Task, job_id: str) -> None:
    from workers.app import WORKER_NAME, get_store

    job_type = task.name.removeprefix("interplay.")
    with job_context(job_id):
        try:
            _run(task, get_store(), WORKER_NAME, job_id, job_type)
        except redis.RedisError as error:
            # The store is unreachable: hand the message back so the job runs once Redis is back,
            # instead of acknowledging it and leaving the job stuck.
            log.warning("job store unreachable (%s); requeueing the job", error)
            raise Reject(str(error), requeue=True) from error


def _run(task: Task, store: WorkerStore, worker: str, job_id: str, job_type: str) -> None:
    spec = JOB_TYPES[job_type]
    outcome, attempt = store.start(job_id, worker, os.getpid(), get_settings().max_attempts)
    if outcome != "run":
        log.warning("not running job: %s", outcome, extra={"attempt": attempt})
        return
    log.info("job started", extra={"attempt": attempt, "job_type": job_type})
    context = TaskContext(store, job_id, attempt)
    handler = _crash if job_type == "debug.crash" else HANDLERS[job_type]
    try:
        params = spec.input_model.model_validate(store.input(job_id))
        output = _checked_output(handler(params, context))
    except JobCanceledError as canceled:
        _finish(store, job_id, attempt, "canceled", message=str(canceled))
        log.info("job canceled")
    except SoftTimeLimitExceeded:
        limit = task.request.timelimit
        problem = Problem.make(
            500,
            "time_limit_exceeded",
            "Time limit exceeded",
            f"the job ran past its time limit (soft, hard) = {limit} s",
        )
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.error("job hit its soft time limit")
    except redis.RedisError:
        raise
    except NonFiniteOutputError as error:
        problem = Problem.make(422, "non_finite_output", "Non-finite result", str(error))
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.warning("job result was not finite")
    except (ValueError, ValidationError) as error:
        problem = Problem.make(422, "invalid_input", "Invalid input", str(error))
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.warning("job failed on its input: %s", error)
    except Exception as error:
        problem = Problem.make(500, "internal_error", "Internal error", f"{type(error).__name__}: {error}")
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.exception("job failed")
    else:
        _finish(store, job_id, attempt, "succeeded", output=output, message="succeeded")
        log.info("job succeeded")
