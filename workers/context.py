"""`TaskContext`: the engine's `JobContext` backed by the job store (progress, cancel, logs)."""

from __future__ import annotations

import logging
import time
from typing import Any

import redis

from media.records import ForestData
from schemas.jobs import EVENT_LEVELS
from workers.store import WorkerStore

log = logging.getLogger(__name__)
EVENT_INTERVAL_S = 2.0
CANCEL_STATUSES = frozenset({"canceling", "canceled", "missing"})


class TaskContext:
    def __init__(self, store: WorkerStore, job_id: str, attempt: int, deadline: float | None = None) -> None:
        """`deadline`: the `time.monotonic()` instant the job's loops end by (engine.jobs.context)."""
        self.store, self.job_id, self.attempt = store, job_id, attempt
        self.deadline = deadline
        self._last_event = 0.0
        self._status = "running"

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        now = time.monotonic()
        event = now - self._last_event >= EVENT_INTERVAL_S or fraction >= 1.0
        if event:
            self._last_event = now
        try:
            self._status = self.store.progress(self.job_id, self.attempt, fraction, message, metrics, event)
        except redis.RedisError as error:  # a blip must not kill a long solve; the next report catches up
            log.warning("progress not recorded: %s", error)

    def should_stop(self) -> bool:
        """True once the job was canceled, deleted, or taken over by a newer attempt."""
        try:
            status, attempt = self.store.status_and_attempt(self.job_id)
        except redis.RedisError as error:
            log.warning("could not check for cancellation: %s", error)
            return False
        return (status or "missing") in CANCEL_STATUSES or attempt != self.attempt

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        level = level if level in EVENT_LEVELS else "info"
        log.log(logging.getLevelName(level.upper()), message)
        try:
            self.store.log(self.job_id, self.attempt, message, level, data)
        except redis.RedisError as error:
            log.warning("log event not recorded: %s", error)

    def forest(self, forest_id: str) -> ForestData:
        record = self.store.forest(forest_id)
        # Checked at submit too; again here, so a job never reads another key's forest whatever
        # reached the queue.
        owner = record.get("owner", b"")
        if (owner.decode() if isinstance(owner, bytes) else owner) != (
            self.store.job_owner(self.job_id) or "public"
        ):
            raise ValueError(f"forest {forest_id!r} no longer exists")
        return ForestData.from_record(record)

    def save_artifact(self, name: str, data: bytes, content_type: str) -> None:
        self.store.save_artifact(self.job_id, name, data, content_type)

    def register_model(self, name: str, checkpoint: bytes, info: dict[str, Any]) -> None:
        self.store.register_model(name, checkpoint, info, owner=self.store.job_owner(self.job_id))

    def model_checkpoint(self, name: str) -> bytes | None:
        return self.store.model_checkpoint(name, owner=self.store.job_owner(self.job_id))
