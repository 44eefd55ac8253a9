"""`coverage.solve` and `coverage.evaluate`: the drone coverage games (SPEC §3, chapter 7).

Both build the `CoverageForest` from the input (an inline forest, projected when geographic, or a
stored forest's disc and trees), then:

- surveillance: one of `SURVEILLANCE_ALGORITHMS` (`engine.coverage.search`) searches m drone placements; the
  answer is its best placement and r_D,1p;
- adversarial: `coverage_deepfp_solver` plays m drones against n lumberjacks; the answer is both
  beliefs as samples, ε_D of the defender's (`engine.coverage.exploitability.exploitability`), the best
  response, and the expected rewards under both strategies (never with the μ term).

`coverage.evaluate` scores given samples the same way, on the same thinned samples, so evaluating a
solve's samples reproduces its numbers. Both save `coverage.png` and `coverage.svg`
(media/plots.py).

Over 400 lines on purpose: the family's two handlers share the forest building, the evaluation
and the pictures, and read best as one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from engine.coverage.deepfp import CoverageDeepFP, CoverageDeepFPConfig, coverage_deepfp_solver
from engine.coverage.exploitability import CoverageBestResponse, exploitability, point_values, thin
from engine.coverage.field import Grid
from engine.coverage.game import AdversarialCoverageGame, SurveillanceGame, clamp_drones
from engine.coverage.inputs import BuiltForest, coverage_forest, stored_coverage_forest
from engine.coverage.rewards import CoverageParams, sensing_quality
from engine.coverage.search import SURVEILLANCE_ALGORITHMS, service_config
from engine.jobs.context import JobContext, clamped_seconds, run_with_context, scaled
from engine.solvers.base import Budget
from media.plots import Disc, Picture, number, plot_coverage
from schemas.coverage import (
    AdversarialDeepFP,
    CoverageEvaluateInput,
    CoverageEvaluateOutput,
    CoverageForestInput,
    CoverageGameParams,
    CoverageProjection,
    CoverageSolveInput,
    CoverageSolveOutput,
    CoverageStrategy,
    GeneticSurveillance,
    GradientSurveillance,
)
from schemas.geometry import Projection
from schemas.job_types import JOB_TYPES

EVALUATION_RESERVE_S = 120.0
"""of coverage.solve's soft time limit, kept for the evaluation and the picture after the search"""
EXPLOITABILITY_SAMPLES = 1000
"""defender samples ε_D is computed over (evenly thinned): solve and evaluate alike"""
REWARD_SAMPLES = 1000
"""samples of each side the expected rewards of two mixed strategies are computed over"""
PICTURE_SAMPLES = 300
"""samples of each side drawn in coverage.png (the drones' as a raster, the lumberjacks' as points)"""


def build_forest(forest: str | CoverageForestInput, bins: int, context: JobContext) -> BuiltForest:
    grid = Grid(bins)
    if isinstance(forest, str):
        return stored_coverage_forest(context.forest(forest), grid)
    return coverage_forest(forest, grid)


def game_params(params: CoverageGameParams) -> CoverageParams:
    return CoverageParams(**params.model_dump())


def _projection_out(projection: Projection | None) -> CoverageProjection | None:
    if projection is None:
        return None
    return CoverageProjection(
        lon0=projection.lon0,
        lat0=projection.lat0,
        scale=projection.scale,
        metres_per_unit=projection.metres_per_unit,
    )


def _lonlat(points: list[list[list[float]]], projection: Projection | None) -> list[list[list[float]]] | None:
    """samples[k][i] = [x, y(, h)] -> [lon, lat(, h)] (None without a projection)."""
    if projection is None:
        return None
    return [[[*projection.inverse(p[0], p[1]), *p[2:]] for p in sample] for sample in points]


def _square(points: list[list[list[float]]], projection: Projection | None) -> list[list[list[float]]]:
    """samples given in lon/lat -> [-1, 1]² (as `_lonlat`'s inverse)."""
    assert projection is not None  # the schema asks lon/lat samples for a geographic forest
    return [[[*projection.forward(p[0], p[1]), *p[2:]] for p in sample] for sample in points]


def strategy_out(samples: Tensor, projection: Projection | None) -> CoverageStrategy:
    listed = samples.tolist()
    return CoverageStrategy(samples=listed, samples_lonlat=_lonlat(listed, projection))


def repeat_to(samples: Tensor, count: int) -> Tensor:
    """At least `count` samples of the empirical distribution `samples` [S, ...]: evenly thinned to
    `count` when there are more, else each one repeated equally often (the same distribution)."""
    if samples.shape[0] >= count:
        return thin(samples, count)
    return samples.repeat_interleave(math.ceil(count / samples.shape[0]), dim=0)


def mixed_rewards(game: AdversarialCoverageGame, defender: Tensor, attacker: Tensor) -> tuple[float, float]:
    """(E r_D, E r_A) when both play their samples independently: r_A = Σ_j V(p_j)(2 E_D[escape] - 1)
    per lumberjack (a lumberjack's score depends on its own position and the drones only)."""
    drones = clamp_drones(thin(defender, REWARD_SAMPLES).to(torch.float64))
    lumberjacks = thin(attacker, REWARD_SAMPLES).to(torch.float64)  # [S, n, 2]
    with torch.no_grad():
        scores = point_values(game, drones, lumberjacks.reshape(-1, 2))  # clamps the points itself
    r_attacker = float(scores.reshape(lumberjacks.shape[:2]).sum(-1).mean())
    return -r_attacker, r_attacker


def _discs(drones: Tensor, params: CoverageParams) -> list[Disc]:
    """Each drone of samples [S, m, 3] as (x, y, radius h·tan θ, quality P_H(h))."""
    flat = clamp_drones(drones.to(torch.float64)).reshape(-1, 3)
    quality = sensing_quality(flat[:, 2], params)
    return [
        (float(x), float(y), float(h) * params.tan_view, float(q))
        for (x, y, h), q in zip(flat.tolist(), quality.tolist(), strict=True)
    ]


def _picture(
    built: BuiltForest,
    params: CoverageParams,
    defender: Tensor,
    attacker: Tensor | None,
    best_response: list[list[float]] | None,
    title: str,
) -> Picture:
    shown = thin(defender, PICTURE_SAMPLES)
    projection = built.projection
    return plot_coverage(
        built.forest.mass.numpy(),
        built.rings,
        discs=_discs(shown, params),
        samples=shown.shape[0],
        lumberjacks=[] if attacker is None else thin(attacker, PICTURE_SAMPLES).reshape(-1, 2).tolist(),
        best_response=best_response or [],
        chop_radius=params.chop_radius,
        title=title,
        unit="" if projection is None else f"1 unit = {projection.metres_per_unit:.0f} m",
    )


def _numbers(fields: dict[str, Any]) -> str:
    """The title's second line: a surveillance answer's reward, an adversarial one's ε_D and rewards."""
    shown = []
    if "reward" in fields:
        shown.append(f"reward = {number(fields['reward'])}")
        if "coverage_fraction" in fields:
            shown[-1] += f" ({100 * fields['coverage_fraction']:.1f}% of the trees)"
    if "exploitability" in fields:
        shown.append(f"ε_D = {number(fields['exploitability'])}")
    if "rewards" in fields:
        r_defender, r_attacker = fields["rewards"]
        shown.append(f"r_D = {number(r_defender)}, r_A = {number(r_attacker)}")
    return ", ".join(shown)


def _response_fields(response: CoverageBestResponse, projection: Projection | None) -> dict[str, Any]:
    action = [list(point) for point in response.action]
    lonlat = None if projection is None else [list(projection.inverse(x, y)) for x, y in action]
    return {"exploitability": response.total, "best_response": action, "best_response_lonlat": lonlat}


# --- coverage.solve ---------------------------------------------------------------------------------


@dataclass
class _Search:
    """What a solve's search part returns to the common output."""

    defender: Tensor
    attacker: Tensor | None
    iterations: int
    stop_reason: str
    seconds: float
    convergence: list[dict[str, float]]
    timings: dict[str, float]
    fields: dict[str, Any]


def search_seconds(requested: float, context: JobContext) -> float:
    """The search's wall-clock budget: as asked, within the job type's soft limit less the reserve
    (library use too) and within the job's deadline (a deployment's lower limit)."""
    seconds = min(requested, JOB_TYPES["coverage.solve"].soft_time_limit_s - EVALUATION_RESERVE_S)
    return clamped_seconds(seconds, context, "coverage.solve search")


def _surveillance(
    params: GeneticSurveillance | GradientSurveillance,
    built: BuiltForest,
    rules: CoverageParams,
    context: JobContext,
    seconds: float,
) -> _Search:
    game = SurveillanceGame(built.forest, params.drones, rules)
    overrides: dict[str, Any] = {"seed": params.seed}
    if params.budget.iterations is not None:
        overrides["iterations"] = params.budget.iterations
    if params.budget.gradient_steps is not None:
        overrides["gradient_steps"] = params.budget.gradient_steps
    if params.population is not None:
        overrides["restarts" if params.algorithm.startswith("ga-") else "population"] = params.population
    config = service_config(params.algorithm, **overrides)
    context.progress(0.02, f"{params.algorithm}: searching {params.drones} drone placements", {})
    solver = SURVEILLANCE_ALGORITHMS[params.algorithm](game, config)
    steps = int(getattr(solver, "total_steps", config.iterations))
    budget = Budget(max_iterations=max(steps, 1), max_seconds=seconds)
    result = run_with_context(
        solver, budget, context, params.algorithm, report=scaled(context.progress, 0.95)
    )
    placement = solver.strategy()[0].samples  # [1, m, 3]
    with torch.no_grad():
        reward = float(game.coverage(placement.to(torch.float64))[0])
    total = built.forest.total
    return _Search(
        defender=placement,
        attacker=None,
        iterations=result.iterations,
        # a search is `done` once its iterations are spent: that is no convergence
        stop_reason="iterations" if result.stop_reason == "converged" else result.stop_reason,
        seconds=result.elapsed_s,
        convergence=result.curve,
        timings={"search": result.elapsed_s},
        fields={"reward": reward, "coverage_fraction": reward / total if total > 0 else 0.0},
    )


def _adversarial(
    params: AdversarialDeepFP, built: BuiltForest, rules: CoverageParams, context: JobContext, seconds: float
) -> _Search:
    game = AdversarialCoverageGame(built.forest, params.drones, params.lumberjacks, rules)
    settings: dict[str, Any] = {
        "seed": params.seed,
        "best_response": params.best_response,
        "reward_model": params.reward_model,
    }
    if params.best_response == "pop" and params.population is not None:
        settings["population"] = params.population
    if params.budget.iterations is not None:
        settings["iterations"] = params.budget.iterations
    if params.budget.inner_steps is not None:
        settings["inner_steps"] = params.budget.inner_steps
    config = CoverageDeepFPConfig.service(**settings)
    context.progress(0.02, f"deepfp: {params.drones} drones against {params.lumberjacks} lumberjacks", {})
    solver = coverage_deepfp_solver(game, config, should_stop=context.should_stop)
    budget = Budget(max_iterations=config.iterations, max_seconds=seconds)
    result = run_with_context(solver, budget, context, "deepfp", report=scaled(context.progress, 0.85))
    defender_belief, attacker_belief = solver.strategy()
    defender = repeat_to(defender_belief.samples, params.samples)
    attacker = repeat_to(attacker_belief.samples, params.samples)
    context.progress(0.85, f"evaluating: the attacker's best response ({params.method})", {})
    started = time.perf_counter()
    response = exploitability(
        game,
        defender,
        params.method,
        should_stop=context.should_stop,
        max_samples=EXPLOITABILITY_SAMPLES,
        seed=params.seed,
    )
    context.progress(0.95, "evaluating: the expected rewards", {"exploitability": response.total})
    r_defender, r_attacker = mixed_rewards(game, defender, attacker)
    evaluation = time.perf_counter() - started
    history: list[dict[str, float]] = []
    timings: dict[str, float] = {}
    if isinstance(solver, CoverageDeepFP):
        history = [
            {"iteration": float(point.iteration), "elapsed_s": point.elapsed_s, **point.metrics}
            for point in solver.history
        ]
        timings = solver.timings.as_dict()
    history.append(
        {
            "iteration": float(result.iterations),
            "elapsed_s": result.elapsed_s,
            "exploitability": response.total,
            "reward_defender": r_defender,
            "reward_attacker": r_attacker,
        }
    )
    timings["final_evaluation"] = evaluation
    return _Search(
        defender=defender,
        attacker=attacker,
        iterations=result.iterations,
        stop_reason=result.stop_reason,
        seconds=result.elapsed_s,
        convergence=history,
        timings=timings,
        fields={
            **_response_fields(response, built.projection),
            "rewards": [r_defender, r_attacker],
            "value": r_defender,
            "exploitability_method": response.method,
        },
    )


def solve_coverage(request: CoverageSolveInput, context: JobContext) -> CoverageSolveOutput:
    started, params = time.monotonic(), request.root
    lumberjacks = params.lumberjacks if isinstance(params, AdversarialDeepFP) else None
    context.progress(0.0, f"building the forest on {params.bins} × {params.bins} bins", {})
    built = build_forest(params.forest, params.bins, context)
    rules = game_params(params.params)
    seconds = search_seconds(params.budget.max_seconds, context)
    if isinstance(params, AdversarialDeepFP):
        search = _adversarial(params, built, rules, context, seconds)
    else:
        search = _surveillance(params, built, rules, context, seconds)
    title = f"coverage.solve {params.mode} {params.algorithm}: m = {params.drones}" + (
        f", n = {lumberjacks}" if lumberjacks else ""
    )
    title += f"\n{_numbers(search.fields)}"
    best = search.fields.get("best_response")
    picture = _picture(built, rules, search.defender, search.attacker, best, title)
    picture.save(context.save_artifact, "coverage")
    return CoverageSolveOutput(
        mode=params.mode,
        algorithm=params.algorithm,
        drones=params.drones,
        lumberjacks=lumberjacks,
        defender=strategy_out(search.defender, built.projection),
        attacker=None if search.attacker is None else strategy_out(search.attacker, built.projection),
        trees_total=built.forest.total,
        iterations=search.iterations,
        stop_reason=search.stop_reason,
        wall_time_s=time.monotonic() - started,
        solve_seconds=search.seconds,
        max_seconds=seconds,
        convergence=search.convergence,
        timings=search.timings,
        params=params.params.model_dump(),
        bins=params.bins,
        projection=_projection_out(built.projection),
        **search.fields,
    )


# --- coverage.evaluate ------------------------------------------------------------------------------


def evaluate_coverage(params: CoverageEvaluateInput, context: JobContext) -> CoverageEvaluateOutput:
    started = time.monotonic()
    context.progress(0.0, f"building the forest on {params.bins} × {params.bins} bins", {})
    built = build_forest(params.forest, params.bins, context)
    rules = game_params(params.params)
    projection = built.projection
    defender_samples = params.defender.samples
    if params.defender.coordinates == "lonlat":
        defender_samples = _square(defender_samples, projection)
    defender = torch.tensor(defender_samples, dtype=torch.float64)  # [S, m, 3]
    fields: dict[str, Any]
    attacker: Tensor | None = None
    best: list[list[float]] | None = None
    if params.mode == "surveillance":
        context.progress(0.1, f"scoring {defender.shape[0]} placements", {})
        game = SurveillanceGame(built.forest, defender.shape[1], rules)
        with torch.no_grad():
            rewards = game.coverage(defender)
        fields = {
            "reward": float(rewards.mean()),
            "sample_rewards": rewards.tolist(),
            "samples_used": len(rewards),
        }
    else:
        assert params.lumberjacks is not None and params.method is not None  # resolved by the schema
        adversarial = AdversarialCoverageGame(built.forest, defender.shape[1], params.lumberjacks, rules)
        context.progress(0.1, f"the attacker's best response ({params.method})", {})
        response = exploitability(
            adversarial,
            defender,
            params.method,
            should_stop=context.should_stop,
            max_samples=EXPLOITABILITY_SAMPLES,
            seed=params.seed,
        )
        fields = {
            **_response_fields(response, projection),
            "method": response.method,
            "samples_used": response.samples,
        }
        best = fields["best_response"]
        if params.attacker is not None:
            attacker_samples = params.attacker.samples
            if params.attacker.coordinates == "lonlat":
                attacker_samples = _square(attacker_samples, projection)
            attacker = torch.tensor(attacker_samples, dtype=torch.float64)
            context.progress(0.8, "the expected rewards against the attacker's samples", {})
            fields["rewards"] = list(mixed_rewards(adversarial, defender, attacker))
            fields["rewards_against"] = "attacker"
        else:
            fields["rewards"] = [-response.total, response.total]
            fields["rewards_against"] = "best_response"
    title = f"coverage.evaluate {params.mode}: m = {defender.shape[1]}" + (
        f", n = {params.lumberjacks}" if params.mode == "adversarial" else ""
    )
    title += f"\n{_numbers(fields)}"
    _picture(built, rules, defender, attacker, best, title).save(context.save_artifact, "coverage")
    return CoverageEvaluateOutput(
        mode=params.mode,
        trees_total=built.forest.total,
        wall_time_s=time.monotonic() - started,
        projection=_projection_out(projection),
        **fields,
    )


HANDLERS = {"coverage.solve": solve_coverage, "coverage.evaluate": evaluate_coverage}
