"""Publishing jobs to Celery by task name, off the event loop and failing fast when Redis is down."""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor

from celery import Celery

from schemas.job_types import JobTypeSpec, time_limits
from service.celeryconf import make_celery
from service.config import Settings

log = logging.getLogger(__name__)


class QueueUnavailableError(Exception):
    pass


class Publisher:
    def __init__(self, settings: Settings, redis_url: str) -> None:
        self.settings = settings
        self.celery: Celery = make_celery(settings, redis_url)
        # Publishing is blocking kombu I/O: a small dedicated pool keeps it off the event loop.
        self._pool = ThreadPoolExecutor(max_workers=8, thread_name_prefix="publish")

    def _send(self, spec: JobTypeSpec, job_id: str) -> None:
        soft, hard = time_limits(spec, self.settings.max_job_seconds)
        self.celery.send_task(
            spec.task_name,
            args=[job_id],
            task_id=job_id,
            soft_time_limit=soft,
            time_limit=hard,
            retry=False,  # fail fast: the caller answers 503 and the client retries
        )

    async def publish(self, spec: JobTypeSpec, job_id: str) -> None:
        loop = asyncio.get_running_loop()
        try:
            await asyncio.wait_for(
                loop.run_in_executor(self._pool, self._send, spec, job_id),
                timeout=self.settings.redis_timeout_s * 2,
            )
        except Exception as error:  # kombu raises several types for "broker down"
            log.warning("could not publish job: %s", error, extra={"job_id": job_id})
            raise QueueUnavailableError(str(error)) from error

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
