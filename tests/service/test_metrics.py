"""/metrics: Prometheus' text format with numbers that match what was done, on a real stack."""

from __future__ import annotations

import re

import httpx

from tests.stack import Stack

SAMPLE = re.compile(r"^([a-z_]+)(?:\{([^}]*)\})? (-?[0-9.e+]+|\+Inf)$")


def scrape(stack: Stack) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    """Every sample as (name, labels) -> value; every line must be a comment or a valid sample."""
    response = httpx.get(f"{stack.url}/metrics", timeout=10)
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain; version=0.0.4")
    samples = {}
    for line in response.text.splitlines():
        if line.startswith("# HELP ") or line.startswith("# TYPE "):
            continue
        match = SAMPLE.match(line)
        assert match, f"not a sample: {line!r}"
        labels = frozenset(re.findall(r'([a-z_]+)="([^"]*)"', match[2] or ""))
        samples[(match[1], labels)] = float(match[3])
    return samples


def value(samples: dict, name: str, **labels: str) -> float:
    """The sum over the samples of `name` whose labels include `labels` (e.g. over processes)."""
    wanted = set(labels.items())
    return sum(v for (n, found), v in samples.items() if n == name and wanted <= found)


def test_metrics_count_requests_queues_outcomes_and_heartbeats(make_stack) -> None:  # type: ignore[no-untyped-def]
    stack: Stack = make_stack(env={"INTERPLAY_SUBMIT_RATE": "0.01", "INTERPLAY_SUBMIT_BURST": "3"})
    stack.start(workers=1)
    before = scrape(stack)
    rps = {"type": "matrix.solve", "input": {"payoff": [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]}}
    done = httpx.post(f"{stack.url}/v1/jobs", json=rps, headers={"Prefer": "wait=30"}, timeout=40)
    assert done.json()["status"] == "succeeded"
    # the worker gone: a training and a solve wait in their queues
    for worker in stack.workers:  # a warm shutdown: it leaves the registry
        worker.terminate()
        worker.wait(30)
    training = {"dataset": "charges", "model": "gsage", "synthetic_scenes": 40}
    assert (
        httpx.post(f"{stack.url}/v1/jobs", json={"type": "trajectory.train", "input": training}).status_code
        == 202
    )
    assert httpx.post(f"{stack.url}/v1/jobs", json=rps).status_code == 202
    refused = httpx.post(f"{stack.url}/v1/jobs", json=rps)  # the fourth in a burst of three
    assert refused.status_code == 429
    after = scrape(stack)
    route = {"route": "/v1/jobs", "method": "POST"}
    assert (
        value(after, "interplay_http_requests_total", **route, status="202")
        - value(before, "interplay_http_requests_total", **route, status="202")
        == 2
    )
    assert value(after, "interplay_http_requests_total", **route, status="429") == 1
    assert value(after, "interplay_http_requests_total", **route, status="200") >= 1  # the waited one
    assert value(after, "interplay_http_request_duration_seconds_count", route="/v1/jobs") >= 4
    assert value(after, "interplay_queue_depth", queue="train") == 1
    assert value(after, "interplay_queue_depth", queue="solve") == 1
    assert value(after, "interplay_jobs_finished_total", type="matrix.solve", status="succeeded") == 1
    assert value(after, "interplay_jobs_running") == 0
    beating = [v for (name, _), v in before.items() if name == "interplay_worker_heartbeat_age_seconds"]
    assert len(beating) == 1 and 0 <= beating[0] < 5
    assert not [name for name, _ in after if name == "interplay_worker_heartbeat_age_seconds"]  # it left


def test_a_jobs_request_id_follows_it_into_its_workers_log(make_stack) -> None:  # type: ignore[no-untyped-def]
    import json

    stack: Stack = make_stack(env={"INTERPLAY_LOG_LEVEL": "INFO"})
    stack.start(workers=1)
    rps = {"type": "matrix.solve", "input": {"payoff": [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]}}
    headers = {"Prefer": "wait=30", "X-Request-ID": "trace-4242"}
    answer = httpx.post(f"{stack.url}/v1/jobs", json=rps, headers=headers, timeout=40)
    assert answer.status_code == 200 and answer.headers["x-request-id"] == "trace-4242"
    job_id = answer.json()["id"]
    lines = [
        json.loads(line)
        for path in stack.log_dir.glob("*.log")
        for line in path.read_text().splitlines()
        if line.startswith("{") and job_id in line
    ]
    by_component = {entry["component"] for entry in lines}
    assert {"api", "worker"} <= by_component, by_component
    assert all(entry.get("request_id") == "trace-4242" for entry in lines if entry.get("job_id") == job_id)
