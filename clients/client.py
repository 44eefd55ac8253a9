"""Sync and async clients, after replicate-python: `client.jobs.create / get / list / cancel / wait`.

Both twins share everything but sending and sleeping (`_Core`): how requests are built, which
are retried (GETs on 429/503/network errors, honouring Retry-After; a create only with its
automatic Idempotency-Key), and how responses become models or `APIError`.
"""

from __future__ import annotations

import asyncio
import os
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

import httpx

from clients.errors import APIError, JobCanceled, JobFailed, JobTimeout
from clients.forests import Forests, ForestSolution
from clients.trajectories import (
    Models,
    Prediction,
    SceneLike,
    TrainedModel,
    json_request,
    scene_body,
    train_input,
)
from schemas.forests import ForestInfo
from schemas.jobs import Event, Job, JobList

DEFAULT_URL = "http://127.0.0.1:8000"
RETRY_STATUSES = frozenset({429, 502, 503, 504})
ProgressHook = Callable[[Job], None]


class _Core:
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
        """Seconds to wait before trying again, or None to stop (`response` None = network error)."""
        if not retryable or attempt >= self.max_retries:
            return None
        if response is not None and response.status_code not in RETRY_STATUSES:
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
    def outcome(job: Job) -> Job:
        if job.status == "failed":
            raise JobFailed(job)
        if job.status == "canceled":
            raise JobCanceled(job)
        return job


class Client:
    """Synchronous client. `Client(base_url, api_key=None, timeout=30)`; use as a context manager."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        timeout: float = 30.0,
        max_retries: int = 4,
        poll_interval: float | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self._core = _Core(base_url, api_key, timeout, max_retries, poll_interval)
        self._http = httpx.Client(
            base_url=self._core.base_url, timeout=timeout, transport=transport, headers=self._core.headers()
        )
        self.jobs = Jobs(self)
        self.forests = Forests(self)
        self.models = Models(self)

    def request(
        self, method: str, path: str, *, headers: dict[str, str] | None = None, **kwargs: Any
    ) -> httpx.Response:
        headers = headers or {}
        retryable, attempt = self._core.retryable(method, headers), 0
        while True:
            response, error = None, None
            try:
                response = self._http.request(method, path, headers=headers, **kwargs)
            except httpx.TransportError as exc:
                error = exc
            if (delay := self._core.retry_delay(attempt, retryable, response)) is None:
                return self._core.final(response, error)
            time.sleep(delay)
            attempt += 1

    def solve(
        self,
        job_type: str,
        input: dict[str, Any],
        timeout: float | None = None,
        **create: Any,
    ) -> dict[str, Any]:
        """Create a job and wait for it; the job's output, or JobFailed / JobCanceled / JobTimeout."""
        job = self.jobs.create(job_type, input, **create)
        return self.jobs.wait(job.id, timeout=timeout).output or {}

    def solve_forest(
        self,
        forest: str | ForestInfo,
        guards: int = 1,
        lumberjacks: int = 1,
        algorithm: str = "deepfp",
        timeout: float | None = None,
        deepfp: dict[str, Any] | None = None,
        **params: Any,
    ) -> ForestSolution:
        """Solve the forest game on an uploaded forest (`params`: guard_radius, chop_radius, ...;
        `deepfp`: DeepFP's settings such as {"games": 40000, "max_seconds": 240})."""
        forest_id = forest.id if isinstance(forest, ForestInfo) else forest
        request: dict[str, Any] = {
            "forest": forest_id,
            "guards": guards,
            "lumberjacks": lumberjacks,
            "algorithm": algorithm,
            "params": params,
        }
        if deepfp is not None:
            request["deepfp"] = deepfp
        job = self.jobs.create("forest.solve", request)
        finished = self.jobs.wait(job.id, timeout=timeout)
        solution = ForestSolution.model_validate({**(finished.output or {}), "job_id": job.id})
        solution._client = self
        return solution

    def predict(
        self, scene: SceneLike, model: str = "fqa-eth-ucy", horizon: int = 12, plot: bool = False
    ) -> Prediction | bytes:
        """Future positions of every agent in `scene` ({"agents": [...]}, {id: positions} or an
        [N, S, 2] array with NaN for unseen steps); `plot=True` returns the PNG instead."""
        body = {"model": model, "scene": scene_body(scene), "horizon": horizon}
        response = self.request(
            "POST", "/v1/predictions", params={"plot": 1} if plot else None, **json_request(body)
        )
        return response.content if plot else Prediction.model_validate_json(response.content)

    def predict_many(
        self, scenes: Sequence[SceneLike], model: str = "fqa-eth-ucy", horizon: int = 12
    ) -> Prediction:
        """Many scenes in one batched call (`.scenes[i].agents`)."""
        body = {"model": model, "scenes": [scene_body(scene) for scene in scenes], "horizon": horizon}
        response = self.request("POST", "/v1/predictions", **json_request(body))
        return Prediction.model_validate_json(response.content)

    def train(
        self,
        dataset: str = "fqa_ethucy",
        model: str = "fqa",
        name: str | None = None,
        timeout: float | None = None,
        **options: Any,
    ) -> TrainedModel:
        """Train a trajectory model as a `trajectory.train` job and wait; the model is then usable by
        `name` in `predict`. `options`: fold, data, model_options, seed, or any training setting
        (max_epochs, epoch_fraction, max_seconds, ...)."""
        job = self.jobs.create("trajectory.train", train_input(dataset, model, name, **options))
        finished = self.jobs.wait(job.id, timeout=timeout)
        return TrainedModel.model_validate({**(finished.output or {}), "job_id": job.id})

    def health(self) -> dict[str, Any]:
        return self.request("GET", "/v1/health").json()

    def job_types(self) -> list[dict[str, Any]]:
        return self.request("GET", "/v1/job-types").json()["data"]

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Jobs:
    def __init__(self, client: Client) -> None:
        self._client = client

    def create(
        self,
        job_type: str,
        input: dict[str, Any],
        metadata: dict[str, Any] | None = None,
        wait: float | None = None,
        idempotency_key: str | None = None,
    ) -> Job:
        """Queue a job. `wait` (<= 60 s) holds the request until it finishes; retries are safe."""
        core = self._client._core
        response = self._client.request(
            "POST",
            "/v1/jobs",
            json=core.create_body(job_type, input, metadata),
            headers=core.create_headers(wait, idempotency_key),
            timeout=core.timeout + (wait or 0),
        )
        return Job.model_validate(response.json())

    def get(self, job_id: str) -> Job:
        return Job.model_validate(self._client.request("GET", f"/v1/jobs/{job_id}").json())

    def list(
        self,
        status: str | None = None,
        type: str | None = None,
        limit: int = 20,
        cursor: str | None = None,
    ) -> JobList:
        params = {
            k: v
            for k, v in {"status": status, "type": type, "limit": limit, "cursor": cursor}.items()
            if v is not None
        }
        return JobList.model_validate(self._client.request("GET", "/v1/jobs", params=params).json())

    def cancel(self, job_id: str) -> Job:
        return Job.model_validate(self._client.request("POST", f"/v1/jobs/{job_id}/cancel").json())

    def delete(self, job_id: str) -> None:
        self._client.request("DELETE", f"/v1/jobs/{job_id}")

    def events(self, job_id: str, after: int = 0) -> list[Event]:
        response = self._client.request("GET", f"/v1/jobs/{job_id}/events", params={"after": after})
        return [Event.model_validate(event) for event in response.json()]

    def artifact(self, job_id: str, name: str) -> bytes:
        return self._client.request("GET", f"/v1/jobs/{job_id}/artifacts/{name}").content

    def wait(self, job_id: str, timeout: float | None = None, on_progress: ProgressHook | None = None) -> Job:
        """Poll until the job finishes; the succeeded job, or JobFailed / JobCanceled / JobTimeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            job = self.get(job_id)
            if on_progress is not None:
                on_progress(job)
            if job.finished:
                return self._client._core.outcome(job)
            if deadline is not None and time.monotonic() >= deadline:
                raise JobTimeout(job, timeout or 0.0)
            time.sleep(self._client._core.poll_interval)


class AsyncClient:
    """The asyncio twin of `Client`: the same methods, awaited."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        timeout: float = 30.0,
        max_retries: int = 4,
        poll_interval: float | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._core = _Core(base_url, api_key, timeout, max_retries, poll_interval)
        self._http = httpx.AsyncClient(
            base_url=self._core.base_url, timeout=timeout, transport=transport, headers=self._core.headers()
        )
        self.jobs = AsyncJobs(self)

    async def request(
        self, method: str, path: str, *, headers: dict[str, str] | None = None, **kwargs: Any
    ) -> httpx.Response:
        headers = headers or {}
        retryable, attempt = self._core.retryable(method, headers), 0
        while True:
            response, error = None, None
            try:
                response = await self._http.request(method, path, headers=headers, **kwargs)
            except httpx.TransportError as exc:
                error = exc
            if (delay := self._core.retry_delay(attempt, retryable, response)) is None:
                return self._core.final(response, error)
            await asyncio.sleep(delay)
            attempt += 1

    async def solve(
        self,
        job_type: str,
        input: dict[str, Any],
        timeout: float | None = None,
        **create: Any,
    ) -> dict[str, Any]:
        job = await self.jobs.create(job_type, input, **create)
        return (await self.jobs.wait(job.id, timeout=timeout)).output or {}

    async def predict(self, scene: SceneLike, model: str = "fqa-eth-ucy", horizon: int = 12) -> Prediction:
        body = {"model": model, "scene": scene_body(scene), "horizon": horizon}
        response = await self.request("POST", "/v1/predictions", **json_request(body))
        return Prediction.model_validate_json(response.content)

    async def train(
        self,
        dataset: str = "fqa_ethucy",
        model: str = "fqa",
        name: str | None = None,
        timeout: float | None = None,
        **options: Any,
    ) -> TrainedModel:
        job = await self.jobs.create("trajectory.train", train_input(dataset, model, name, **options))
        finished = await self.jobs.wait(job.id, timeout=timeout)
        return TrainedModel.model_validate({**(finished.output or {}), "job_id": job.id})

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()


class AsyncJobs:
    def __init__(self, client: AsyncClient) -> None:
        self._client = client

    async def create(
        self,
        job_type: str,
        input: dict[str, Any],
        metadata: dict[str, Any] | None = None,
        wait: float | None = None,
        idempotency_key: str | None = None,
    ) -> Job:
        core = self._client._core
        response = await self._client.request(
            "POST",
            "/v1/jobs",
            json=core.create_body(job_type, input, metadata),
            headers=core.create_headers(wait, idempotency_key),
            timeout=core.timeout + (wait or 0),
        )
        return Job.model_validate(response.json())

    async def get(self, job_id: str) -> Job:
        return Job.model_validate((await self._client.request("GET", f"/v1/jobs/{job_id}")).json())

    async def list(
        self,
        status: str | None = None,
        type: str | None = None,
        limit: int = 20,
        cursor: str | None = None,
    ) -> JobList:
        params = {
            k: v
            for k, v in {"status": status, "type": type, "limit": limit, "cursor": cursor}.items()
            if v is not None
        }
        return JobList.model_validate((await self._client.request("GET", "/v1/jobs", params=params)).json())

    async def cancel(self, job_id: str) -> Job:
        return Job.model_validate((await self._client.request("POST", f"/v1/jobs/{job_id}/cancel")).json())

    async def delete(self, job_id: str) -> None:
        await self._client.request("DELETE", f"/v1/jobs/{job_id}")

    async def events(self, job_id: str, after: int = 0) -> list[Event]:
        response = await self._client.request("GET", f"/v1/jobs/{job_id}/events", params={"after": after})
        return [Event.model_validate(event) for event in response.json()]

    async def wait(
        self, job_id: str, timeout: float | None = None, on_progress: ProgressHook | None = None
    ) -> Job:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            job = await self.get(job_id)
            if on_progress is not None:
                on_progress(job)
            if job.finished:
                return self._client._core.outcome(job)
            if deadline is not None and time.monotonic() >= deadline:
                raise JobTimeout(job, timeout or 0.0)
            await asyncio.sleep(self._client._core.poll_interval)
