"""The Celery app of the workers: `celery -A workers.app worker`, or `interplay worker`.

One task per job type, registered by the type's task name; each is `workers.tasks.execute`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import uuid
from functools import lru_cache

import redis
from celery import Celery, Task
from celery.exceptions import TimeLimitExceeded
from celery.signals import setup_logging, worker_ready, worker_shutdown

from schemas.job_types import JOB_TYPES
from schemas.problems import Problem
from service.celeryconf import make_celery
from service.config import get_settings
from service.logs import configure_logging, job_context
from workers.store import WorkerStore

log = logging.getLogger(__name__)
HEARTBEAT_INTERVAL_S = 5.0
WORKER_NAME = f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


@lru_cache
def get_store() -> WorkerStore:
    settings = get_settings()
    if not settings.redis_url:
        raise RuntimeError("INTERPLAY_REDIS_URL is not set")
    client = redis.Redis.from_url(
        settings.redis_url, socket_timeout=10, socket_connect_timeout=5, health_check_interval=30
    )
    return WorkerStore(client)


class JobTask(Task):
    """Base task: a hard time limit (the process is killed) still leaves the job `failed`."""

    def on_failure(self, exc, task_id, args, kwargs, einfo) -> None:
        if not isinstance(exc, TimeLimitExceeded):
            return
        job_id = args[0] if args else task_id
        with job_context(job_id):
            store = get_store()
            problem = Problem.make(
                500,
                "time_limit_exceeded",
                "Time limit exceeded",
                f"the job ran past its hard time limit ({exc}) and was killed",
            )
            store.finish(job_id, store.attempt(job_id), "failed", error=problem, message=problem.detail)
            log.error("hard time limit exceeded")


def create_celery() -> Celery:
    settings = get_settings()
    if not settings.redis_url:
        raise RuntimeError("INTERPLAY_REDIS_URL is not set: point workers at the job store's Redis")
    app = make_celery(settings, settings.redis_url)
    from workers.tasks import execute  # imports the engine (torch) once, before the pool forks

    for spec in JOB_TYPES.values():
        app.task(name=spec.task_name, base=JobTask, bind=True, acks_late=True, reject_on_worker_lost=True)(
            execute
        )
    return app


@setup_logging.connect
def _setup_logging(**_: object) -> None:
    settings = get_settings()
    configure_logging("worker", settings.log_format, settings.log_level)


def _beat(stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            get_store().heartbeat(WORKER_NAME)
        except redis.RedisError as error:
            log.warning("heartbeat failed: %s", error)
        stop.wait(HEARTBEAT_INTERVAL_S)


_stop_heartbeat = threading.Event()


@worker_ready.connect
def _start_heartbeat(**_: object) -> None:
    threading.Thread(target=_beat, args=(_stop_heartbeat,), name="heartbeat", daemon=True).start()
    log.info("worker ready", extra={"worker": WORKER_NAME})


@worker_shutdown.connect
def _stop(**_: object) -> None:
    _stop_heartbeat.set()
    with contextlib.suppress(redis.RedisError):
        get_store().leave(WORKER_NAME)


app = create_celery()
