"""`ClientCore`: a client's settings and the rules both twins follow, without sending anything.

How requests are built, which are retried (GETs on 429/502/503/504 and network errors, honouring
Retry-After; a create only with its automatic Idempotency-Key), and how responses become models
or `APIError`.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from typing import Any

import httpx

from clients.errors import APIError, JobCanceled, JobFailed
from schemas.jobs import Job

DEFAULT_URL = "http://127.0.0.1:8000"
RETRY_STATUSES = frozenset({429, 502, 503, 504})
ProgressHook = Callable[[Job], None]
"""Called with the job at every poll of `jobs.wait` (a plain function in both twins)."""


class ClientCore:
    def __init__(
        self,
        base_url: str | None,
        api_key: str | None,
        timeout: float,
        max_retries: int,
        poll_interval: float | None,
    ) -> None:
        self.base_url = (base_url or os.environ.get("INTERPLAY_URL") or DEFAULT_URL).rstrip("/")
        self.api_key = api_key if api_key is not None else os.environ.get("INTERPLAY_API_KEY")
        self.timeout = timeout
        self.max_retries = max_retries
        self.poll_interval = (
            poll_interval
            if poll_interval is not None
            else float(os.environ.get("INTERPLAY_POLL_INTERVAL", "0.5"))
        )

    def headers(self) -> dict[str, str]:
        headers = {"User-Agent": "interplay-python/0.1", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        return headers

    @staticmethod
    def retryable(method: str, headers: dict[str, str]) -> bool:
        return method in ("GET", "HEAD") or "Idempotency-Key" in headers

    def backoff(self, attempt: int, response: httpx.Response | None) -> float:
        if response is not None and (after := response.headers.get("Retry-After", "")).isdigit():
            return min(float(after), 30.0)
        return min(0.25 * 2**attempt, 8.0)

    def retry_delay(self, attempt: int, retryable: bool, response: httpx.Response | None) -> float | None:
        """Seconds to wait before trying again, or None to stop (`response` None = network error).

        A 429 with `Retry-After` is retried whatever the method: the service answers it before
        writing anything, and says when to come back. One without (a storage quota) is not: only
        deleting something frees it.
        """
        refused = response is not None and response.status_code == 429 and "Retry-After" in response.headers
        if not (retryable or refused) or attempt >= self.max_retries:
            return None
        if response is not None and response.status_code not in RETRY_STATUSES:
            return None
        if response is not None and response.status_code == 429 and not refused:
            return None
        return self.backoff(attempt, response)

    def final(self, response: httpx.Response | None, error: httpx.TransportError | None) -> httpx.Response:
        if error is not None:
            raise error
        assert response is not None
        return self.result(response)

    @staticmethod
    def result(response: httpx.Response) -> httpx.Response:
        if response.status_code >= 400:
            raise APIError.from_response(response)
        return response

    @staticmethod
    def create_body(job_type: str, input_: dict[str, Any], metadata: dict[str, Any] | None) -> dict[str, Any]:
        body: dict[str, Any] = {"type": job_type, "input": input_}
        if metadata is not None:
            body["metadata"] = metadata
        return body

    @staticmethod
    def create_headers(wait: float | None, idempotency_key: str | None) -> dict[str, str]:
        headers = {"Idempotency-Key": idempotency_key or str(uuid.uuid4())}
        if wait:
            headers["Prefer"] = f"wait={wait:g}"
        return headers

    @staticmethod
    def list_params(status: str | None, type_: str | None, limit: int, cursor: str | None) -> dict[str, Any]:
        given = {"status": status, "type": type_, "limit": limit, "cursor": cursor}
        return {key: value for key, value in given.items() if value is not None}

    @staticmethod
    def outcome(job: Job) -> Job:
        if job.status == "failed":
            raise JobFailed(job)
        if job.status == "canceled":
            raise JobCanceled(job)
        return job
