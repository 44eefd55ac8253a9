"""`matrix.solve` and `continuous.solve`: small games with known equilibria, solved through `run()`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from engine.classic.continuous import ConcaveConvexGame, CournotGame, ScalarActionGame
from engine.classic.matrix import MatrixGame
from engine.game import Player
from engine.jobs.context import JobContext, run_with_context
from engine.solvers.base import Budget, RunResult
from engine.solvers.deepfp import DeepFPConfig, DeepFPSolver, ExactOracle
from engine.solvers.deepfp_nets import ScalarCodec
from engine.solvers.exploitability import evaluate
from engine.solvers.fictitious_play import ContinuousFictitiousPlay
from engine.solvers.fictitious_play import MatrixFictitiousPlay as MatrixFictitiousPlaySolver
from engine.solvers.lp import MatrixLPSolver
from engine.solvers.optgradfp import ALGORITHMS, MATRIX_SETTINGS, PolicyGradientFP
from engine.solvers.policies import SoftmaxPolicy
from schemas.games import (
    ContinuousSolveInput,
    ContinuousSolveOutput,
    ConvergencePoint,
    MatrixFictitiousPlay,
    MatrixPolicyGradient,
    MatrixSolveInput,
    MatrixSolveOutput,
)


def convergence_curve(result: RunResult) -> list[ConvergencePoint]:
    return [
        ConvergencePoint(
            iteration=int(point["iteration"]),
            metrics={k: v for k, v in point.items() if k != "iteration" and math.isfinite(v)},
        )
        for point in result.curve
    ]


def matrix_policy_gradient(game: MatrixGame, params: MatrixPolicyGradient) -> tuple[PolicyGradientFP, Budget]:
    """OptGradFP or a baseline with softmax policies over the rows and the columns (§5.6.4)."""
    rows, columns = game.shape
    config = replace(MATRIX_SETTINGS[params.algorithm], episodes=params.episodes, seed=params.seed)
    solver = PolicyGradientFP(game, (lambda: SoftmaxPolicy(rows), lambda: SoftmaxPolicy(columns)), config)
    return solver, Budget(max_iterations=config.episodes, max_seconds=params.max_seconds)


def matrix_fictitious_play(game: MatrixGame, params: MatrixFictitiousPlay) -> tuple[MatrixSolver, Budget]:
    budget = Budget(max_iterations=params.iterations, max_seconds=params.max_seconds)
    return MatrixFictitiousPlaySolver(game, target_gap=params.target_gap), budget


MatrixSolver = MatrixLPSolver | MatrixFictitiousPlaySolver | PolicyGradientFP
MATRIX_SOLVERS: dict[str, Callable[[MatrixGame, Any], tuple[MatrixSolver, Budget]]] = {
    "lp": lambda game, _params: (MatrixLPSolver(game), Budget(max_iterations=1)),
    "fictitious_play": matrix_fictitious_play,
    **{name: matrix_policy_gradient for name in ALGORITHMS},
}
"""matrix.solve's algorithms by name: (solver, its budget) for a game and the algorithm's input model"""


def solve_matrix(request: MatrixSolveInput, context: JobContext) -> MatrixSolveOutput:
    params = request.root
    game = MatrixGame(params.payoff)
    solver, budget = MATRIX_SOLVERS[params.algorithm](game, params)
    result = run_with_context(solver, budget, context, params.algorithm)
    row, column = solver.strategy()
    evaluation = evaluate(game, row, column)
    value = solver.value if isinstance(solver, MatrixLPSolver) else evaluation.rewards[0]
    averages = solver.average_probabilities() if isinstance(solver, PolicyGradientFP) else None
    return MatrixSolveOutput(
        algorithm=params.algorithm,
        row_strategy=row.probabilities.tolist(),
        column_strategy=column.probabilities.tolist(),
        value=value,
        duality_gap=evaluation.duality_gap,
        row_exploitability=evaluation.best_responses[Player.ATTACKER].value,
        column_exploitability=evaluation.best_responses[Player.DEFENDER].value,
        row_best_response=int(evaluation.best_responses[Player.ATTACKER].action),
        column_best_response=int(evaluation.best_responses[Player.DEFENDER].action),
        average_row_strategy=None if averages is None else averages[0].tolist(),
        average_column_strategy=None if averages is None else averages[1].tolist(),
        iterations=result.iterations,
        wall_time_s=result.elapsed_s,
        stop_reason=result.stop_reason,
        convergence=convergence_curve(result) if params.algorithm != "lp" else [],
    )


CONTINUOUS_GAMES: dict[str, Callable[[dict[str, float]], ScalarActionGame]] = {
    "concave_convex": lambda _params: ConcaveConvexGame(),
    "cournot": lambda params: CournotGame(a=params.get("a", 2.0), c=params.get("c", 1.0)),
}
"""continuous.solve's games by name: each built from the job's `params`"""


def build_continuous_game(name: str, params: dict[str, float]) -> ScalarActionGame:
    if name not in CONTINUOUS_GAMES:
        raise ValueError(f"unknown continuous game {name!r}; one of {sorted(CONTINUOUS_GAMES)}")
    return CONTINUOUS_GAMES[name](params)


def continuous_deepfp_solver(
    game: ScalarActionGame, best_responses: tuple[str, str], games: int, seed: int = 0
) -> DeepFPSolver:
    """DeepFP on a simple game (§6.3.1): each player on a network or on the exact oracle."""
    oracles = {
        player: ExactOracle(game, player) for player in Player if best_responses[int(player)] == "oracle"
    }
    codecs = (ScalarCodec(*game.bounds[0]), ScalarCodec(*game.bounds[1]))
    return DeepFPSolver(game, codecs, DeepFPConfig.simple_game(max_games=games, seed=seed), oracles)


ContinuousSolver = DeepFPSolver | ContinuousFictitiousPlay
CONTINUOUS_SOLVERS: dict[str, Callable[[ScalarActionGame, ContinuousSolveInput], ContinuousSolver]] = {
    "deepfp": lambda game, params: continuous_deepfp_solver(
        game, params.best_responses, params.iterations, params.seed
    ),
    "fictitious_play": lambda game, params: ContinuousFictitiousPlay(
        game, initial=params.initial, target=game.analytic_equilibrium()
    ),
}
"""continuous.solve's algorithms by name"""


def solve_continuous(params: ContinuousSolveInput, context: JobContext) -> ContinuousSolveOutput:
    game = build_continuous_game(params.game, params.params)
    analytic = game.analytic_equilibrium()
    solver = CONTINUOUS_SOLVERS[params.algorithm](game, params)
    budget = Budget(max_iterations=params.iterations, max_seconds=params.max_seconds)
    result = run_with_context(solver, budget, context, params.algorithm)
    defender, attacker = solver.strategy()
    equilibrium = [float(defender.mean()), float(attacker.mean())]
    evaluation = evaluate(game, defender, attacker)
    return ContinuousSolveOutput(
        game=params.game,
        params=params.params,
        algorithm=params.algorithm,
        equilibrium=equilibrium,
        analytic_equilibrium=list(analytic),
        distance=math.dist(equilibrium, analytic),
        value=list(evaluation.rewards),
        exploitability=evaluation.nash_conv,
        best_response_gains=[max(gain, 0.0) for gain in evaluation.gains],
        iterations=result.iterations,
        wall_time_s=result.elapsed_s,
        stop_reason=result.stop_reason,
        convergence=convergence_curve(result),
    )


HANDLERS = {"matrix.solve": solve_matrix, "continuous.solve": solve_continuous}
