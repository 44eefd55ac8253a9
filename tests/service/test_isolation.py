"""Two keys on one service: key B gets 404 for every one of key A's resources on every endpoint, and
cannot change any of them (jobs, events, artifacts, forests, models, predictions and jobs that
would use A's trained models)."""

from __future__ import annotations

import httpx

from clients import Client
from tests.stack import Stack

ALICE = {"X-API-Key": "alice-key"}
BOB = {"X-API-Key": "bob-key"}
SCENE = {"agents": [{"id": "a", "positions": [[0.1 * t, 0.0] for t in range(8)]}]}


def _status(response: httpx.Response) -> tuple[int, str | None]:
    code = response.json().get("code") if response.headers.get("content-type", "").endswith("json") else None
    return response.status_code, code


def test_another_keys_resources_are_404_everywhere_and_unchanged(keyed_stack: Stack) -> None:
    url = keyed_stack.url
    with Client(url, api_key="alice-key", poll_interval=0.05) as alice:
        forest = alice.forests.upload(preset="F1").id
        solved = alice.jobs.create(
            "forest.solve", {"forest": forest, "algorithm": "policy", "model": "forest-policy-m1"}
        )
        alice.jobs.wait(solved.id, timeout=300)
        trained = alice.jobs.create(
            "trajectory.train",
            {
                "dataset": "charges",
                "synthetic_scenes": 40,
                "name": "alice-traj",
                "training": {"max_epochs": 1, "min_epochs": 0},
            },
        )
        assert alice.jobs.wait(trained.id, timeout=300).status == "succeeded"
        artifacts = alice.jobs.get(solved.id).artifacts
        assert artifacts, "the solve wrote no artifact to probe"
        running = alice.jobs.create("debug.sleep", {"seconds": 60})

    job_paths = [
        f"/v1/jobs/{solved.id}",
        f"/v1/jobs/{solved.id}/events",
        f"/v1/jobs/{solved.id}/events/stream",
    ]
    job_paths += [f"/v1/jobs/{solved.id}/artifacts/{name}" for name in artifacts]
    reads = [
        *[("GET", path, None) for path in job_paths],
        ("GET", f"/v1/forests/{forest}", None),
        ("GET", f"/v1/forests/{forest}/image.png", None),
        ("GET", "/v1/models/alice-traj", None),
    ]
    writes = [
        ("POST", f"/v1/jobs/{running.id}/cancel", None),
        ("DELETE", f"/v1/jobs/{solved.id}", None),
        ("DELETE", f"/v1/forests/{forest}", None),
        ("DELETE", "/v1/models/alice-traj", None),
    ]
    for method, path, body in reads + writes:
        response = httpx.request(method, url + path, json=body, headers=BOB, timeout=30)
        assert response.status_code == 404, (method, path, response.text)

    # Using alice's forest or model from bob's key is refused at submit, naming the field.
    uses = [
        (
            "forest.solve",
            {"forest": forest, "algorithm": "policy", "model": "forest-policy-m1"},
            "/input/forest",
        ),
        ("trajectory.evaluate", {"dataset": "charges", "model": "alice-traj"}, "/input/model"),
        ("trajectory.train", {"dataset": "charges", "init_model": "alice-traj"}, "/input/init_model"),
    ]
    for job_type, input_, pointer in uses:
        response = httpx.post(f"{url}/v1/jobs", json={"type": job_type, "input": input_}, headers=BOB)
        assert response.status_code == 422, (job_type, response.text)
        assert pointer in {error["pointer"] for error in response.json()["errors"]}, response.text
    predicted = httpx.post(f"{url}/v1/predictions", json={"model": "alice-traj", "scene": SCENE}, headers=BOB)
    assert _status(predicted) == (422, "unknown_model"), predicted.text

    # Bob's listings hold none of alice's.
    assert solved.id not in {job["id"] for job in httpx.get(f"{url}/v1/jobs", headers=BOB).json()["data"]}
    assert "alice-traj" not in {m["name"] for m in httpx.get(f"{url}/v1/models", headers=BOB).json()["data"]}

    # And nothing of alice's changed.
    for method, path, _ in reads:
        assert httpx.request(method, url + path, headers=ALICE, timeout=30).status_code == 200, path
    assert httpx.get(f"{url}/v1/jobs/{running.id}", headers=ALICE).json()["status"] in ("queued", "running")
    ok = httpx.post(f"{url}/v1/predictions", json={"model": "alice-traj", "scene": SCENE}, headers=ALICE)
    assert ok.status_code == 200, ok.text
    httpx.post(f"{url}/v1/jobs/{running.id}/cancel", headers=ALICE)
