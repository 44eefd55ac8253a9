"""Coverage jobs over HTTP: every bad input is a 4xx naming its field and queues nothing; small
surveillance and adversarial solves end to end through both clients, with their pictures, and
evaluating a solve's samples (in lon/lat too) gives back its numbers."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image

from clients import AsyncClient, Client
from clients.coverage import AsyncCoverageSolution, CoverageSolution
from tests.service.test_bad_input import assert_problem, post_raw
from tests.stack import Stack

SQUARE = [[-0.6, -0.6], [0.6, -0.6], [0.6, 0.6], [-0.6, 0.6]]
HOLE = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]
FOREST = {"boundary": SQUARE}
DEFENDER = {"samples": [[[0.0, 0.0, 0.2]]]}
GEO_FOREST = {
    "boundary": {
        "type": "Polygon",
        "coordinates": [
            [[10.0, 50.0], [10.02, 50.0], [10.02, 50.012], [10.0, 50.012], [10.0, 50.0]],
            [[10.005, 50.004], [10.008, 50.004], [10.008, 50.007], [10.005, 50.007], [10.005, 50.004]],
        ],
        "crs": {"type": "name", "properties": {"name": "EPSG:4326"}},
    },
    "density": {"grid": [[1, 2], [3, 4]], "total": 2000},
}

BAD_INPUTS: list[tuple[str, str, dict[str, Any], str]] = [
    (
        "solve",
        "malformed GeoJSON",
        {"forest": {"boundary": {"type": "Polygon", "coordinates": SQUARE}}},
        "/input/forest/boundary/coordinates",
    ),
    (
        "solve",
        "not a polygon",
        {"forest": {"boundary": {"type": "LineString", "coordinates": SQUARE}}},
        "/input/forest/boundary/type",
    ),
    (
        "solve",
        "self-intersecting",
        {"forest": {"boundary": [[0, 0], [0.5, 0.5], [0.5, 0], [0, 0.5]]}},
        "/input/forest/boundary/0",
    ),
    (
        "solve",
        "hole outside its shell",
        {
            "forest": {
                "boundary": {"type": "Polygon", "coordinates": [SQUARE, [[x + 0.8, y] for x, y in HOLE]]}
            }
        },
        "/input/forest/boundary/coordinates/1",
    ),
    (
        "solve",
        "outside the square",
        {"forest": {"boundary": [[0, 0], [1.5, 0], [0, 1]]}},
        "/input/forest/boundary/1/0",
    ),
    (
        "solve",
        "ragged grid",
        {"forest": {**FOREST, "density": {"grid": [[1, 2], [3]], "total": 5}}},
        "/input/forest/density/grid/1",
    ),
    (
        "solve",
        "grid too big",
        {"forest": {**FOREST, "density": {"grid": [[1.0]] * 1001, "total": 5}}},
        "/input/forest/density/grid",
    ),
    (
        "solve",
        "negative density",
        {"forest": {**FOREST, "density": {"grid": [[1, -1]], "total": 5}}},
        "/input/forest/density/grid/0/1",
    ),
    ("solve", "m = 0", {"forest": FOREST, "drones": 0}, "/input/drones"),
    ("solve", "m = 17", {"forest": FOREST, "drones": 17}, "/input/drones"),
    ("solve", "n = 0", {"forest": FOREST, "mode": "adversarial", "lumberjacks": 0}, "/input/lumberjacks"),
    ("solve", "n = 17", {"forest": FOREST, "mode": "adversarial", "lumberjacks": 17}, "/input/lumberjacks"),
    ("solve", "n in surveillance", {"forest": FOREST, "lumberjacks": 2}, "/input/lumberjacks"),
    ("solve", "unknown algorithm", {"forest": FOREST, "algorithm": "dlp"}, "/input/algorithm"),
    ("solve", "bins too many", {"forest": FOREST, "bins": 1000}, "/input/bins"),
    (
        "evaluate",
        "height above 1",
        {"forest": FOREST, "defender": {"samples": [[[0, 0, 1.2]]]}},
        "/input/defender/samples/0/0/2",
    ),
    (
        "evaluate",
        "height below 0",
        {"forest": FOREST, "defender": {"samples": [[[0, 0, -0.2]]]}},
        "/input/defender/samples/0/0/2",
    ),
    (
        "evaluate",
        "attacker in surveillance",
        {"forest": FOREST, "defender": DEFENDER, "attacker": {"samples": [[[0, 0]]]}},
        "/input/attacker",
    ),
    (
        "evaluate",
        "lon/lat on a plain forest",
        {"forest": FOREST, "defender": {**DEFENDER, "coordinates": "lonlat"}},
        "/input/defender/coordinates",
    ),
]
NAN_BODIES: list[tuple[bytes, str]] = [
    (b'{"forest": {"boundary": [[0, 0], [0.5, NaN], [0.5, 0.5]]}}', "/input/forest/boundary/1/1"),
    (
        b'{"forest": {"boundary": [[0, 0], [0.5, 0], [0.5, 0.5]], "density": {"uniform": Infinity}}}',
        "/input/forest/density/uniform",
    ),
]


def coverage_jobs(stack: Stack) -> set[str]:
    ids: set[str] = set()
    for kind in ("coverage.solve", "coverage.evaluate"):
        listing = httpx.get(f"{stack.url}/v1/jobs", params={"type": kind, "limit": 100}).json()
        ids |= {job["id"] for job in listing["data"]}
    return ids


def test_bad_coverage_inputs_are_422_naming_the_field_and_queue_nothing(stack: Stack) -> None:
    before = coverage_jobs(stack)
    for kind, name, input_, pointer in BAD_INPUTS:
        response = httpx.post(
            f"{stack.url}/v1/jobs", json={"type": f"coverage.{kind}", "input": input_}, timeout=30
        )
        try:
            assert_problem(response, 422, pointer)
        except AssertionError as error:
            raise AssertionError(f"{name}: {error}") from error
    for body, pointer in NAN_BODIES:
        assert_problem(post_raw(stack, b'{"type": "coverage.solve", "input": ' + body + b"}"), 422, pointer)
    unknown = {"forest": "00000000-0000-4000-8000-000000000000"}
    missing = httpx.post(f"{stack.url}/v1/jobs", json={"type": "coverage.solve", "input": unknown})
    assert assert_problem(missing, 422, "/input/forest")["code"] == "forest_not_found"
    assert coverage_jobs(stack) == before  # none reached a worker


def test_the_largest_boundary_is_checked_quickly_and_one_more_vertex_is_refused(stack: Stack) -> None:
    angles = np.linspace(0, 2 * np.pi, 10_000, endpoint=False)
    ring = np.stack([0.9 * np.cos(angles), 0.9 * np.sin(angles)], axis=1).round(9).tolist()
    body = {
        "type": "coverage.evaluate",
        "input": {"forest": {"boundary": ring}, "defender": DEFENDER, "bins": 20},
    }
    accepted = httpx.post(f"{stack.url}/v1/jobs", json=body, timeout=30)
    assert accepted.status_code == 202, accepted.text
    body["input"]["forest"]["boundary"] = [*ring, [0.0, 0.0]]
    assert_problem(httpx.post(f"{stack.url}/v1/jobs", json=body, timeout=30), 422, "/input/forest/boundary")


def test_surveillance_solve_end_to_end_with_the_client(client: Client, tmp_path: Path) -> None:
    forest = {"boundary": {"type": "Polygon", "coordinates": [SQUARE, HOLE]}, "density": {"uniform": 5000}}
    solution = client.solve_coverage(
        forest, drones=2, budget={"iterations": 2, "gradient_steps": 2}, bins=50, seed=1, timeout=120
    )
    assert isinstance(solution, CoverageSolution) and solution.algorithm == "agen-diff"
    assert np.asarray(solution.defender.samples).shape == (1, 2, 3)
    assert 0 < solution.reward <= solution.trees_total == pytest.approx(5000)
    assert solution.stop_reason == "iterations" and solution.iterations == 2
    assert Image.open(solution.save_plot(tmp_path / "coverage.png")).size == (720, 720)
    progress = [event for event in client.jobs.events(solution.job_id) if event.type == "progress"]
    assert progress and progress[-1].data.get("fraction", 1) <= 1
    scored = client.evaluate_coverage(forest, solution.defender, bins=50, timeout=60)
    assert scored.reward == pytest.approx(solution.reward, rel=1e-9)
    uploaded = client.forests.upload(preset="F1")
    on_disc = client.solve_coverage(uploaded, algorithm="gen", budget={"iterations": 5}, bins=50, timeout=120)
    assert on_disc.trees_total == pytest.approx(uploaded.trees_total, rel=0.01) and on_disc.reward > 0


def test_adversarial_solve_end_to_end_with_the_async_client(stack: Stack, tmp_path: Path) -> None:
    async def use(api: AsyncClient) -> tuple[AsyncCoverageSolution, Any, Path]:
        solution = await api.solve_coverage(
            GEO_FOREST,
            mode="adversarial",
            drones=2,
            lumberjacks=1,
            budget={"iterations": 6, "inner_steps": 3},
            bins=50,
            samples=60,
            timeout=120,
        )
        plot = await solution.save_plot(tmp_path / "coverage.png")
        assert solution.defender.samples_lonlat is not None and solution.attacker is not None
        scored = await api.evaluate_coverage(
            GEO_FOREST,
            {"samples": solution.defender.samples_lonlat, "coordinates": "lonlat"},
            mode="adversarial",
            attacker=solution.attacker,
            bins=50,
            timeout=60,
        )
        return solution, scored, plot

    solution, scored, plot = asyncio.run(_with_async(stack, use))
    assert isinstance(solution, AsyncCoverageSolution) and solution.algorithm == "deepfp"
    assert np.asarray(solution.defender.samples).shape == (60, 2, 3)
    assert np.asarray(solution.attacker.samples).shape == (60, 1, 2)  # type: ignore[union-attr]
    assert solution.exploitability >= 0 and np.asarray(solution.best_response_lonlat).shape == (1, 2)
    assert solution.rewards[0] == pytest.approx(-solution.rewards[1])  # type: ignore[index]
    assert solution.projection is not None and solution.projection.metres_per_unit > 0
    assert scored.exploitability == pytest.approx(solution.exploitability, rel=1e-6)
    assert scored.rewards == pytest.approx(solution.rewards, rel=1e-6)
    assert Image.open(plot).size == (720, 720)


async def _with_async(stack: Stack, use: Any) -> Any:
    async with AsyncClient(stack.url, poll_interval=0.05) as api:
        return await use(api)


def test_job_types_list_the_coverage_types_with_their_schemas(stack: Stack) -> None:
    listing = httpx.get(f"{stack.url}/v1/job-types").json()["data"]
    found = {entry["name"]: entry for entry in listing}
    assert {"coverage.solve", "coverage.evaluate"} <= set(found)
    schema = json.dumps(found["coverage.solve"]["input_schema"])
    assert "GeoJSONPolygon" in schema and "multipleOf" in schema
