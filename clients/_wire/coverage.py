"""Coverage requests for both twins: `coverage.solve` and `coverage.evaluate` job inputs."""

from __future__ import annotations

from typing import Any

from schemas.coverage import CoverageStrategy
from schemas.forests import ForestInfo

ForestLike = str | ForestInfo | dict[str, Any]
"""a forest id, an uploaded forest, or an inline coverage forest {"boundary": ..., "density": ...}"""


def coverage_forest(forest: ForestLike) -> str | dict[str, Any]:
    return forest.id if isinstance(forest, ForestInfo) else forest


def solve_coverage_input(
    forest: ForestLike,
    mode: str,
    drones: int,
    lumberjacks: int | None,
    algorithm: str | None,
    budget: dict[str, Any] | None,
    params: dict[str, Any] | None,
    options: dict[str, Any],
) -> dict[str, Any]:
    """A `coverage.solve` job's input; unset fields take the service's defaults."""
    given = {"lumberjacks": lumberjacks, "algorithm": algorithm, "budget": budget, "params": params}
    request: dict[str, Any] = {"forest": coverage_forest(forest), "mode": mode, "drones": drones}
    request.update({name: value for name, value in {**given, **options}.items() if value is not None})
    return request


StrategyLike = list[Any] | dict[str, Any] | CoverageStrategy
"""samples, {"samples": ..., "coordinates"?: "cartesian" | "lonlat"}, or a solve's strategy"""


def evaluate_coverage_input(
    forest: ForestLike,
    defender: StrategyLike,
    mode: str,
    attacker: StrategyLike | None,
    options: dict[str, Any],
) -> dict[str, Any]:
    """A `coverage.evaluate` job's input."""

    def strategy(value: StrategyLike) -> dict[str, Any]:
        if isinstance(value, CoverageStrategy):
            return {"samples": value.samples}
        return value if isinstance(value, dict) else {"samples": value}

    request: dict[str, Any] = {
        "forest": coverage_forest(forest),
        "mode": mode,
        "defender": strategy(defender),
    }
    if attacker is not None:
        request["attacker"] = strategy(attacker)
    request.update({name: value for name, value in options.items() if value is not None})
    return request
