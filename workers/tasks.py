"""`execute`: the one Celery task body (input -> engine handler -> output, via the job store),
registered under every job type's task name on `workers.app.app`."""

from __future__ import annotations

import logging
import os
import time
from typing import Any

import redis
from billiard.exceptions import SoftTimeLimitExceeded
from celery import Task
from celery.exceptions import Reject, TimeLimitExceeded
from pydantic import ValidationError

from core.config import get_settings
from core.logs import job_context
from engine.jobs import JobCanceledError
from engine.jobs.context import loop_deadline
from engine.registry import HANDLERS
from schemas.job_types import JOB_TYPES, time_limits
from schemas.problems import Problem
from workers.app import app
from workers.context import TaskContext
from workers.outputs import NonFiniteOutputError, checked_output
from workers.runtime import WORKER_NAME, get_store
from workers.store import WorkerStore

log = logging.getLogger(__name__)


class UnknownJobTypeError(LookupError):
    """The message names a job type this worker has no spec or handler for (a newer API, a typo)."""


def _limit_seconds(exc: BaseException) -> str:
    """'630 s' from billiard's TimeLimitExceeded(630.0), whose text is only the number."""
    value = exc.args[0] if exc.args else None
    return f"{value:g} s" if isinstance(value, int | float) else "its limit"


class JobTask(Task):
    """Base task: a hard time limit (the process is killed) still leaves the job `failed`."""

    def on_failure(self, exc, task_id, args, kwargs, einfo) -> None:  # type: ignore[no-untyped-def]
        if not isinstance(exc, TimeLimitExceeded):
            return
        job_id = args[0] if args else task_id
        with job_context(job_id):
            store = get_store()
            problem = Problem.make(
                500,
                "time_limit_exceeded",
                "Time limit exceeded",
                f"the job ran past its hard time limit ({_limit_seconds(exc)}) and was killed",
            )
            store.finish(job_id, store.attempt(job_id), "failed", error=problem, message=problem.detail)
            log.error("hard time limit exceeded")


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


def execute(task: Task, job_id: str) -> None:
    job_type = task.name.removeprefix("interplay.")
    store = get_store()
    try:
        request_id = store.request_id(job_id)
    except redis.RedisError:
        request_id = None  # _run meets the outage and hands the message back
    with job_context(job_id, request_id):
        try:
            _run(task, store, WORKER_NAME, job_id, job_type)
        except redis.RedisError as error:
            # The store is unreachable: hand the message back so the job runs once Redis is back,
            # instead of acknowledging it and leaving the job stuck.
            log.warning("job store unreachable (%s); requeueing the job", error)
            raise Reject(str(error), requeue=True) from error


def soft_time_limit(task: Task, job_type: str) -> float | None:
    """The task's soft time limit in seconds: Celery's `request.timelimit` is the message's
    (hard, soft) pair, which the API always sets (service/queue.py); a message without one gets
    the job type's limits as this deployment caps them."""
    limits = task.request.timelimit
    soft = limits[1] if isinstance(limits, list | tuple) and len(limits) > 1 else None
    if soft is None and job_type in JOB_TYPES:
        soft = time_limits(JOB_TYPES[job_type], get_settings().max_job_seconds)[0]
    return float(soft) if soft else None


def _run(task: Task, store: WorkerStore, worker: str, job_id: str, job_type: str) -> None:
    started = time.monotonic()  # the soft limit's clock started as the pool handed us the task
    outcome, attempt = store.start(job_id, worker, os.getpid(), get_settings().max_attempts)
    if outcome != "run":
        log.warning("not running job: %s", outcome, extra={"attempt": attempt})
        return
    log.info("job started", extra={"attempt": attempt, "job_type": job_type})
    soft = soft_time_limit(task, job_type)
    # every loop ends here with its result so far, leaving the rest of the soft limit to the work
    # after it: the soft limit (below) is the last resort, not how a long solve ends
    deadline = None if soft is None else loop_deadline(started, soft)
    context = TaskContext(store, job_id, attempt, deadline=deadline)
    try:
        if job_type not in JOB_TYPES or job_type not in HANDLERS:
            raise UnknownJobTypeError(
                f"this worker has no handler for job type {job_type!r} (it knows {sorted(HANDLERS)}); "
                "the API and the workers run different versions"
            )
        # stored: an older API may have stored every algorithm's defaults beside the chosen one's
        stored = store.input(job_id)
        params = JOB_TYPES[job_type].input_model.model_validate(stored, context={"stored": True})
        output = checked_output(HANDLERS[job_type](params, context))
    except JobCanceledError as canceled:
        _finish(store, job_id, attempt, "canceled", message=str(canceled))
        log.info("job canceled")
    except SoftTimeLimitExceeded:
        # the last resort: the loops stopped at the deadline, so what overran is the work after
        # them (or one step longer than the reserve)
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
    except UnknownJobTypeError as error:
        problem = Problem.make(500, "unknown_job_type", "Unknown job type", str(error))
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.error("no handler for the job's type")
    except NonFiniteOutputError as error:
        problem = Problem.make(422, "non_finite_output", "Non-finite result", str(error))
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.warning("job result was not finite")
    except (ValueError, ValidationError) as error:
        problem = Problem.make(422, "invalid_input", "Invalid input", str(error))
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.warning("job failed on its input: %s", error)
    except Exception:
        # what failed stays in the worker's log (with the job id); the job's error says no more
        detail = "the job failed on an internal error; the operator's worker log has it under the job id"
        problem = Problem.make(500, "internal_error", "Internal error", detail)
        _finish(store, job_id, attempt, "failed", error=problem, message=problem.detail)
        log.exception("job failed")
    else:
        _finish(store, job_id, attempt, "succeeded", output=output, message="succeeded")
        log.info("job succeeded")


def register_tasks() -> None:
    """One Celery task per job type, named by the type's task name, each running `execute`."""
    for spec in JOB_TYPES.values():
        app.task(name=spec.task_name, base=JobTask, bind=True, acks_late=True, reject_on_worker_lost=True)(
            execute
        )


register_tasks()
