"""`forest.solve` and `forest.evaluate`: the forest security game (SPEC §2).

`solve_forest` is the one driver: it builds the game, asks the algorithm's adapter
(`engine/forest/jobs/algorithms.py`) for an `Answer`, and adds what every answer shares
(`forest_output`): samples of both sides, the exact attacker best response and ε_D, the defender's
best response and ε_A with the duality gap (a certificate for one guard), the value and
`strategy.png` (with `strategy.svg`: media/plots.py); the iterative solvers add `convergence.png`
and `.svg` themselves.
"""

from __future__ import annotations

import math
import time
from typing import Any

import torch

from engine.forest.exploitability import (
    ForestBestResponse,
    defender_best_response,
    evolutionary_exploitability,
    sample_value,
)
from engine.forest.exploitability import exploitability as forest_exploitability
from engine.forest.game import ForestGame, polar_to_cartesian
from engine.forest.jobs.algorithms import ADAPTERS
from engine.forest.jobs.shared import build_forest_game, heading
from engine.forest.oracle import greedy_defender_response
from engine.game import MixedStrategy
from engine.jobs.context import JobContext
from engine.solvers.exploitability import opponent_best_response_utility
from media.plots import Picture, number, plot_forest
from media.records import ForestData
from schemas.forests import (
    ForestEvaluateInput,
    ForestEvaluateOutput,
    ForestSolveInput,
    ForestSolveOutput,
    ForestSolveVariant,
    StrategyOut,
)

PICTURE_POSITIONS = 400
"""positions of each side drawn in strategy.png (samples evenly thinned): enough to see the mix, few
enough to see the forest and keep strategy.svg small"""

def resource_densities(samples: torch.Tensor, bins: int = 40) -> list[list[list[float]]]:
    """Per resource, a [bins, bins] histogram of its cartesian positions (row 0 at y = +1), summing to 1."""
    xy = polar_to_cartesian(samples)  # [S, k, 2]
    column = ((xy[..., 0] + 1) / 2 * bins).long().clamp(0, bins - 1)  # [S, k]
    row = ((1 - xy[..., 1]) / 2 * bins).long().clamp(0, bins - 1)
    grids = []
    for resource in range(samples.shape[1]):
        counts = torch.bincount(row[:, resource] * bins + column[:, resource], minlength=bins * bins)
        grids.append((counts.double() / samples.shape[0]).reshape(bins, bins).tolist())
    return grids

def _strategy_out(samples: torch.Tensor) -> StrategyOut:
    return StrategyOut(samples=samples.tolist(), density=resource_densities(samples))

def _shown(samples: torch.Tensor) -> list[list[float]]:
    """About `PICTURE_POSITIONS` positions of samples [S, k, 2], evenly thinned: a mix's samples come
    grouped by action (`mix_samples`), so the first few hundred could all be one of them."""
    step = max(1, math.ceil(samples.shape[0] * samples.shape[1] / PICTURE_POSITIONS))
    return samples[::step].reshape(-1, 2).tolist()

def _picture(
    data: ForestData,
    game: ForestGame,
    defender: torch.Tensor,
    attacker: torch.Tensor | None,
    best_stop: tuple[float, float],
    title: str,
) -> Picture:
    return plot_forest(
        density=data.density,
        trees=data.trees,
        trees_total=data.trees_total,
        guards=_shown(defender),
        lumberjacks=[] if attacker is None else _shown(attacker),
        best_response=[best_stop],
        chop_radius=game.chop_radius,
        title=title,
    )


def solve_forest(request: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """The algorithm's answer on the request's game, with what every forest answer shares."""
    started, params = time.monotonic(), request.root
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    answer = ADAPTERS[params.algorithm](params, game, context)
    defender, attacker, response = answer.defender, answer.attacker, answer.response
    if response is None:
        response = forest_exploitability(game, defender, should_stop=context.should_stop, candidates=attacker)
    value = sample_value(game, defender, attacker) if answer.value is None else answer.value
    fields = answer.fields
    return forest_output(params, context, data, game, defender, attacker, response, value, started, **fields)


def duality(
    game: ForestGame,
    attacker: torch.Tensor,
    epsilon_defender: float,
    context: JobContext,
    seed: int = 0,
    defender: torch.Tensor | None = None,
) -> dict[str, Any]:
    """ε_A against attacker samples [S, n, 2] (the defender's own samples [S, m, 2], when given, are
    tried too), the gap ε_D + ε_A and, for one guard, the value's bounds: the output fields every
    forest answer shares."""
    if game.guards == 1:
        response = defender_best_response(
            game, attacker, should_stop=context.should_stop, candidates=defender
        )
        guards, epsilon_attacker, certified = response.action, response.total, True
    else:
        positions, epsilon_attacker = greedy_defender_response(game, attacker, seed=seed)
        guards, certified = positions.tolist(), False
    return {
        "attacker_exploitability": epsilon_attacker,
        "duality_gap": epsilon_defender + epsilon_attacker,
        "gap_certified": certified,
        "value_bounds": [-epsilon_defender, epsilon_attacker] if certified else None,
        "defender_best_response": [list(position) for position in guards],
    }


def forest_output(
    params: ForestSolveVariant,
    context: JobContext,
    data: ForestData,
    game: ForestGame,
    defender: torch.Tensor,
    attacker: torch.Tensor,
    response: ForestBestResponse,
    value: float,
    started: float,
    **algorithm_fields: Any,
) -> ForestSolveOutput:
    """What every forest solver answers (samples, both best responses and the gap, value) and
    `strategy.png`, plus its own fields."""
    context.progress(0.95, "evaluating: the defender's best response to the attacker samples (ε_A)", {})
    gap = duality(game, attacker, response.total, context, seed=params.params.seed, defender=defender)
    obu = opponent_best_response_utility(
        game, MixedStrategy(defender), generator=torch.Generator().manual_seed(params.params.seed)
    )
    title = (
        f"{heading(params)}\nε_D = {number(response.total)}, ε_A = "
        f"{number(gap['attacker_exploitability'])}, value = {number(value)}"
    )
    _picture(data, game, defender, attacker, response.point, title).save(context.save_artifact, "strategy")
    return ForestSolveOutput(
        **gap,
        algorithm=params.algorithm,
        guards=params.guards,
        lumberjacks=params.lumberjacks,
        defender=_strategy_out(defender),
        attacker=_strategy_out(attacker),
        exploitability=response.total,
        best_response=[list(stop) for stop in response.action],
        value=value,
        wall_time_s=time.monotonic() - started,
        params={**params.params.model_dump(), "samples": defender.shape[0]},
        opponent_best_response_utility=obu,
        **algorithm_fields,
    )


def evaluate_forest(params: ForestEvaluateInput, context: JobContext) -> ForestEvaluateOutput:
    started = time.monotonic()
    samples = torch.tensor(params.defender.polar(), dtype=torch.float64)  # [S, m, 2]
    data = context.forest(params.forest)
    game = build_forest_game(data, samples.shape[1], params.lumberjacks, params.params)
    context.progress(0.1, f"evaluating {samples.shape[0]} defender samples ({params.method})", {})
    attacker = None if params.attacker is None else torch.tensor(params.attacker.polar(), dtype=torch.float64)
    exact = (  # the attacker's own stops are scored too, as a solve's are
        forest_exploitability(game, samples, should_stop=context.should_stop, candidates=attacker)
        if params.method in ("exact", "both")
        else None
    )
    evolutionary = (
        evolutionary_exploitability(game, samples, seed=params.params.seed)
        if params.method in ("evolutionary", "both")
        else None
    )
    chosen = exact or evolutionary
    assert chosen is not None
    gap: dict[str, Any] = {}
    if attacker is not None:
        context.progress(0.6, f"evaluating {attacker.shape[0]} attacker samples: ε_A and the duality gap", {})
        gap = duality(game, attacker, chosen.total, context, seed=params.params.seed, defender=samples)
        # the evolutionary search's ε_D is a lower bound too: only the exact one certifies
        gap["gap_certified"] = gap["gap_certified"] and exact is not None
        if not gap["gap_certified"]:
            gap["value_bounds"] = None
        gap["value"] = sample_value(game, samples, attacker)
    shown = (("attacker_exploitability", "ε_A"), ("value", "value"))
    numbers = [f"ε_D = {number(chosen.total)}"] + [
        f"{label} = {number(gap[field])}" for field, label in shown if field in gap
    ]
    method = "exact" if exact is not None else "evolutionary"
    title = f"forest.evaluate ({method}): m = {samples.shape[1]}, n = {params.lumberjacks}\n" + ", ".join(
        numbers
    )
    _picture(data, game, samples, attacker, chosen.point, title).save(context.save_artifact, "strategy")
    return ForestEvaluateOutput(
        exploitability=chosen.total,
        best_response=[list(chosen.point)] * params.lumberjacks,
        per_lumberjack=chosen.value,
        method=params.method,
        evolutionary_exploitability=evolutionary.total if evolutionary is not None else None,
        wall_time_s=time.monotonic() - started,
        **gap,
    )
