"""The jobs API over real HTTP, against a real Redis and a real worker process."""

from __future__ import annotations

import json
import time
import uuid

import httpx
import numpy as np
import pytest

from clients import Client
from tests.stack import Stack

RPS = [[0, -1, 1], [1, 0, -1], [-1, 1, 0]]


def post_job(stack: Stack, body: dict, **headers: str) -> httpx.Response:
    return httpx.post(f"{stack.url}/v1/jobs", json=body, headers=headers, timeout=70)


def test_rps_solves_through_the_api_with_prefer_wait(stack: Stack) -> None:
    response = post_job(stack, {"type": "matrix.solve", "input": {"payoff": RPS}}, Prefer="wait=30")
    assert response.status_code == 200
    job = response.json()
    assert job["status"] == "succeeded"
    assert job["attempt"] == 1
    assert response.headers["Location"] == f"/v1/jobs/{job['id']}"
    output = job["output"]
    assert output["row_strategy"] == pytest.approx([1 / 3] * 3, abs=1e-6)
    assert output["column_strategy"] == pytest.approx([1 / 3] * 3, abs=1e-6)
    assert abs(output["value"]) <= 1e-6
    assert output["duality_gap"] <= 1e-6


def test_create_without_wait_answers_202_and_the_job_completes(stack: Stack, client: Client) -> None:
    response = post_job(
        stack, {"type": "matrix.solve", "input": {"payoff": RPS, "algorithm": "fictitious_play"}}
    )
    assert response.status_code == 202
    assert response.json()["status"] in ("queued", "running", "succeeded")
    job = client.jobs.wait(response.json()["id"], timeout=60)
    assert job.output["duality_gap"] < 0.01
    assert job.started_at is not None and job.completed_at >= job.started_at >= job.created_at


def test_random_zero_sum_game_value_matches_nashpy(client: Client) -> None:
    import nashpy

    payoff = np.random.default_rng(42).normal(size=(20, 15))
    output = client.solve("matrix.solve", {"payoff": payoff.tolist()}, timeout=60)
    row, column = nashpy.Game(payoff).linear_program()
    assert output["value"] == pytest.approx(float(row @ payoff @ column), abs=1e-6)


def test_optgradfp_solves_a_matrix_game_through_the_api(client: Client) -> None:
    payoff = [[1.0, 2.0], [0.0, 0.5]]  # row 0 dominates; against it, column 0 is best: value 1
    request = {"payoff": payoff, "algorithm": "optgradfp", "episodes": 500}
    output = client.solve("matrix.solve", request, timeout=60)
    assert output["algorithm"] == "optgradfp" and output["iterations"] == 500
    assert output["row_strategy"][0] > 0.9 and output["column_strategy"][0] > 0.9
    assert sum(output["average_row_strategy"]) == pytest.approx(1.0)
    assert output["value"] == pytest.approx(1.0, abs=0.2)
    gap = output["row_exploitability"] + output["column_exploitability"]
    assert output["duality_gap"] == pytest.approx(gap)
    assert {"obu", "reward_defender"} <= set(output["convergence"][-1]["metrics"])


def test_continuous_solve_reports_distance_and_curve(client: Client) -> None:
    output = client.solve("continuous.solve", {"game": "cournot", "params": {"a": 4, "c": 1}}, timeout=60)
    assert output["analytic_equilibrium"] == pytest.approx([1.0, 1.0])
    assert output["equilibrium"] == pytest.approx([1.0, 1.0], abs=1e-3)
    assert output["distance"] < 1e-3
    assert len(output["convergence"]) > 10


def test_prefer_wait_returns_202_when_the_job_is_not_done(stack: Stack) -> None:
    started = time.monotonic()
    response = post_job(stack, {"type": "debug.sleep", "input": {"seconds": 5}}, Prefer="wait=1")
    assert response.status_code == 202
    assert 0.9 < time.monotonic() - started < 4
    httpx.post(f"{stack.url}/v1/jobs/{response.json()['id']}/cancel")


def test_idempotency_key_returns_the_same_job(stack: Stack) -> None:
    key = str(uuid.uuid4())
    body = {"type": "matrix.solve", "input": {"payoff": RPS}}
    first = post_job(stack, body, **{"Idempotency-Key": key})
    second = post_job(stack, body, **{"Idempotency-Key": key})
    assert first.json()["id"] == second.json()["id"]
    other = post_job(
        stack, {"type": "matrix.solve", "input": {"payoff": [[1.0]]}}, **{"Idempotency-Key": key}
    )
    assert other.status_code == 422
    assert other.json()["code"] == "idempotency_key_reused"


def test_an_idempotent_retry_may_reserialise_the_same_body(stack: Stack) -> None:
    """Key order, spacing and 1 for 1.0 are the same request (the hash is of the validated input)."""
    key = str(uuid.uuid4())
    texts = [
        '{"type": "matrix.solve", "input": {"payoff": [[1, 2], [3, 4]], "algorithm": "lp"}}',
        '{"input":{"algorithm":"lp","payoff":[[1.0,2.0],[3.0,4.0]]},"type":"matrix.solve"}',
    ]
    ids = []
    for text in texts:
        response = httpx.post(
            f"{stack.url}/v1/jobs",
            content=text,
            headers={"Content-Type": "application/json", "Idempotency-Key": key},
        )
        assert response.status_code in (200, 202), response.text
        ids.append(response.json()["id"])
    assert ids[0] == ids[1]


def test_list_paginates_with_cursor_and_filters(stack: Stack, client: Client) -> None:
    tag = str(uuid.uuid4())
    ids = [
        client.jobs.create("matrix.solve", {"payoff": [[float(i)]]}, metadata={"tag": tag}).id
        for i in range(7)
    ]
    for job_id in ids:
        client.jobs.wait(job_id, timeout=60)
    seen: list[str] = []
    cursor = None
    while True:
        page = client.jobs.list(type="matrix.solve", status="succeeded", limit=3, cursor=cursor)
        assert len(page.data) <= 3
        seen.extend(job.id for job in page.data)
        cursor = page.next_cursor
        if cursor is None:
            break
    assert len(seen) == len(set(seen))  # no job twice across pages
    ours = [job_id for job_id in seen if job_id in ids]
    assert ours == list(reversed(ids))  # newest first


def test_events_record_the_lifecycle_in_order(stack: Stack, client: Client) -> None:
    job = client.jobs.create("debug.sleep", {"seconds": 2.5, "steps": 50})
    client.jobs.wait(job.id, timeout=60)
    events = client.jobs.events(job.id)
    kinds = [event.type for event in events]
    assert kinds[0] == "created" and kinds[1] == "started" and kinds[-1] == "succeeded"
    assert "progress" in kinds
    assert [event.seq for event in events] == list(range(1, len(events) + 1))
    later = client.jobs.events(job.id, after=2)
    assert [event.seq for event in later] == list(range(3, len(events) + 1))


def test_cancel_a_queued_job_is_immediate(stack: Stack, client: Client) -> None:
    blockers = [client.jobs.create("debug.sleep", {"seconds": 3, "steps": 30}) for _ in range(2)]
    queued = client.jobs.create("debug.sleep", {"seconds": 3})
    canceled = client.jobs.cancel(queued.id)
    assert canceled.status == "canceled"
    for blocker in blockers:
        client.jobs.cancel(blocker.id)
    time.sleep(0.5)
    assert client.jobs.get(queued.id).attempt == 0  # it never ran


def test_delete_only_once_finished(stack: Stack, client: Client) -> None:
    running = client.jobs.create("debug.sleep", {"seconds": 10, "steps": 100})
    response = httpx.delete(f"{stack.url}/v1/jobs/{running.id}")
    assert response.status_code == 409
    assert response.headers["content-type"] == "application/problem+json"
    client.jobs.cancel(running.id)
    with pytest.raises(Exception, match="canceled"):
        client.jobs.wait(running.id, timeout=30)
    assert httpx.delete(f"{stack.url}/v1/jobs/{running.id}").status_code == 204
    assert httpx.get(f"{stack.url}/v1/jobs/{running.id}").status_code == 404


def test_unknown_job_and_artifact_are_404_problems(stack: Stack, client: Client) -> None:
    response = httpx.get(f"{stack.url}/v1/jobs/{uuid.uuid4()}")
    assert response.status_code == 404
    problem = response.json()
    assert set(problem) >= {"type", "title", "status", "detail", "instance", "code"}
    job = client.jobs.wait(client.jobs.create("matrix.solve", {"payoff": [[1.0]]}).id, timeout=60)
    assert job.output["value"] == 1.0 and job.artifacts == []
    assert httpx.get(f"{stack.url}/v1/jobs/{job.id}/artifacts/nothing.png").status_code == 404


def test_job_types_lists_schemas(stack: Stack) -> None:
    data = httpx.get(f"{stack.url}/v1/job-types").json()["data"]
    names = {entry["name"] for entry in data}
    assert {"matrix.solve", "continuous.solve"} <= names
    matrix = next(entry for entry in data if entry["name"] == "matrix.solve")
    schema = matrix["input_schema"]  # one model per algorithm, told apart by `algorithm`
    assert schema["discriminator"]["propertyName"] == "algorithm"
    assert {"lp", "fictitious_play", "optgradfp"} <= set(schema["discriminator"]["mapping"])
    variants = [schema["$defs"][ref["$ref"].split("/")[-1]] for ref in schema["oneOf"]]
    assert all("payoff" in variant["properties"] for variant in variants)
    assert matrix["time_limit_s"] >= matrix["soft_time_limit_s"]


def test_health_and_ready(stack: Stack) -> None:
    assert httpx.get(f"{stack.url}/v1/health").json()["status"] == "ok"
    ready = httpx.get(f"{stack.url}/v1/ready").json()
    assert ready["status"] == "ready" and ready["workers"] >= 1


def test_extreme_payoffs_give_finite_output_or_a_422(stack: Stack) -> None:
    big = {
        "type": "matrix.solve",
        "input": {"payoff": [[1e12, -1e12], [-1e12, 1e12]], "algorithm": "fictitious_play"},
    }
    response = post_job(stack, big, Prefer="wait=30")
    assert response.status_code == 200 and response.json()["status"] == "succeeded"
    json.loads(response.text)  # strict JSON: no NaN/Infinity literals
    assert "NaN" not in response.text and "Infinity" not in response.text
    too_big = {"type": "matrix.solve", "input": {"payoff": [[1e308, -1e308], [-1e308, 1e308]]}}
    rejected = post_job(stack, too_big)
    assert rejected.status_code == 422
    assert rejected.json()["errors"][0]["pointer"].startswith("/input/payoff/0/0")


def test_list_filters_by_status_and_type(client: Client) -> None:
    canceled = client.jobs.create("debug.sleep", {"seconds": 5, "steps": 50})
    client.jobs.cancel(canceled.id)
    done = client.jobs.create("debug.sleep", {"seconds": 0.1, "steps": 1})
    client.jobs.wait(done.id, timeout=60)
    with pytest.raises(Exception, match="canceled"):
        client.jobs.wait(canceled.id, timeout=30)
    page = client.jobs.list(type="debug.sleep", status="canceled", limit=100)
    ids = {job.id for job in page.data}
    assert canceled.id in ids and done.id not in ids
    assert all(job.type == "debug.sleep" and job.status == "canceled" for job in page.data)


def _read_stream(
    stack: Stack, job_id: str, headers: dict[str, str] | None = None
) -> list[tuple[str, str, dict]]:
    """(id, event, data) of each server-sent event until the stream ends."""
    messages, fields = [], {}
    url = f"{stack.url}/v1/jobs/{job_id}/events/stream"
    with httpx.stream("GET", url, headers=headers or {}, timeout=60) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        for line in response.iter_lines():
            if not line:
                if fields:
                    messages.append((fields.get("id", ""), fields["event"], json.loads(fields["data"])))
                fields = {}
            elif not line.startswith(":"):
                name, _, value = line.partition(": ")
                fields[name] = value
    return messages


def test_events_stream_live_and_resume_from_the_last_id(stack: Stack) -> None:
    job = post_job(stack, {"type": "debug.sleep", "input": {"seconds": 3, "steps": 6}}).json()
    streamed = _read_stream(stack, job["id"])
    assert streamed[-1][1] == "end" and streamed[-1][2] == {"status": "succeeded"}
    logged = httpx.get(f"{stack.url}/v1/jobs/{job['id']}/events").json()
    assert [(str(e["seq"]), e["type"]) for e in logged] == [(m[0], m[1]) for m in streamed[:-1]]
    assert any(m[1] == "progress" for m in streamed)
    resumed = _read_stream(stack, job["id"], {"Last-Event-ID": str(len(logged) - 1)})
    assert [m[1] for m in resumed] == [logged[-1]["type"], "end"]
    missing = httpx.get(f"{stack.url}/v1/jobs/{uuid.uuid4()}/events/stream")
    assert missing.status_code == 404


def test_a_big_submit_is_read_apart_once_and_stored_and_refused_as_a_small_one_is(stack: Stack) -> None:
    """Bodies over 1 MiB are read in the parser's process (service/submit.py): the job's input comes
    back exactly; an invalid entry deep in the matrix and a truncated body get the same answers
    (422 naming the entry, 400) as a small body would."""
    rng = np.random.default_rng(7)
    payoff = rng.uniform(-1, 1, (600, 600)).round(9).tolist()
    body = json.dumps({"input": {"payoff": payoff}, "type": "matrix.solve"}).encode()  # type last
    assert len(body) > 1024 * 1024
    headers = {"Content-Type": "application/json"}
    created = httpx.post(f"{stack.url}/v1/jobs", content=body, headers=headers, timeout=60)
    assert created.status_code == 202, created.text[:300]
    assert created.json()["input"]["payoff"] == payoff
    job_id = created.json()["id"]
    assert httpx.get(f"{stack.url}/v1/jobs/{job_id}").json()["input"]["payoff"] == payoff
    httpx.post(f"{stack.url}/v1/jobs/{job_id}/cancel")
    payoff[599][599] = "0.5"  # a string where a number goes: strict, as for small bodies
    bad = json.dumps({"type": "matrix.solve", "input": {"payoff": payoff}}).encode()
    refused = httpx.post(f"{stack.url}/v1/jobs", content=bad, headers=headers, timeout=60)
    assert refused.status_code == 422, refused.text[:300]
    assert [e["pointer"] for e in refused.json()["errors"]] == ["/input/payoff/599/599"]
    truncated = httpx.post(f"{stack.url}/v1/jobs", content=body[:-10], headers=headers, timeout=60)
    assert truncated.status_code == 400 and truncated.json()["code"] == "malformed_json", truncated.text[:300]
