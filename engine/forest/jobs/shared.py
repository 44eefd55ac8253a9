"""What the forest family's handlers share: the game built from a stored forest, an algorithm's
`Answer` to the driver, a registered policy checked against the game it is asked to play, and the
pictures' headings and descent panel."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from engine.forest.amortised import load_policy
from engine.forest.cnn import ForestCNN
from engine.forest.exploitability import ForestBestResponse
from engine.forest.game import Forest, ForestGame
from engine.jobs.context import JobContext
from media.plots import Panel
from media.records import ForestData
from schemas.forests import ForestParams, ForestSolveVariant, PolicySolve


@dataclass
class Answer:
    """What one `forest.solve` algorithm returns to the driver (`engine/forest/jobs/solve.py`), which
    adds what every answer shares: the exact ε_D (unless `response` already holds it), the value
    (unless given), ε_A and the duality gap, the opponent's best-response utility and `strategy.png`."""

    defender: torch.Tensor
    """[S, m, 2] polar samples of the defender's strategy"""
    attacker: torch.Tensor
    """[S', n, 2] polar samples of the attacker's strategy (its stops are also tried as responses)"""
    response: ForestBestResponse | None = None
    """the attacker's exact best response, where the algorithm already scored it"""
    value: float | None = None
    fields: dict[str, Any] = field(default_factory=dict)
    """the algorithm's own output fields (its convergence, timings, certificates...)"""


def forest_from_data(data: ForestData) -> Forest:
    if data.trees is not None:
        return Forest.from_trees(data.trees)
    if data.density is None:
        raise ValueError("the forest has neither trees nor a density")
    return Forest.from_density(data.density, data.trees_total)

def forest_game(
    forest: Forest, guards: int, lumberjacks: int, params: ForestParams, field_size: int = 401
) -> ForestGame:
    """The game on `forest` with m, n and the request's constants."""
    return ForestGame(
        forest,
        guards=guards,
        lumberjacks=lumberjacks,
        guard_radius=params.guard_radius,
        chop_radius=params.chop_radius,
        ambush_penalty=params.ambush_penalty,
        field_size=field_size,
    )

def build_forest_game(data: ForestData, guards: int, lumberjacks: int, params: ForestParams) -> ForestGame:
    return forest_game(forest_from_data(data), guards, lumberjacks, params)


def heading(params: ForestSolveVariant) -> str:
    """What a forest.solve picture's title starts with: the algorithm (and model), m and n."""
    algorithm = params.algorithm + (f" ({params.model})" if isinstance(params, PolicySolve) else "")
    return f"forest.solve {algorithm}: m = {params.guards}, n = {params.lumberjacks}"


def game_constants(params: ForestParams) -> dict[str, float]:
    """The constants a forest policy is trained for and answers only for (its `game` in the registry)."""
    return {
        "guard_radius": params.guard_radius,
        "chop_radius": params.chop_radius,
        "ambush_penalty": params.ambush_penalty,
    }

def registered_policy(
    context: JobContext, name: str, guards: int, lumberjacks: int, params: ForestParams, field: str
) -> ForestCNN:
    """The forest policy registered as `name` (`field` of the request), checked against the game it
    is asked to play. The API checks the same at submit, so this fires only for a model deleted or
    replaced since, or for library use."""
    checkpoint = context.model_checkpoint(name)
    if checkpoint is None:
        raise ValueError(f"{field}: no model {name!r}; GET /v1/models lists them")
    net, meta = load_policy(checkpoint)
    if (meta["guards"], meta["lumberjacks"]) != (guards, lumberjacks):
        raise ValueError(
            f"{field} {name!r} was trained for guards = {meta['guards']}, lumberjacks = {meta['lumberjacks']}"
        )
    asked_constants = game_constants(params)
    for constant, trained in meta.get("game", {}).items():
        asked = asked_constants.get(constant, trained)
        if abs(asked - trained) > 1e-9 * max(1.0, abs(trained)):
            raise ValueError(
                f"{field} {name!r} was trained for params.{constant} = {trained:g}, not {asked:g}"
            )
    return net

def curve_series(curve: list[dict[str, float]], metric: str) -> list[tuple[float, float]]:
    """(iteration, metric) for the points of a `run()` curve that carry `metric`."""
    return [(point["iteration"], point[metric]) for point in curve if metric in point]

def descent_panel(curve: list[dict[str, float]], forests: str) -> Panel:
    """The `descent` trainer's curve: its grid estimate of ε_D per step."""
    return Panel(
        f"n × the best grid stop's expected score (soft capture) on {forests}",
        "ε_D (grid, soft)",
        curve_series(curve, "grid_exploitability"),
    )
