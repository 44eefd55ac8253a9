"""`execute`: the one Celery task body. Input -> engine handler -> output, via the job store."""

from __future__ import annotations

import logging
import os
import signal
from typing import Any

from billiard.exceptions import SoftTimeLimitExceeded
from celery import Task
from pydantic import ValidationError

from engine.jobs import HANDLERS, JobCanceledError
from schemas.job_types import JOB_TYPES
from schemas.problems import Problem
from service.config import get_settings
from service.logs import job_context
from workers.context import TaskContext

log = logging.getLogger(__name__)


def _crash(_params: Any, _context: TaskContext) -> None:
    """debug.crash: die the way a segfault or the OOM killer would, mid-job."""
    os.kill(os.getpid(), signal.SIGKILL)


def execute(task: Task, job_id: str) -> None:
    from workers.app import WORKER_NAME, get_store

    job_type = task.name.removeprefix("interplay.")
    spec = JOB_TYPES[job_type]
    store = get_store()
    with job_context(job_id):
        outcome, attempt = store.start(job_id, WORKER_NAME, os.getpid(), get_settings().max_attempts)
        if outcome != "run":
            log.warning("not running job: %s", outcome, extra={"attempt": attempt})
            return
        log.info("job started", extra={"attempt": attempt, "job_type": job_type})
        context = TaskContext(store, job_id, attempt)
        handler = _crash if job_type == "debug.crash" else HANDLERS[job_type]
        try:
            params = spec.input_model.model_validate(store.input(job_id))
            output = handler(params, context)
        except JobCanceledError as canceled:
            store.finish(job_id, attempt, "canceled", message=str(canceled))
            log.info("job canceled")
            return
        except SoftTimeLimitExceeded:
            problem = Problem.make(
                500,
                "time_limit_exceeded",
                "Time limit exceeded",
                f"the job ran past its time limit of {task.request.timelimit} s",
            )
            store.finish(job_id, attempt, "failed", error=problem, message=problem.detail)
            log.error("job hit its soft time limit")
            return
        except (ValueError, ValidationError) as error:
            problem = Problem.make(422, "invalid_input", "Invalid input", str(error))
            store.finish(job_id, attempt, "failed", error=problem, message=problem.detail)
            log.warning("job failed on its input: %s", error)
            return
        except Exception as error:
            problem = Problem.make(
                500, "internal_error", "Internal error", f"{type(error).__name__}: {error}"
            )
            store.finish(job_id, attempt, "failed", error=problem, message=problem.detail)
            log.exception("job failed")
            return
        store.finish(job_id, attempt, "succeeded", output=output.model_dump(mode="json"), message="succeeded")
        log.info("job succeeded")
