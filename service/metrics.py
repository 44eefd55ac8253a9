"""`/metrics` in Prometheus' text format (version 0.0.4), written by hand: a few counters and
histograms kept in this API process, and gauges read from Redis at scrape time, so every API process
reports the same queues, workers and outcomes.

Per process (label `process`: its pid, so two uvicorn processes behind one port are two series):
requests by route template, method and status (429s and 503s among them) with their latency, and
predictions' model time and scenes per request. From Redis: each queue's depth per priority list,
running jobs, finished jobs by type and status (counted by the job store's scripts as jobs end),
workers' and predictors' heartbeat ages and the prediction queue's depth.
"""

from __future__ import annotations

import os
import time
from bisect import bisect_left
from collections import defaultdict
from collections.abc import Iterable, Sequence

import redis.asyncio as aioredis
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from core import jobstore as js
from core import modelstore
from core.celery_app import QUEUES

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
SCENE_BUCKETS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)
PROCESS = str(os.getpid())


class Histogram:
    def __init__(self, buckets: tuple[float, ...]) -> None:
        self.buckets = buckets
        self.counts = [0] * (len(buckets) + 1)  # the last: above every bucket
        self.total = 0.0

    def observe(self, value: float) -> None:
        self.counts[bisect_left(self.buckets, value)] += 1
        self.total += value

    def lines(self, name: str, labels: str) -> Iterable[str]:
        cumulative = 0
        for bound, count in zip((*self.buckets, float("inf")), self.counts, strict=True):
            cumulative += count
            edge = "+Inf" if bound == float("inf") else f"{bound:g}"
            yield f'{name}_bucket{{{labels},le="{edge}"}} {cumulative}'
        yield f"{name}_sum{{{labels}}} {self.total:.6f}"
        yield f"{name}_count{{{labels}}} {cumulative}"


class Registry:
    """This process's counters and histograms."""

    def __init__(self) -> None:
        self.requests: defaultdict[tuple[str, str, int], int] = defaultdict(int)
        self.latency: dict[str, Histogram] = {}
        self.prediction_seconds = Histogram(LATENCY_BUCKETS)
        self.prediction_scenes = Histogram(SCENE_BUCKETS)

    def request(self, route: str, method: str, status: int, seconds: float) -> None:
        self.requests[(route, method, status)] += 1
        self.latency.setdefault(route, Histogram(LATENCY_BUCKETS)).observe(seconds)

    def prediction(self, model_seconds: float, scenes: int) -> None:
        self.prediction_seconds.observe(model_seconds)
        self.prediction_scenes.observe(scenes)

    def lines(self) -> Iterable[str]:
        process = f'process="{PROCESS}"'
        yield "# HELP interplay_http_requests_total Requests answered by this API process."
        yield "# TYPE interplay_http_requests_total counter"
        for (route, method, status), count in sorted(self.requests.items()):
            labels = f'{process},route="{route}",method="{method}",status="{status}"'
            yield f"interplay_http_requests_total{{{labels}}} {count}"
        yield "# HELP interplay_http_request_duration_seconds Time to the response's last byte, by route."
        yield "# TYPE interplay_http_request_duration_seconds histogram"
        for route, histogram in sorted(self.latency.items()):
            yield from histogram.lines(
                "interplay_http_request_duration_seconds", f'{process},route="{route}"'
            )
        yield "# HELP interplay_prediction_model_seconds A predictor's model time per request."
        yield "# TYPE interplay_prediction_model_seconds histogram"
        yield from self.prediction_seconds.lines("interplay_prediction_model_seconds", process)
        yield "# HELP interplay_prediction_scenes Scenes per prediction request (its batch size)."
        yield "# TYPE interplay_prediction_scenes histogram"
        yield from self.prediction_scenes.lines("interplay_prediction_scenes", process)


REGISTRY = Registry()


class MetricsMiddleware:
    """Counts every HTTP request by its route's template (the path of an unmatched one is not a
    label: `unmatched`), method and status, and times it to the response's end. A request refused
    before routing (401, 413, 429 from the middleware) is matched against `routes` for its label."""

    def __init__(self, app: ASGIApp, routes: Sequence[BaseRoute] = ()) -> None:
        self.app = app
        self.routes = routes

    def template(self, scope: Scope) -> str:
        route = scope.get("route") or _matching(self.routes, scope)
        return getattr(route, "path", None) or "unmatched"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def sending(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, sending)
        finally:
            REGISTRY.request(self.template(scope), scope["method"], status, time.perf_counter() - started)


def _matching(routes: Sequence[BaseRoute], scope: Scope) -> BaseRoute | None:
    """The route that would serve `scope`, looking into included routers (FastAPI's wrappers)."""
    for route in routes:
        match, child = route.matches(scope)
        if match != Match.FULL:
            continue
        included = getattr(route, "original_router", None)
        if included is None:
            return route
        return _matching(included.routes, {**scope, **child})
    return None


async def render(client: aioredis.Redis) -> str:
    """Every metric, this process's and the shared ones from Redis, as one exposition."""
    now = time.time()
    lists = [
        (workload, priority, name)
        for workload, queue in QUEUES.items()
        for priority, name in [("0", queue), *zip(("3", "6", "9"), js.priority_queues(queue), strict=True)]
    ]
    async with client.pipeline(transaction=False) as pipe:
        for _, _, name in lists:
            pipe.llen(name)
        pipe.scard(js.RUNNING_KEY)
        pipe.hgetall(js.FINISHED_KEY)
        pipe.zrange(js.WORKERS_KEY, 0, -1, withscores=True)
        pipe.zrange(modelstore.PREDICTORS_KEY, 0, -1, withscores=True)
        pipe.llen(modelstore.PREDICT_QUEUE)
        results = await pipe.execute()
    depths, (running, finished, workers, predictors, predict_depth) = (
        results[: len(lists)],
        results[len(lists) :],
    )
    out = list(REGISTRY.lines())
    out += [
        "# HELP interplay_queue_depth Jobs waiting, by workload and priority list.",
        "# TYPE interplay_queue_depth gauge",
    ]
    out += [
        f'interplay_queue_depth{{queue="{workload}",priority="{priority}"}} {depth}'
        for (workload, priority, _), depth in zip(lists, depths, strict=True)
    ]
    out += [
        "# HELP interplay_jobs_running Jobs running or being canceled.",
        "# TYPE interplay_jobs_running gauge",
        f"interplay_jobs_running {running}",
    ]
    out += [
        "# HELP interplay_jobs_finished_total Jobs ended, by type and status.",
        "# TYPE interplay_jobs_finished_total counter",
    ]
    for key, count in sorted(finished.items()):
        job_type, _, status = key.decode().rpartition(":")
        out.append(f'interplay_jobs_finished_total{{type="{job_type}",status="{status}"}} {int(count)}')
    for name, members, what in (("worker", workers, "Celery worker"), ("predictor", predictors, "predictor")):
        out += [
            f"# HELP interplay_{name}_heartbeat_age_seconds Seconds since each {what}'s last heartbeat.",
            f"# TYPE interplay_{name}_heartbeat_age_seconds gauge",
        ]
        out += [
            f'interplay_{name}_heartbeat_age_seconds{{{name}="{member.decode()}"}} {max(0.0, now - beat):.3f}'
            for member, beat in members
        ]
    out += [
        "# HELP interplay_prediction_queue_depth Prediction requests waiting for a predictor.",
        "# TYPE interplay_prediction_queue_depth gauge",
        f"interplay_prediction_queue_depth {predict_depth}",
    ]
    return "\n".join(out) + "\n"
