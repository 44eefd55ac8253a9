"""Structured logging: one JSON object per line, carrying the job id wherever one is in scope.

`job_context(job_id)` binds the id for everything logged inside it (a request handler, a Celery
task), so one job can be followed from the API through the worker with `grep <job id>`; the
X-Request-ID of the request that created a job is stored with it and logged by its worker too.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import logging
import re
import sys
from collections.abc import Iterator
from datetime import UTC, datetime

current_job_id: contextvars.ContextVar[str | None] = contextvars.ContextVar("job_id", default=None)
current_request_id: contextvars.ContextVar[str | None] = contextvars.ContextVar("request_id", default=None)
"""the HTTP request being answered (its X-Request-ID), or the one that created the running job"""
_STANDARD_ATTRS = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime"}
# scheme://user:password@ — the password part of any URL (the Redis URL carries one).
_URL_PASSWORD = re.compile(r"(?P<head>\b[a-zA-Z][a-zA-Z0-9+.-]*://[^:/?#@\s]*:)[^/?#\s]+@")


def mask_url(text: str) -> str:
    """`text` with the password of every URL in it replaced by *** (redis://:***@host:6379/0)."""
    return _URL_PASSWORD.sub(r"\g<head>***@", text)


@contextlib.contextmanager
def job_context(job_id: str, request_id: str | None = None) -> Iterator[None]:
    """Bind the job id (and the id of the request that created it) to everything logged inside."""
    token = current_job_id.set(job_id)
    request_token = current_request_id.set(request_id) if request_id else None
    try:
        yield
    finally:
        current_job_id.reset(token)
        if request_token is not None:
            current_request_id.reset(request_token)


@contextlib.contextmanager
def request_context(request_id: str) -> Iterator[None]:
    token = current_request_id.set(request_id)
    try:
        yield
    finally:
        current_request_id.reset(token)


class JsonFormatter(logging.Formatter):
    def __init__(self, component: str) -> None:
        super().__init__()
        self.component = component

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(),
            "level": record.levelname.lower(),
            "component": self.component,
            "logger": record.name,
            "message": record.getMessage(),
        }
        job_id = getattr(record, "job_id", None) or current_job_id.get()
        if job_id:
            entry["job_id"] = job_id
        request_id = getattr(record, "request_id", None) or current_request_id.get()
        if request_id:
            entry["request_id"] = request_id
        for key, value in vars(record).items():
            if key not in _STANDARD_ATTRS and key not in entry and not key.startswith("_"):
                entry[key] = value
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        # Masked on the way out, so no message, extra field or traceback can leak a URL's password.
        return mask_url(json.dumps(entry, default=str))


class TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        job_id = getattr(record, "job_id", None) or current_job_id.get()
        prefix = f"[{job_id}] " if job_id else ""
        record.msg = prefix + str(record.msg)
        return mask_url(super().format(record))


def configure_logging(component: str, fmt: str = "json", level: str = "INFO") -> None:
    """Route the root logger to stderr in the chosen format (idempotent)."""
    handler = logging.StreamHandler(sys.stderr)
    if fmt == "json":
        handler.setFormatter(JsonFormatter(component))
    else:
        handler.setFormatter(TextFormatter(f"%(asctime)s %(levelname)s {component} %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
