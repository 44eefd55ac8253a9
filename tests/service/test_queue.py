"""The hand-built task message is exactly what Celery's own send_task writes to Redis."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import pytest

from cli.embedded import EmbeddedRedis
from core.config import Settings
from schemas.job_types import JOB_TYPES
from service.queue import TaskMessages

VOLATILE_HEADERS = {"origin"}
VOLATILE_PROPERTIES = {"delivery_tag", "reply_to"}


@pytest.mark.parametrize(
    ("job_type", "queue"), [("matrix.solve", "interplay"), ("trajectory.train", "interplay.train")]
)
def test_built_message_matches_send_task_to_its_workloads_queue(
    tmp_path: Path, job_type: str, queue: str
) -> None:
    server = EmbeddedRedis(tmp_path).start()
    try:
        settings = Settings(redis_url=server.url, max_job_seconds=100)
        messages = TaskMessages(settings, server.url)
        spec = JOB_TYPES[job_type]
        assert messages.queue(spec) == queue
        messages.celery.send_task(
            spec.task_name,
            args=["job-1"],
            task_id="job-1",
            soft_time_limit=95,
            time_limit=100,
            retry=False,
            ignore_result=True,
            queue=queue,
        )
        client = messages.celery.connection_for_write().channel().client
        reference = json.loads(client.lpop(queue))
        ours = json.loads(messages.build(spec, "job-1"))
    finally:
        server.stop()
    assert set(ours) == set(reference)
    assert base64.b64decode(ours["body"]) == base64.b64decode(reference["body"])
    for name in ("content-type", "content-encoding"):
        assert ours[name] == reference[name]
    for part, volatile in (("headers", VOLATILE_HEADERS), ("properties", VOLATILE_PROPERTIES)):
        assert _without(ours[part], volatile) == _without(reference[part], volatile)
    assert ours["headers"]["timelimit"] == [100, 95]


def _without(mapping: dict, keys: set[str]) -> dict:
    return {key: value for key, value in mapping.items() if key not in keys}
