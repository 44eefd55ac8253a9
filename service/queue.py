"""Celery task messages, built without I/O so the job store can enqueue them atomically.

Instead of publishing through kombu (blocking I/O, a thread pool, a second round trip), the API
builds the exact Celery protocol-2 message kombu's Redis transport would write — headers from
Celery's own `as_task_v2`, the envelope of `kombu.transport.virtual.Channel.basic_publish` — and
the job store LPUSHes it in the same Lua script that writes the job. A job therefore exists
exactly when its message does; a down Redis fails the whole create with 503 and nothing is left
behind. `tests/service/test_queue.py` pins the format against a real `send_task`.
"""

from __future__ import annotations

import base64
import json
import os
import socket

from celery import Celery
from kombu.serialization import dumps as kombu_dumps

from core.celery_app import QUEUES, make_celery
from core.config import Settings
from schemas.job_types import JobTypeSpec, time_limits


class TaskMessages:
    def __init__(self, settings: Settings, redis_url: str) -> None:
        self.settings = settings
        self.celery: Celery = make_celery(settings, redis_url)
        self.origin = f"{os.getpid()}@{socket.gethostname()}"

    @staticmethod
    def queue(spec: JobTypeSpec) -> str:
        """The Celery queue of `spec`'s workload."""
        return QUEUES[spec.queue]

    def build(self, spec: JobTypeSpec, job_id: str) -> str:
        """The JSON string kombu's Redis transport stores for `send_task(spec.task_name, [job_id])`."""
        soft, hard = time_limits(spec, self.settings.max_job_seconds)
        message = self.celery.amqp.as_task_v2(
            job_id,
            spec.task_name,
            args=[job_id],
            kwargs={},
            time_limit=hard,
            soft_time_limit=soft,
            origin=self.origin,
            ignore_result=True,
        )
        content_type, content_encoding, body = kombu_dumps(message.body, serializer="json")
        body_bytes = body.encode() if isinstance(body, str) else body
        properties = {
            **message.properties,
            "delivery_mode": 2,  # persistent
            "delivery_info": {"exchange": "", "routing_key": self.queue(spec)},
            "priority": 0,
            "body_encoding": "base64",
            "delivery_tag": job_id,  # one message per job, so the job id is unique (uuid4 costs a syscall)
        }
        return json.dumps(
            {
                "body": base64.b64encode(body_bytes).decode(),
                "content-encoding": content_encoding,
                "content-type": content_type,
                "headers": message.headers,
                "properties": properties,
            }
        )
