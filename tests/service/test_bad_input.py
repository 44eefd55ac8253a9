"""Bad input answers 4xx problem+json naming the field — never a 5xx."""

from __future__ import annotations

import re
import socket

import httpx
import pytest

from tests.stack import Stack

PROBLEM = "application/problem+json"
INTERNALS = re.compile(
    r"\b(?:\d{1,3}\.){3}\d{1,3}:\d{2,5}\b|\blocalhost:\d{2,5}\b|\[::1?\]:\d+"  # host:port
    r"|(?<![\w.])/(?:work|tmp|usr|home|root|app|var|opt|srv)/|site-packages|\b\w+\.py\b"  # file paths
    r"|\b[A-Z][A-Za-z]*(?:Error|Exception|Exceeded)\b"  # a Python exception class name
)
"""what no answer may show: internal hosts and ports, server paths, exception classes (the logs
have them, with the request id)"""


def assert_no_internals(text: str) -> None:
    found = INTERNALS.search(text)
    assert found is None, f"the answer shows {found.group(0)!r}: {text[:500]}"


def post_raw(stack: Stack, content: bytes, content_type: str = "application/json") -> httpx.Response:
    return httpx.post(
        f"{stack.url}/v1/jobs", content=content, headers={"content-type": content_type}, timeout=30
    )


def assert_problem(response: httpx.Response, status: int, pointer: str | None = None) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == PROBLEM
    problem = response.json()
    assert problem["status"] == status and problem["code"] and problem["detail"]
    assert_no_internals(response.text)
    if pointer is not None:
        pointers = [error["pointer"] for error in problem.get("errors", [])]
        assert any(p == pointer or p.startswith(pointer + "/") for p in pointers), pointers
    return problem


def test_malformed_json_is_400(stack: Stack) -> None:
    problem = assert_problem(post_raw(stack, b'{"type": "matrix.solve", "input": {'), 400)
    assert problem["code"] == "malformed_json"


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity"])
def test_non_finite_numbers_are_422_naming_the_entry(stack: Stack, literal: bytes) -> None:
    body = b'{"type": "matrix.solve", "input": {"payoff": [[0, 1], [' + literal + b", 0]]}}"
    assert_problem(post_raw(stack, body), 422, "/input/payoff/1/0")


def test_non_finite_metadata_is_422(stack: Stack) -> None:
    body = b'{"type": "matrix.solve", "input": {"payoff": [[1]]}, "metadata": {"x": [1, NaN]}}'
    problem = assert_problem(post_raw(stack, body), 422, "/metadata")
    assert "/metadata/x/1" in problem["detail"]


def test_wrong_types_name_the_field(stack: Stack) -> None:
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": "matrix.solve", "input": {"payoff": "rock"}})
    assert_problem(response, 422, "/input/payoff")
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": 5, "input": {}})
    assert_problem(response, 422, "/type")
    response = httpx.post(f"{stack.url}/v1/jobs", json=[1, 2])
    assert_problem(response, 422, "")  # "" is the whole document (RFC 6901)


def test_metadata_must_be_shallow_small_and_finite(stack: Stack) -> None:
    deep: dict = {}
    node = deep
    for _ in range(300):
        node["x"] = {}
        node = node["x"]
    response = httpx.post(
        f"{stack.url}/v1/jobs", json={"type": "matrix.solve", "input": {"payoff": [[1]]}, "metadata": deep}
    )
    assert "deeper than" in assert_problem(response, 422, "/metadata")["detail"]
    body = b'{"type": "matrix.solve", "input": {"payoff": [[1]]}, "metadata": {"a/b": NaN}}'
    assert "/metadata/a~1b" in assert_problem(post_raw(stack, body), 422, "/metadata")["detail"]


def test_malformed_ids_are_404_like_any_unknown_id(stack: Stack) -> None:
    """Ids are opaque to clients: one the API could never have issued is simply not found (and a
    string like 'x:events' never reaches a Redis key name)."""
    for path in (
        "/v1/jobs/x:events",
        "/v1/jobs/not-a-uuid/events",
        "/v1/jobs/abc/cancel",
        "/v1/jobs/" + "a" * 300,
    ):
        method = httpx.post if path.endswith("cancel") else httpx.get
        assert assert_problem(method(f"{stack.url}{path}"), 404)["code"] == "job_not_found"
    assert assert_problem(httpx.delete(f"{stack.url}/v1/jobs/x:y"), 404)["code"] == "job_not_found"
    for path in ("/v1/forests/x:y", "/v1/forests/not-a-uuid/image.png"):
        assert assert_problem(httpx.get(f"{stack.url}{path}"), 404)["code"] == "forest_not_found"
    assert assert_problem(httpx.delete(f"{stack.url}/v1/forests/zzz"), 404)["code"] == "forest_not_found"
    for name in ("Not_A_Name", "x" * 100):
        assert assert_problem(httpx.get(f"{stack.url}/v1/models/{name}"), 404)["code"] == "model_not_found"


def test_ragged_payoff_names_the_row(stack: Stack) -> None:
    response = httpx.post(
        f"{stack.url}/v1/jobs", json={"type": "matrix.solve", "input": {"payoff": [[1, 2], [3]]}}
    )
    problem = assert_problem(response, 422, "/input/payoff")
    assert "row 1" in problem["errors"][0]["message"]


def test_unknown_job_type_lists_the_known_ones(stack: Stack) -> None:
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": "chess.solve", "input": {}})
    problem = assert_problem(response, 422, "/type")
    assert "matrix.solve" in problem["detail"]


@pytest.mark.parametrize(
    ("input_", "pointer"),
    [
        ({"payoff": [[1]], "iterations": 0}, "/input/iterations"),
        ({"payoff": [[1]], "iterations": 10**9}, "/input/iterations"),
        ({"payoff": [[1]], "algorithm": "simplex"}, "/input/algorithm"),
        ({"payoff": []}, "/input/payoff"),
        ({"payoff": [[1]], "bogus": 1}, "/input/bogus"),
        ({"payoff": [[0.0] * 1001]}, "/input/payoff"),
    ],
)
def test_out_of_range_matrix_parameters(stack: Stack, input_: dict, pointer: str) -> None:
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": "matrix.solve", "input": input_})
    assert_problem(response, 422, pointer)


@pytest.mark.parametrize(
    ("input_", "pointer"),
    [
        ({"game": "poker"}, "/input/game"),
        ({"game": "cournot", "params": {"a": 1, "c": 2}}, "/input/params"),
        ({"game": "cournot", "params": {"a": -1}}, "/input/params"),
        ({"game": "cournot", "params": {"b": 1}}, "/input/params"),
        ({"game": "concave_convex", "params": {"a": 1}}, "/input/params"),
        ({"game": "cournot", "initial": [1]}, "/input/initial"),
    ],
)
def test_out_of_range_continuous_parameters(stack: Stack, input_: dict, pointer: str) -> None:
    response = httpx.post(f"{stack.url}/v1/jobs", json={"type": "continuous.solve", "input": input_})
    assert_problem(response, 422, pointer)


def test_non_json_content_type_is_415(stack: Stack) -> None:
    assert_problem(post_raw(stack, b"type=matrix.solve", "application/x-www-form-urlencoded"), 415)


def test_oversized_body_is_413_from_content_length(stack: Stack) -> None:
    big = b'{"type": "matrix.solve", "input": {"payoff": [[' + b"0," * 11_000_000 + b"0]]}}"
    assert len(big) > 20 * 1024 * 1024
    assert_problem(post_raw(stack, big), 413)


def test_oversized_chunked_body_is_cut_off_while_streaming(stack: Stack) -> None:
    """No Content-Length and a body that never ends: the 413 must come once the limit is passed."""
    host, port = "127.0.0.1", int(stack.url.rsplit(":", 1)[1])
    chunk = b"0," * 512 * 1024  # 1 MiB
    with socket.create_connection((host, port), timeout=10) as sock:
        sock.sendall(
            b"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n"
        )
        for _ in range(21):  # just past the 20 MiB default, and no terminating chunk
            sock.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
        reply = sock.recv(65536)  # a server that buffered the whole body would never answer
    assert reply.startswith(b"HTTP/1.1 413")
    assert b"problem+json" in reply


def test_bad_query_parameters_are_422(stack: Stack) -> None:
    assert_problem(httpx.get(f"{stack.url}/v1/jobs", params={"limit": 0}), 422, "/query/limit")
    assert_problem(httpx.get(f"{stack.url}/v1/jobs", params={"status": "sleeping"}), 422, "/query/status")
    assert_problem(httpx.get(f"{stack.url}/v1/jobs", params={"cursor": "not-a-cursor"}), 422, "/query/cursor")


def test_unknown_route_is_a_problem(stack: Stack) -> None:
    assert_problem(httpx.get(f"{stack.url}/v1/nothing-here"), 404)
