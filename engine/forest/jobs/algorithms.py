"""`forest.solve`'s algorithms as adapters: each plays its solver on the game and returns an `Answer`
(its strategies and its own fields); the driver (`engine/forest/jobs/solve.py`) adds what every
answer shares. One more algorithm is one more function here and a line in `ADAPTERS`."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from engine.forest.amortised import ForestPolicyTrainer, PolicyTrainingConfig, policy_strategy
from engine.forest.cnn import ForestCNN, FreeParameters, LogitNormalPolicy, forest_image
from engine.forest.deepfp import forest_deepfp_solver
from engine.forest.dlp import DLPConfig, DLPSolver
from engine.forest.double_oracle import DoubleOracleConfig, ForestDoubleOracle, mix_samples
from engine.forest.exploitability import ForestBestResponse, frequencies, sample_value
from engine.forest.exploitability import exploitability as forest_exploitability
from engine.forest.game import ForestGame
from engine.forest.jobs.shared import Answer, descent_panel, heading, registered_policy
from engine.forest.optgradfp import FOREST_SETTINGS
from engine.forest.reweight import least_exploitable_mix
from engine.game import MixedStrategy
from engine.jobs.context import JobContext, clamped_seconds, run_with_context, scaled
from engine.solvers.base import Budget
from engine.solvers.deepfp import DeepFPConfig
from engine.solvers.optgradfp import PolicyGradientConfig, PolicyGradientFP
from media.plots import Panel, Picture, number, plot_curves
from schemas.forests import (
    POLICY_GRADIENT_ALGORITHMS,
    DeepFPParams,
    DeepFPSolve,
    DLPSolve,
    DoubleOracleSolve,
    MixSupport,
    PolicyGradientSolve,
    PolicySolve,
)

DOUBLE_ORACLE_SAMPLES = 20_000
"""at least this many samples of a double oracle's mixes: their supports run to hundreds of points,
and what it certifies is the mixes rounded to the samples, which coarse rounding makes worse (F1's
282-point mix lost 1.7% of ε_D at 20,000 before rounding was certified too). The samples repeat
points, which the evaluator merges."""

MAX_OUTPUT_POSITIONS = 200_000
"""samples × resources of one side in an output, as an input strategy may hold"""


def dlp(params: DLPSolve, game: ForestGame, context: JobContext) -> Answer:
    solver = DLPSolver(game, DLPConfig(samples=params.params.samples, seed=params.params.seed))
    context.progress(0.05, "dlp: building the 1440 × 1440 bin payoff matrix and solving the LP", {})
    run_with_context(solver, Budget(max_iterations=1), context, "dlp")
    defender_mix, attacker_mix = solver.strategy()
    defender, attacker = defender_mix.samples, attacker_mix.samples  # [S, 1, 2] each
    context.progress(0.7, "evaluating: exact best responses of both sides", {"lp_value": solver.value})
    assert solver.defender_mix is not None
    bins = solver.defender_mix.reshape(solver.config.angular_bins, solver.config.radial_bins)
    return Answer(defender, attacker, fields={"lp_value": solver.value, "bin_probabilities": bins.tolist()})


def deepfp_exact_fraction(settings: DeepFPParams) -> float:
    """The attacker's `exact_fraction`: as asked, else 1 where the defender answers the whole belief
    too (the guard tally), else 0.25, the best of the sweeps with Algorithm 3 (BENCHMARKS)."""
    if settings.exact_fraction is not None:
        return settings.exact_fraction
    return 1.0 if settings.guard_oracle == "exact" else 0.25


def deepfp(params: DeepFPSolve, game: ForestGame, context: JobContext) -> Answer:
    """DeepFP (Algorithm 2 with the oracle of Algorithm 3), then the exact evaluator on its beliefs."""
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
    _convergence_picture(convergence, heading(params)).save(context.save_artifact, "convergence")
    return Answer(
        defender,
        attacker,
        response,
        value,
        {
            "games": solver.games,
            "belief_exploitability": belief_epsilon,
            "stop_reason": result.stop_reason,
            "game_model_error": solver.model_error if math.isfinite(solver.model_error) else None,
            "convergence": convergence,
            "timings": {**solver.timings.as_dict(), "reweighting": reweighting_s},
        },
    )


def double_oracle(params: DoubleOracleSolve, game: ForestGame, context: JobContext) -> Answer:
    """The double oracle (m = 1): restricted LPs grown by exact best responses until the certified
    gap is within the tolerance, then the exact evaluator on samples of its mixes."""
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
    (guards, guard_probabilities), (stops, stop_probabilities) = solver.mixes()
    support = MixSupport(
        guards=guards.tolist(),
        guard_probabilities=guard_probabilities.tolist(),
        stops=stops.tolist(),
        stop_probabilities=stop_probabilities.tolist(),
        duality_gap=solver.gap,
        value_bounds=[game.lumberjacks * solver.lower, game.lumberjacks * solver.upper],
    )
    _gap_picture(result.curve, heading(params)).save(context.save_artifact, "convergence")
    # the driver's value on these samples is exact for the mixes as the samples round them
    fields = {"stop_reason": result.stop_reason, "convergence": result.curve, "support": support}
    return Answer(defender, attacker, fields={"iterations": result.iterations, **fields})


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

def policy_gradient_config(params: PolicyGradientSolve) -> PolicyGradientConfig:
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


def policy_gradient(params: PolicyGradientSolve, game: ForestGame, context: JobContext) -> Answer:
    """OptGradFP or one of its baselines (chapter 5): logit-normal policies for this forest trained
    by policy gradients; the answer is samples of the final policies, evaluated exactly."""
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
    _policy_gradient_picture(result.curve, heading(params)).save(context.save_artifact, "convergence")
    fields = {"iterations": result.iterations, "stop_reason": result.stop_reason, "convergence": result.curve}
    return Answer(defender, attacker, fields=fields)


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


def policy(params: PolicySolve, game: ForestGame, context: JobContext) -> Answer:
    """A trained defender policy (`policy.train`, or shipped) answers for this forest at once: one
    batched CNN pass over `symmetries` views of the forest (`policy_strategy`), then the exact
    evaluator. The attacker's side is its exact best response (all n lumberjacks at the best
    stop), so `value` is -ε_D.

    With `refine`, the policy's own answer is scored exactly first, and kept if the refined one is
    not lower: descent follows a soft, sampled estimate of ε_D, so its last step can end above its
    start (G7 and G8 at 500 steps, BENCHMARKS), and a refined answer must never be the worse one."""
    net = registered_policy(context, params.model, params.guards, params.lumberjacks, params.params, "model")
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
    return Answer(defender, attacker, response, fields={"model_time_ms": model_ms, **refined})


def refine_policy(
    net: ForestCNN, game: ForestGame, params: PolicySolve, context: JobContext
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
    plot_curves([descent_panel(result.curve, "this forest")], x_label="steps", title=heading(params)).save(
        context.save_artifact, "convergence"
    )
    refined = {
        "iterations": result.iterations,
        "stop_reason": result.stop_reason,
        "convergence": result.curve,
    }
    return trainer.defender.eval(), refined


ADAPTERS: dict[str, Callable[[Any, ForestGame, JobContext], Answer]] = {
    "dlp": dlp,
    "deepfp": deepfp,
    "double_oracle": double_oracle,
    **{name: policy_gradient for name in POLICY_GRADIENT_ALGORITHMS},
    "policy": policy,
}
"""forest.solve's algorithms by name, each taking its own input model (`ForestSolveInput.variants()`)"""
