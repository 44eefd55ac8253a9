"""coverage.solve and coverage.evaluate through their handlers (`NullContext`), on small budgets:
outputs, the picture, progress, cancellation, stored and geographic forests (placements given back
in lon/lat evaluate to the same numbers)."""

from __future__ import annotations

import dataclasses
import io
import math
import uuid
from typing import Any

import numpy as np
import pytest
from PIL import Image

from engine.coverage import rewards
from engine.coverage.jobs import evaluate_coverage, repeat_to, solve_coverage
from engine.coverage.rewards import CoverageParams
from engine.jobs.context import JobCanceledError, NullContext
from media.records import ForestData
from schemas import coverage
from schemas.coverage import CoverageEvaluateInput, CoverageGameParams, CoverageSolveInput

QUAD = [[-0.8, -0.7], [0.8, -0.7], [0.6, 0.8], [-0.7, 0.6]]
BINS = 50
GEO_POLYGON = {
    "type": "Polygon",
    "coordinates": [
        [[10.0, 50.0], [10.02, 50.0], [10.02, 50.012], [10.0, 50.012], [10.0, 50.0]],
        [[10.005, 50.004], [10.008, 50.004], [10.008, 50.007], [10.005, 50.007], [10.005, 50.004]],
    ],
    "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}},
}


class Recording(NullContext):
    """NullContext that keeps the progress reports, and can be told to cancel."""

    def __init__(self, forests: dict[str, ForestData] | None = None, cancel: bool = False) -> None:
        super().__init__(forests)
        self.reports: list[tuple[float, str, dict[str, float]]] = []
        self.cancel = cancel

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        self.reports.append((fraction, message, metrics))

    def should_stop(self) -> bool:
        return self.cancel


def solve(context: NullContext, **input_: Any) -> Any:
    return solve_coverage(CoverageSolveInput.model_validate({"bins": BINS, **input_}), context)


def evaluate(context: NullContext, **input_: Any) -> Any:
    return evaluate_coverage(CoverageEvaluateInput.model_validate({"bins": BINS, **input_}), context)


def picture(context: NullContext) -> Image.Image:
    return Image.open(io.BytesIO(context.artifacts["coverage.png"]))


def test_the_schemas_defaults_and_caps_are_the_engines() -> None:
    wire = CoverageParams(**CoverageGameParams().model_dump())
    assert wire == CoverageParams()
    assert {field.name for field in dataclasses.fields(CoverageParams)} == set(
        CoverageGameParams.model_fields
    )
    assert (coverage.MAX_DRONES, coverage.MAX_LUMBERJACKS) == (rewards.MAX_DRONES, rewards.MAX_LUMBERJACKS)


def test_surveillance_solve_reports_its_placement_and_evaluate_agrees() -> None:
    context = Recording()
    forest = {"boundary": QUAD, "density": {"uniform": 5000}}
    budget = {"iterations": 2, "gradient_steps": 2}
    out = solve(context, forest=forest, drones=2, budget=budget, seed=3)
    assert out.mode == "surveillance" and out.algorithm == "agen-diff" and out.lumberjacks is None
    placement = np.asarray(out.defender.samples)
    assert placement.shape == (1, 2, 3) and out.attacker is None and out.exploitability is None
    assert np.all(np.abs(placement[..., :2]) <= 1) and np.all(
        (placement[..., 2] >= 0) & (placement[..., 2] <= 1)
    )
    assert out.trees_total == pytest.approx(5000)
    assert 0 < out.reward <= out.trees_total and out.coverage_fraction == pytest.approx(out.reward / 5000)
    assert out.iterations == 2 and out.stop_reason == "iterations" and out.convergence
    assert out.defender.samples_lonlat is None and out.projection is None
    assert picture(context).size == (720, 720)
    fractions = [fraction for fraction, _, _ in context.reports]
    assert fractions == sorted(fractions) and fractions[-1] >= 0.9
    scored = evaluate(NullContext(), forest=forest, defender={"samples": out.defender.samples})
    assert scored.reward == pytest.approx(out.reward, rel=1e-9) and scored.sample_rewards == [scored.reward]


def test_gen_keeps_the_best_placement_it_saw() -> None:
    out = solve(NullContext(), forest={"boundary": QUAD}, algorithm="gen", budget={"iterations": 15})
    first = out.convergence[0]["reward"]
    assert out.reward >= first and out.reward == pytest.approx(out.convergence[-1]["reward"])


def test_adversarial_solve_on_a_geographic_forest_round_trips_through_lonlat() -> None:
    context = Recording()
    forest = {"boundary": GEO_POLYGON, "density": {"grid": [[1, 2], [3, 4]], "total": 2000}}
    budget = {"iterations": 6, "inner_steps": 3}
    out = solve(
        context, forest=forest, mode="adversarial", drones=1, lumberjacks=2, budget=budget, samples=40
    )
    assert out.algorithm == "deepfp" and out.lumberjacks == 2 and out.iterations == 6
    defender, attacker = np.asarray(out.defender.samples), np.asarray(out.attacker.samples)
    assert defender.shape == (42, 1, 3) and attacker.shape == (42, 2, 2)  # 6 games, each 7 times
    assert out.exploitability >= 0 and out.exploitability_method == "grid"
    assert np.asarray(out.best_response).shape == (2, 2)
    assert out.rewards[0] == pytest.approx(-out.rewards[1]) and out.value == out.rewards[0]
    assert out.rewards[1] <= out.exploitability + 1e-6  # no attacker mixture beats its best response
    assert out.convergence[-1]["exploitability"] == out.exploitability
    assert out.trees_total == pytest.approx(2000)
    # lon/lat: the projection's inverse of every placement, and the box centre at the origin
    projection = out.projection
    assert projection.lon0 == pytest.approx(10.01) and projection.lat0 == pytest.approx(50.006)
    assert projection.metres_per_unit == pytest.approx(
        0.01 * math.cos(math.radians(50.006)) * 111_195 / 0.98, rel=1e-3
    )
    lonlat = np.asarray(out.defender.samples_lonlat)
    assert np.allclose(lonlat[..., 2], defender[..., 2])
    x = (lonlat[..., 0] - projection.lon0) * math.cos(math.radians(projection.lat0)) * projection.scale
    assert np.allclose(x, defender[..., 0])
    assert np.asarray(out.best_response_lonlat).shape == (2, 2)
    reported = [metrics for fraction, _, metrics in context.reports if 0.85 <= fraction < 1]
    assert any("exploitability" in metrics for metrics in reported)
    scored = evaluate(
        NullContext(),
        forest=forest,
        mode="adversarial",
        defender={"samples": out.defender.samples_lonlat, "coordinates": "lonlat"},
        attacker={"samples": out.attacker.samples_lonlat, "coordinates": "lonlat"},
    )
    assert scored.exploitability == pytest.approx(out.exploitability, rel=1e-6)
    assert scored.rewards == pytest.approx(out.rewards, rel=1e-6) and scored.rewards_against == "attacker"
    lone = evaluate(
        NullContext(),
        forest=forest,
        mode="adversarial",
        lumberjacks=2,
        defender={"samples": out.defender.samples},
    )
    assert (
        lone.rewards == [-lone.exploitability, lone.exploitability]
        and lone.rewards_against == "best_response"
    )


def test_geographic_surveillance_placements_evaluate_the_same_in_lonlat() -> None:
    forest = {"boundary": [[2.0, 48.0], [2.05, 48.0], [2.04, 48.03]], "geographic": True}
    out = solve(NullContext(), forest=forest, algorithm="ga-diff", budget={"iterations": 5}, population=2)
    assert out.projection is not None and out.defender.samples_lonlat is not None
    lonlat = evaluate(
        NullContext(),
        forest=forest,
        defender={"samples": out.defender.samples_lonlat, "coordinates": "lonlat"},
    )
    square = evaluate(NullContext(), forest=forest, defender={"samples": out.defender.samples})
    assert lonlat.reward == pytest.approx(square.reward, rel=1e-6) == pytest.approx(out.reward, rel=1e-6)


def test_a_stored_forest_plays_as_its_disc_and_trees() -> None:
    rng = np.random.default_rng(0)
    trees = rng.uniform(-0.6, 0.6, (400, 2))
    forest_id = str(uuid.uuid4())
    context = NullContext({forest_id: ForestData("trees", 400.0, trees=trees)})
    out = solve(context, forest=forest_id, algorithm="gen", budget={"iterations": 5})
    assert out.trees_total == pytest.approx(400) and 0 < out.reward <= 400
    density = np.zeros((40, 40))
    density[:20] = 1.0  # stored with row 0 at y = +1: trees in the top half only
    grid_id = str(uuid.uuid4())
    context = NullContext({grid_id: ForestData("image", 1000.0, density=density)})
    top = evaluate(context, forest=grid_id, defender={"samples": [[[0.0, 0.5, 0.2]]]})
    bottom = evaluate(context, forest=grid_id, defender={"samples": [[[0.0, -0.5, 0.2]]]})
    assert top.reward > 0 and bottom.reward == 0


def test_trees_outside_the_boundary_fail_the_job_with_a_clear_message() -> None:
    forest = {"boundary": QUAD, "density": {"trees": [[0.95, 0.95]]}}
    with pytest.raises(ValueError, match="no tree lies inside the boundary"):
        solve(NullContext(), forest=forest, algorithm="gen", budget={"iterations": 1})


def test_cancel_stops_a_solve() -> None:
    with pytest.raises(JobCanceledError):
        solve(
            Recording(cancel=True), forest={"boundary": QUAD}, algorithm="gen", budget={"iterations": 100_000}
        )


def test_repeat_to_keeps_the_distribution() -> None:
    import torch

    samples = torch.arange(3.0)[:, None]
    assert repeat_to(samples, 7).flatten().tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert repeat_to(torch.arange(10.0)[:, None], 4).shape == (4, 1)
