"""Celery configuration, shared by the API (which only publishes, by task name) and the workers.

Kept here, free of engine imports, so both sides derive the same broker options — the visibility
timeout above all — from the same settings.
"""

from __future__ import annotations

from typing import Any

from celery import Celery

from core.config import Settings
from core.jobstore import QUEUE_TIERS

QUEUES = {"solve": "interplay", "train": "interplay.train"}
"""workload (`JobTypeSpec.queue`) -> its Celery queue. The solve queue keeps the one queue's name of
releases before workloads, so jobs such a release queued run on the solve workers after an upgrade"""
QUEUE = QUEUES["solve"]


def celery_config(settings: Settings, redis_url: str) -> dict[str, Any]:
    transport = {
        # Longer than the longest job may run, or a running job is redelivered to a second worker.
        "visibility_timeout": settings.visibility_timeout_s,
        # Sweep for messages of dead workers every 10 s (kombu's default sweep is every 100 s).
        "unacked_restore_interval": 10,
        "unacked_restore_throttle": 1,
        "socket_timeout": settings.redis_timeout_s,
        "socket_connect_timeout": settings.redis_timeout_s,
        # The lists the job store's create script pushes to by the owner's active jobs, popped in
        # this order (kombu's default steps, pinned: the script depends on them).
        "priority_steps": [0, *(priority for _, priority in QUEUE_TIERS)],
    }
    return {
        "broker_url": redis_url,
        "broker_transport_options": transport,
        "result_backend": None,  # the job store in Redis is the source of truth
        "task_ignore_result": True,
        "task_serializer": "json",
        "result_serializer": "json",
        "accept_content": ["json"],
        "task_default_queue": QUEUE,
        "task_acks_late": True,  # a job is acknowledged only once it finished...
        "task_reject_on_worker_lost": True,  # ...and requeued if its process died under it
        "worker_prefetch_multiplier": 1,  # long jobs: never hoard messages another worker could run
        "worker_cancel_long_running_tasks_on_connection_loss": True,
        "broker_connection_retry_on_startup": True,
        "broker_connection_max_retries": None,  # workers wait for Redis to come back
        "broker_pool_limit": 16,
        "worker_hijack_root_logger": False,
        "worker_send_task_events": False,
        "task_send_sent_event": False,
        "enable_utc": True,
    }


def make_celery(settings: Settings, redis_url: str, include: list[str] | None = None) -> Celery:
    app = Celery("interplay", include=include or [])
    app.conf.update(celery_config(settings, redis_url))
    return app
