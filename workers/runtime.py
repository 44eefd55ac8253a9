"""What every task of this worker process shares: its name, its connection to the job store, and its
share of the cores."""

from __future__ import annotations

import os
import socket
import uuid
from functools import lru_cache

import redis

from core.config import get_settings
from workers.store import WorkerStore

WORKER_NAME = f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


@lru_cache
def get_store() -> WorkerStore:
    settings = get_settings()
    if not settings.redis_url:
        raise RuntimeError("INTERPLAY_REDIS_URL is not set")
    client = redis.Redis.from_url(
        settings.redis_url, socket_timeout=10, socket_connect_timeout=5, health_check_interval=30
    )
    return WorkerStore(
        client,
        max_artifact_bytes=settings.max_artifact_bytes,
        max_models=settings.max_models,
        max_stored_bytes=settings.max_stored_bytes,
    )


def torch_threads(setting: int, concurrency: int) -> int:
    """Threads for each pool process: the setting, or the usable cores shared among the processes."""
    if setting > 0:
        return setting
    return max(1, len(os.sched_getaffinity(0)) // max(1, concurrency))
