"""`AsyncClient` and `AsyncJobs`, after replicate-python: `client.jobs.create / get / list / cancel / wait`.

Only sending, awaiting and sleeping happen here; how requests are built, which are retried and how
responses become models or `APIError` is `clients._wire` (`ClientCore`), shared by both twins.
"""

from __future__ import annotations

import asyncio
import builtins
import time
from collections.abc import Sequence
from typing import Any, Literal, overload

import httpx

from clients._async.coverage import AsyncCoverageEvaluation, AsyncCoverageSolution
from clients._async.forests import AsyncForests, AsyncForestSolution
from clients._async.trajectories import AsyncModels
from clients._wire.core import ClientCore, ProgressHook
from clients._wire.coverage import ForestLike, StrategyLike, evaluate_coverage_input, solve_coverage_input
from clients._wire.forests import solve_input
from clients._wire.trajectories import (
    Prediction,
    SceneLike,
    TrainedModel,
    json_request,
    scene_body,
    train_input,
)
from clients.errors import JobTimeout
from schemas.forests import ForestInfo
from schemas.jobs import Event, Job, JobList


class AsyncClient:
    """Asynchronous client. `AsyncClient(base_url, api_key=None, timeout=30)`; use in `async with`."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        timeout: float = 30.0,
        max_retries: int = 4,
        poll_interval: float | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._core = ClientCore(base_url, api_key, timeout, max_retries, poll_interval)
        self._http = httpx.AsyncClient(
            base_url=self._core.base_url, timeout=timeout, transport=transport, headers=self._core.headers()
        )
        self.jobs = AsyncJobs(self)
        self.forests = AsyncForests(self)
        self.models = AsyncModels(self)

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
        """Create a job and wait for it; the job's output, or JobFailed / JobCanceled / JobTimeout."""
        job = await self.jobs.create(job_type, input, **create)
        finished = await self.jobs.wait(job.id, timeout=timeout)
        return finished.output or {}

    async def solve_forest(
        self,
        forest: str | ForestInfo,
        guards: int = 1,
        lumberjacks: int = 1,
        algorithm: str = "deepfp",
        timeout: float | None = None,
        deepfp: dict[str, Any] | None = None,
        double_oracle: dict[str, Any] | None = None,
        policy_gradient: dict[str, Any] | None = None,
        model: str | None = None,
        refine: dict[str, Any] | None = None,
        symmetries: int | None = None,
        **params: Any,
    ) -> AsyncForestSolution:
        """Solve the forest game on an uploaded forest (`params`: guard_radius, chop_radius, ...;
        `deepfp`: DeepFP's settings such as {"games": 40000, "max_seconds": 240};
        `double_oracle`: the double oracle's, such as {"tolerance": 0.01, "max_seconds": 60};
        `policy_gradient`: OptGradFP's and its baselines', such as {"episodes": 400, "policy": "cnn"};
        `model` with algorithm "policy": a trained forest policy's name, which answers at once;
        `refine` with it: descent steps on this forest from its answer, such as {"steps": 200};
        `symmetries` with it: how many symmetric views of the forest it answers for, 1, 2, 4 or 8,
        the default)."""
        request = solve_input(
            forest,
            guards,
            lumberjacks,
            algorithm,
            deepfp,
            params,
            double_oracle,
            policy_gradient,
            model,
            refine,
            symmetries,
        )
        job = await self.jobs.create("forest.solve", request)
        finished = await self.jobs.wait(job.id, timeout=timeout)
        solution = AsyncForestSolution.model_validate({**(finished.output or {}), "job_id": job.id})
        solution._client = self
        return solution

    async def train_policy(
        self,
        guards: int = 1,
        lumberjacks: int = 1,
        name: str | None = None,
        forests: dict[str, Any] | None = None,
        training: dict[str, Any] | None = None,
        init_model: str | None = None,
        timeout: float | None = None,
        **params: Any,
    ) -> dict[str, Any]:
        """Train a defender policy over many forests as a `policy.train` job and wait; it is then
        usable as `solve_forest(..., algorithm="policy", model=name)`. `forests`: such as
        {"generated": 200, "uploaded": [forest_id], "validation_uploaded": [held_out_id]};
        `training`: such as {"episodes": 2000, "max_seconds": 1800}; `init_model`: a policy to go
        on training (e.g. "forest-policy-m1" on your own forests); `params`: the game's constants
        (guard_radius, ambush_penalty, ...)."""
        request: dict[str, Any] = {"guards": guards, "lumberjacks": lumberjacks, "params": params}
        for field, value in (
            ("name", name),
            ("forests", forests),
            ("training", training),
            ("init_model", init_model),
        ):
            if value is not None:
                request[field] = value
        return await self.solve("policy.train", request, timeout=timeout)

    async def solve_coverage(
        self,
        forest: ForestLike,
        mode: str = "surveillance",
        drones: int = 1,
        lumberjacks: int | None = None,
        algorithm: str | None = None,
        timeout: float | None = None,
        budget: dict[str, Any] | None = None,
        params: dict[str, Any] | None = None,
        **options: Any,
    ) -> AsyncCoverageSolution:
        """Solve a drone coverage game (`coverage.solve`) and wait. `forest`: an uploaded forest (or its
        id) or {"boundary": ring | GeoJSON, "density": {...}}; `budget`: {"iterations", "max_seconds",
        ...}; `params`: game constants; `options`: best_response, population, reward_model, method,
        bins, samples, seed."""
        request = solve_coverage_input(forest, mode, drones, lumberjacks, algorithm, budget, params, options)
        job = await self.jobs.create("coverage.solve", request)
        finished = await self.jobs.wait(job.id, timeout=timeout)
        solution = AsyncCoverageSolution.model_validate({**(finished.output or {}), "job_id": job.id})
        solution._client = self
        return solution

    async def evaluate_coverage(
        self,
        forest: ForestLike,
        defender: StrategyLike,
        mode: str = "surveillance",
        attacker: StrategyLike | None = None,
        timeout: float | None = None,
        **options: Any,
    ) -> AsyncCoverageEvaluation:
        """Score drone samples on a coverage forest (`coverage.evaluate`) and wait; `defender` and
        `attacker` as a solve's strategy, {"samples": ..., "coordinates"?} or the samples alone.
        `options`: lumberjacks, method, params, bins, seed."""
        request = evaluate_coverage_input(forest, defender, mode, attacker, options)
        job = await self.jobs.create("coverage.evaluate", request)
        finished = await self.jobs.wait(job.id, timeout=timeout)
        evaluation = AsyncCoverageEvaluation.model_validate({**(finished.output or {}), "job_id": job.id})
        evaluation._client = self
        return evaluation

    # The overloads let a type checker see a `Prediction` without plot and PNG bytes with plot=True.
    @overload
    async def predict(
        self,
        scene: SceneLike,
        model: str = ...,
        horizon: int = ...,
        plot: Literal[False] = ...,
        *,
        decisions: bool = ...,
    ) -> Prediction: ...

    @overload
    async def predict(
        self, scene: SceneLike, model: str = ..., horizon: int = ..., *, plot: Literal[True]
    ) -> bytes: ...

    @overload
    async def predict(
        self,
        scene: SceneLike,
        model: str = ...,
        horizon: int = ...,
        plot: bool = ...,
        *,
        decisions: bool = ...,
    ) -> Prediction | bytes: ...

    async def predict(
        self,
        scene: SceneLike,
        model: str = "fqa-eth-ucy",
        horizon: int = 12,
        plot: bool = False,
        *,
        decisions: bool = False,
    ) -> Prediction | bytes:
        """Future positions of every agent in `scene` ({"agents": [...]}, {id: positions} or an
        [N, S, 2] array with NaN for unseen steps); `plot=True` returns the PNG instead;
        `decisions=True` (FQA models) also returns each ordered pair's fuzzy decisions per step
        (`.decisions`)."""
        body: dict[str, Any] = {"model": model, "scene": scene_body(scene), "horizon": horizon}
        if decisions:
            body["decisions"] = True
        response = await self.request(
            "POST", "/v1/predictions", params={"plot": 1} if plot else None, **json_request(body)
        )
        return response.content if plot else Prediction.model_validate_json(response.content)

    async def predict_many(
        self, scenes: Sequence[SceneLike], model: str = "fqa-eth-ucy", horizon: int = 12
    ) -> Prediction:
        """Many scenes in one batched call (`.scenes[i].agents`)."""
        body = {"model": model, "scenes": [scene_body(scene) for scene in scenes], "horizon": horizon}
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
        """Train a trajectory model as a `trajectory.train` job and wait; the model is then usable by
        `name` in `predict`. `options`: fold, data, model_options, seed, or any training setting
        (max_epochs, epoch_fraction, max_seconds, ...)."""
        job = await self.jobs.create("trajectory.train", train_input(dataset, model, name, **options))
        finished = await self.jobs.wait(job.id, timeout=timeout)
        return TrainedModel.model_validate({**(finished.output or {}), "job_id": job.id})

    async def health(self) -> dict[str, Any]:
        response = await self.request("GET", "/v1/health")
        return response.json()

    async def job_types(self) -> list[dict[str, Any]]:
        response = await self.request("GET", "/v1/job-types")
        return response.json()["data"]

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
        """Queue a job. `wait` (<= 60 s) holds the request until it finishes; retries are safe."""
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
        response = await self._client.request("GET", f"/v1/jobs/{job_id}")
        return Job.model_validate(response.json())

    async def list(
        self,
        status: str | None = None,
        type: str | None = None,
        limit: int = 20,
        cursor: str | None = None,
    ) -> JobList:
        params = self._client._core.list_params(status, type, limit, cursor)
        response = await self._client.request("GET", "/v1/jobs", params=params)
        return JobList.model_validate(response.json())

    async def cancel(self, job_id: str) -> Job:
        response = await self._client.request("POST", f"/v1/jobs/{job_id}/cancel")
        return Job.model_validate(response.json())

    async def delete(self, job_id: str) -> None:
        await self._client.request("DELETE", f"/v1/jobs/{job_id}")

    async def events(self, job_id: str, after: int = 0) -> builtins.list[Event]:
        response = await self._client.request("GET", f"/v1/jobs/{job_id}/events", params={"after": after})
        return [Event.model_validate(event) for event in response.json()]

    async def artifact(self, job_id: str, name: str) -> bytes:
        response = await self._client.request("GET", f"/v1/jobs/{job_id}/artifacts/{name}")
        return response.content

    async def wait(
        self, job_id: str, timeout: float | None = None, on_progress: ProgressHook | None = None
    ) -> Job:
        """Poll until the job finishes; the succeeded job, or JobFailed / JobCanceled / JobTimeout."""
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
