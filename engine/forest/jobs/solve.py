"""`forest.solve` (DLP, DeepFP, the double oracle, OptGradFP and its baselines) and
`forest.evaluate`: the forest security game (SPEC §2).

Every solver answers the same output (`forest_output`): samples of both sides, the exact
attacker best response and ε_D, the defender's best response and ε_A with the duality gap (a
certificate for one guard), the value and `strategy.png` (with `strategy.svg`: media/plots.py),
plus fields of its own; the iterative solvers add `convergence.png` and `.svg`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from engine.forest.amortised import (
    ForestPolicyTrainer,
    PolicyTrainingConfig,
    load_policy,
    policy_strategy,
)
from engine.forest.cnn import ForestCNN, FreeParameters, LogitNormalPolicy, forest_image
from engine.forest.deepfp import forest_deepfp_solver
from engine.forest.dlp import DLPConfig, DLPSolver
from engine.forest.double_oracle import DoubleOracleConfig, ForestDoubleOracle, mix_samples
from engine.forest.exploitability import (
    ForestBestResponse,
    defender_best_response,
    evolutionary_exploitability,
    frequencies,
    sample_value,
)
from engine.forest.exploitability import exploitability as forest_exploitability
from engine.forest.game import Forest, ForestGame, polar_to_cartesian
from engine.forest.optgradfp import FOREST_SETTINGS
from engine.forest.oracle import greedy_defender_response
from engine.forest.reweight import least_exploitable_mix
from engine.game import MixedStrategy
from engine.jobs.context import JobContext, clamped_seconds, run_with_context, scaled
from engine.solvers.base import Budget
from engine.solvers.deepfp import DeepFPConfig
from engine.solvers.exploitability import opponent_best_response_utility
from engine.solvers.optgradfp import PolicyGradientConfig, PolicyGradientFP
from media.plots import Panel, Picture, number, plot_curves, plot_forest
from media.records import ForestData
from schemas.forests import (
    POLICY_GRADIENT_ALGORITHMS,
    DeepFPParams,
    ForestEvaluateInput,
    ForestEvaluateOutput,
    ForestParams,
    ForestSolveInput,
    ForestSolveOutput,
    MixSupport,
    StrategyOut,
)

DOUBLE_ORACLE_SAMPLES = 20_000
"""at least this many samples of a double oracle's mixes: their supports run to hundreds of points,
and what it certifies is the mixes rounded to the samples, which coarse rounding makes worse (F1's
282-point mix lost 1.7% of ε_D at 20,000 before rounding was certified too). The samples repeat
points, which the evaluator merges."""
MAX_OUTPUT_POSITIONS = 200_000
"""samples × resources of one side in an output, as an input strategy may hold"""
PICTURE_POSITIONS = 400
"""positions of each side drawn in strategy.png (samples evenly thinned): enough to see the mix, few
enough to see the forest and keep strategy.svg small"""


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


def _heading(params: ForestSolveInput) -> str:
    """What a forest.solve picture's title starts with: the algorithm (and model), m and n."""
    algorithm = params.algorithm + (f" ({params.model})" if params.algorithm == "policy" else "")
    return f"forest.solve {algorithm}: m = {params.guards}, n = {params.lumberjacks}"


def solve_forest_dlp(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    solver = DLPSolver(game, DLPConfig(samples=params.params.samples, seed=params.params.seed))
    context.progress(0.05, "dlp: building the 1440 × 1440 bin payoff matrix and solving the LP", {})
    run_with_context(solver, Budget(max_iterations=1), context, "dlp")
    defender_mix, attacker_mix = solver.strategy()
    defender, attacker = defender_mix.samples, attacker_mix.samples  # [S, 1, 2] each
    context.progress(0.7, "evaluating: exact best responses of both sides", {"lp_value": solver.value})
    attacker_response = forest_exploitability(
        game, defender, should_stop=context.should_stop, candidates=attacker
    )
    value = sample_value(game, defender, attacker)
    assert solver.defender_mix is not None
    bins = solver.defender_mix.reshape(solver.config.angular_bins, solver.config.radial_bins)
    return forest_output(
        params,
        context,
        data,
        game,
        defender,
        attacker,
        attacker_response,
        value,
        started,
        lp_value=solver.value,
        bin_probabilities=bins.tolist(),
    )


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
    params: ForestSolveInput,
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
        f"{_heading(params)}\nε_D = {number(response.total)}, ε_A = "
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


def deepfp_exact_fraction(settings: DeepFPParams) -> float:
    """The attacker's `exact_fraction`: as asked, else 1 where the defender answers the whole belief
    too (the guard tally), else 0.25, the best of the sweeps with Algorithm 3 (BENCHMARKS)."""
    if settings.exact_fraction is not None:
        return settings.exact_fraction
    return 1.0 if settings.guard_oracle == "exact" else 0.25


def solve_forest_deepfp(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """DeepFP (Algorithm 2 with the oracle of Algorithm 3), then the exact evaluator on its beliefs."""
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    settings = params.deepfp
    config = DeepFPConfig(
        max_games=settings.games,
        memory_fraction=settings.memory_fraction,
        exact_fraction=deepfp_exact_fraction(settings),
        reward_model=settings.reward_model,
        model_pretrain_steps=settings.model_pretrain_steps,
        seed=params.params.seed,
    )
    solver = forest_deepfp_solver(
        game,
        config,
        oracle_batch=settings.oracle_batch,
        evaluate_every=settings.evaluate_every,
        eval_samples=settings.evaluation_samples,
        should_stop=context.should_stop,
        exact_guard=settings.guard_oracle == "exact",
    )
    budget = Budget(max_iterations=settings.games, max_seconds=settings.max_seconds)
    result = run_with_context(solver, budget, context, "deepfp", report=scaled(context.progress, 0.9))
    defender_belief, attacker_belief = solver.strategy()
    defender = _belief_samples(defender_belief, params.params.samples)  # [S, m, 2]
    attacker = _belief_samples(attacker_belief, params.params.samples)  # [S, n, 2]
    belief_epsilon, reweighting_s, response = None, 0.0, None
    # within what the loop left of the deadline: play that ran into it leaves no time to reweight
    reweight_seconds = clamped_seconds(settings.reweight_seconds, context, "deepfp reweighting")
    if reweight_seconds > 0:
        context.progress(0.9, "reweighting the belief: the least exploitable mix over its placements", {})
        reweighting_started = time.perf_counter()
        placements, frequency = frequencies(defender)
        mix = least_exploitable_mix(
            game,
            placements,
            frequency,
            torch.unique(attacker.reshape(-1, 2).double(), dim=0),  # [L, 2] the stops the attacker played
            reweight_seconds,
            should_stop=context.should_stop,
        )
        belief_epsilon = mix.average_exploitability
        if mix.exploitability < belief_epsilon:  # kept only if still better once rounded to samples
            candidate = mix_samples(mix.placements, mix.probabilities.numpy(), params.params.samples)
            scored = forest_exploitability(
                game, candidate, should_stop=context.should_stop, candidates=attacker
            )
            if scored.total < belief_epsilon:
                defender, response = candidate, scored
        reweighting_s = time.perf_counter() - reweighting_started
    context.progress(
        0.95 if reweight_seconds > 0 else 0.9,
        f"evaluating: the exact best response to {params.params.samples} belief samples",
        {},
    )
    evaluation_started = time.perf_counter()
    if response is None:
        response = forest_exploitability(game, defender, should_stop=context.should_stop, candidates=attacker)
    value = sample_value(game, defender, attacker)
    solver.timings.evaluation += time.perf_counter() - evaluation_started
    convergence = [
        {"games": float(point.games), "elapsed_s": point.elapsed_s, **point.metrics}
        for point in solver.history
    ]
    convergence.append(
        {
            "games": float(solver.games),
            "elapsed_s": result.elapsed_s,
            "exploitability": response.total,
            "reward_defender": value,
            "reward_attacker": -value,
        }
    )
    _convergence_picture(convergence, _heading(params)).save(context.save_artifact, "convergence")
    return forest_output(
        params,
        context,
        data,
        game,
        defender,
        attacker,
        response,
        value,
        started,
        games=solver.games,
        belief_exploitability=belief_epsilon,
        stop_reason=result.stop_reason,
        game_model_error=solver.model_error if math.isfinite(solver.model_error) else None,
        convergence=convergence,
        timings={**solver.timings.as_dict(), "reweighting": reweighting_s},
    )


def solve_forest_double_oracle(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """The double oracle (m = 1): restricted LPs grown by exact best responses until the certified
    gap is within the tolerance, then the exact evaluator on samples of its mixes."""
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    settings = params.double_oracle
    samples = max(params.params.samples, DOUBLE_ORACLE_SAMPLES)
    samples = min(samples, max(params.params.samples, MAX_OUTPUT_POSITIONS // params.lumberjacks))
    solver = ForestDoubleOracle(
        game,
        DoubleOracleConfig(tolerance=settings.tolerance, samples=samples, responses=settings.responses),
        should_stop=context.should_stop,
    )
    budget = Budget(max_iterations=settings.max_iterations, max_seconds=settings.max_seconds)
    result = run_with_context(solver, budget, context, "double_oracle", report=scaled(context.progress, 0.85))
    context.progress(0.85, f"evaluating: the exact best responses to {samples} samples of each mix", {})
    defender_mix, attacker_mix = solver.strategy()
    defender, attacker = defender_mix.samples, attacker_mix.samples  # [S, 1, 2], [S, n, 2]
    response = forest_exploitability(game, defender, should_stop=context.should_stop, candidates=attacker)
    (guards, guard_probabilities), (stops, stop_probabilities) = solver.mixes()
    value = sample_value(game, defender, attacker)  # exact for the mixes as the samples round them
    support = MixSupport(
        guards=guards.tolist(),
        guard_probabilities=guard_probabilities.tolist(),
        stops=stops.tolist(),
        stop_probabilities=stop_probabilities.tolist(),
        duality_gap=solver.gap,
        value_bounds=[game.lumberjacks * solver.lower, game.lumberjacks * solver.upper],
    )
    _gap_picture(result.curve, _heading(params)).save(context.save_artifact, "convergence")
    return forest_output(
        params,
        context,
        data,
        game,
        defender,
        attacker,
        response,
        value,
        started,
        iterations=result.iterations,
        stop_reason=result.stop_reason,
        convergence=result.curve,
        support=support,
    )


def _gap_picture(curve: list[dict[str, float]], title: str) -> Picture:
    return plot_curves(
        [
            Panel(
                "duality gap ε_D + ε_A: certified (fine searches), else screening",
                "ε_D + ε_A",
                [(p["iteration"], p.get("duality_gap", p["screening_gap"])) for p in curve],
            ),
            Panel(
                "the value's lower bound -ε_D",
                "-ε_D",
                [(p["iteration"], p["value_lower"]) for p in curve if "value_lower" in p],
            ),
            Panel(
                "the value's upper bound ε_A",
                "ε_A",
                [(p["iteration"], p["value_upper"]) for p in curve if "value_upper" in p],
            ),
        ],
        x_label="iterations",
        title=title,
    )


def _belief_samples(belief: MixedStrategy, count: int) -> torch.Tensor:
    """Exactly `count` samples of an empirical belief. Fictitious play with exact oracles repeats a
    few hundred actions: then the samples are the distinct actions in counts rounded from their
    frequencies (`mix_samples`), which even thinning of a cycling play would misweight (so also
    when fewer games were played than `count`). Otherwise evenly thinned."""
    distinct, probability = frequencies(belief.samples)
    if distinct.shape[0] <= count:
        return mix_samples(distinct, probability.numpy(), count)
    return belief.thinned(count).samples


def _convergence_picture(convergence: list[dict[str, float]], title: str) -> Picture:
    return plot_curves(
        [
            Panel(
                "exploitability ε_D (exact, on the defender's belief)",
                "ε_D",
                [(point["games"], point["exploitability"]) for point in convergence],
            ),
            Panel(
                "expected attacker reward E[r_A] under both beliefs",
                "E[r_A]",
                [(point["games"], point["reward_attacker"]) for point in convergence],
            ),
        ],
        x_label="games",
        title=title,
    )


FREE_LEARNING_RATE = 0.3
"""α for `policy: "free"` unless the request sets one: Table 5.1's rates move a CNN's many weights, and
on the four free means and deviations of one guard they moved nothing in 400 episodes (F1, m = n = 1:
ε_D 238.1 before and after at α = 5e-4; 192.6 at 0.3)"""


def policy_gradient_config(params: ForestSolveInput) -> PolicyGradientConfig:
    """The algorithm's Table 5.1 settings, with what the request sets instead."""
    settings, table = params.policy_gradient, FOREST_SETTINGS[params.algorithm]

    def chosen(value: Any, default: Any) -> Any:
        return default if value is None else value

    return replace(
        table,
        episodes=settings.episodes,
        seed=params.params.seed,
        samples=chosen(settings.samples, table.samples),
        batch=chosen(settings.batch, table.batch),
        memory=chosen(settings.memory, table.memory),
        learning_rate=chosen(
            settings.learning_rate, table.learning_rate if settings.policy == "cnn" else FREE_LEARNING_RATE
        ),
        best_response_steps=chosen(settings.best_response_steps, table.best_response_steps),
    )


def solve_forest_policy_gradient(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """OptGradFP or one of its baselines (chapter 5): logit-normal policies for this forest trained
    by policy gradients; the answer is samples of the final policies, evaluated exactly."""
    started = time.monotonic()
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    image = forest_image(game.forest)  # [1, 1, 120, 120]
    network = ForestCNN if params.policy_gradient.policy == "cnn" else FreeParameters
    config = policy_gradient_config(params)
    solver = PolicyGradientFP(
        game,
        (
            lambda: LogitNormalPolicy(network(params.guards), image),
            lambda: LogitNormalPolicy(network(params.lumberjacks), image),
        ),
        config,
    )
    budget = Budget(max_iterations=config.episodes, max_seconds=params.policy_gradient.max_seconds)
    report = scaled(context.progress, 0.85)
    result = run_with_context(solver, budget, context, params.algorithm, report=report)
    context.progress(0.85, "evaluating: the attacker's exact best response to the final policy", {})
    defender_mix, attacker_mix = solver.strategy(params.params.samples)
    defender, attacker = defender_mix.samples, attacker_mix.samples  # [S, m, 2], [S, n, 2]
    response = forest_exploitability(game, defender, should_stop=context.should_stop, candidates=attacker)
    value = sample_value(game, defender, attacker)
    _policy_gradient_picture(result.curve, _heading(params)).save(context.save_artifact, "convergence")
    return forest_output(
        params,
        context,
        data,
        game,
        defender,
        attacker,
        response,
        value,
        started,
        iterations=result.iterations,
        stop_reason=result.stop_reason,
        convergence=result.curve,
    )


def _policy_gradient_picture(curve: list[dict[str, float]], title: str) -> Picture:
    return plot_curves(
        [
            Panel(
                "opponent's best-response utility (OBU, k = 25) of the defender's policy",
                "OBU",
                [(point["iteration"], point["obu"]) for point in curve if "obu" in point],
            ),
            Panel(
                "the defender's mean reward in the episode's games",
                "E[r_D]",
                [(point["iteration"], point["reward_defender"]) for point in curve if "obu" in point],
            ),
        ],
        x_label="episodes",
        title=title,
    )


def solve_forest_policy(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    """A trained defender policy (`policy.train`, or shipped) answers for this forest at once: one
    batched CNN pass over `symmetries` views of the forest (`policy_strategy`), then the exact
    evaluator. The attacker's side is its exact best response (all n lumberjacks at the best
    stop), so `value` is -ε_D.

    With `refine`, the policy's own answer is scored exactly first, and kept if the refined one is
    not lower: descent follows a soft, sampled estimate of ε_D, so its last step can end above its
    start (G7 and G8 at 500 steps, BENCHMARKS), and a refined answer must never be the worse one."""
    started = time.monotonic()
    assert params.model is not None  # the schema requires it for 'policy'
    net = registered_policy(context, params.model, params.guards, params.lumberjacks, params.params, "model")
    data = context.forest(params.forest)
    game = build_forest_game(data, params.guards, params.lumberjacks, params.params)
    refined: dict[str, Any] = {}
    unrefined: tuple[torch.Tensor, ForestBestResponse] | None = None
    symmetries, samples, seed = params.symmetries, params.params.samples, params.params.seed
    if params.refine.steps:
        own_started = time.perf_counter()
        own = policy_strategy(net, game, samples, seed, symmetries)
        own_ms = 1000 * (time.perf_counter() - own_started)
        context.progress(0.02, f"{params.model}: scoring its own answer exactly before refining it", {})
        unrefined = own, forest_exploitability(game, own, should_stop=context.should_stop)
        net, refined = refine_policy(net, game, params, context)
        refined["unrefined_exploitability"] = unrefined[1].total
    model_started = time.perf_counter()
    defender = policy_strategy(net, game, samples, seed, symmetries)  # [S, m, 2]
    model_ms = 1000 * (time.perf_counter() - model_started)
    done = f"refined in {refined['iterations']} steps, " if refined else ""
    context.progress(0.9, f"{params.model}: {done}strategy in {model_ms:.0f} ms; evaluating it exactly", {})
    response = forest_exploitability(game, defender, should_stop=context.should_stop)
    if unrefined is not None:
        refined["refined_exploitability"] = response.total
    if unrefined is not None and unrefined[1].total <= response.total:
        context.progress(
            0.92,
            f"refined ε_D {number(response.total)} is not below the policy's own "
            f"{number(unrefined[1].total)}: answering with the policy's own strategy",
            {},
        )
        defender, response = unrefined
        model_ms = own_ms  # the answer is the policy's own pass
        refined["refinement_kept"] = False
    elif unrefined is not None:
        refined["refinement_kept"] = True
    attacker = torch.tensor([response.action], dtype=torch.float64)  # [1, n, 2]
    value = sample_value(game, defender, attacker)
    return forest_output(
        params,
        context,
        data,
        game,
        defender,
        attacker,
        response,
        value,
        started,
        model_time_ms=model_ms,
        **refined,
    )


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


def refine_policy(
    net: ForestCNN, game: ForestGame, params: ForestSolveInput, context: JobContext
) -> tuple[ForestCNN, dict[str, Any]]:
    """`params.refine.steps` steps of exploitability descent on this forest alone, from a copy of the
    policy's net -> (the refined net, forest_output's iterations, stop_reason and convergence). The
    descent runs on the mixture of the net's answers for `params.symmetries` views of the forest, the
    strategy it then answers with, so the refined net learns what it will serve (BENCHMARKS: at m = 8,
    50 steps on eight views reach 0.77× the one-view ε_D on the held-out forests they were chosen on,
    0.99× on twelve never used). The convergence
    picture is saved as the other iterative solvers' is."""
    settings = params.refine
    config = PolicyTrainingConfig(
        guards=params.guards,
        lumberjacks=params.lumberjacks,
        trainer="descent",
        episodes=settings.steps,
        forests_per_episode=1,
        batch=settings.batch,
        learning_rate=settings.learning_rate,
        pool=net.pool,
        symmetries=params.symmetries,
        seed=params.params.seed,
    )
    trainer = ForestPolicyTrainer([game], config, should_stop=context.should_stop, defender=net)
    report = scaled(
        lambda fraction, message, metrics: context.progress(0.05 + fraction, message, metrics), 0.8
    )
    budget = Budget(max_iterations=settings.steps, max_seconds=settings.max_seconds)
    result = run_with_context(trainer, budget, context, "refining", report=report)
    plot_curves([descent_panel(result.curve, "this forest")], x_label="steps", title=_heading(params)).save(
        context.save_artifact, "convergence"
    )
    refined = {
        "iterations": result.iterations,
        "stop_reason": result.stop_reason,
        "convergence": result.curve,
    }
    return trainer.defender.eval(), refined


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


FOREST_SOLVERS: dict[str, Callable[[ForestSolveInput, JobContext], ForestSolveOutput]] = {
    "dlp": solve_forest_dlp,
    "deepfp": solve_forest_deepfp,
    "double_oracle": solve_forest_double_oracle,
    **{name: solve_forest_policy_gradient for name in POLICY_GRADIENT_ALGORITHMS},
    "policy": solve_forest_policy,
}
"""forest.solve's algorithms by name (`ForestSolveInput.algorithm`)"""


def solve_forest(params: ForestSolveInput, context: JobContext) -> ForestSolveOutput:
    return FOREST_SOLVERS[params.algorithm](params, context)


