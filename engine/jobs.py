"""Engine entry points for job types: typed input -> game + solver -> the shared loop -> typed output.

Each handler takes the job's validated input and a `JobContext` (progress, cancellation, logs),
so the Celery task that calls it stays a few lines of glue and the handlers run the same from a
notebook. Adding a job type means a handler here and one line in `HANDLERS`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Protocol

from pydantic import BaseModel

from engine.games.base import MixedStrategy, Player
from engine.games.continuous import ConcaveConvexGame, CournotGame, ScalarActionGame
from engine.games.matrix import MatrixGame
from engine.solvers.base import Budget, RunResult, Solver, run
from engine.solvers.exploitability import evaluate
from engine.solvers.fictitious_play import ContinuousFictitiousPlay, MatrixFictitiousPlay
from engine.solvers.lp import MatrixLPSolver
from schemas.games import (
    ContinuousSolveInput,
    ContinuousSolveOutput,
    ConvergencePoint,
    DebugOutput,
    MatrixSolveInput,
    MatrixSolveOutput,
    SleepInput,
)


class JobCanceledError(Exception):
    """Raised by a handler when the job was canceled between iterations."""


class JobContext(Protocol):
    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None: ...
    def should_stop(self) -> bool: ...
    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None: ...


class NullContext:
    """A context for library use: no progress, never canceled."""

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        pass

    def should_stop(self) -> bool:
        return False

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        pass


def run_with_context(solver: Solver, budget: Budget, context: JobContext, label: str) -> RunResult:
    """The shared loop, wired to a job's progress and cancellation hooks."""

    def on_progress(iteration: int, fraction: float, metrics: dict[str, float]) -> None:
        shown = ", ".join(f"{name}={value:.4g}" for name, value in list(metrics.items())[:3])
        context.progress(
            fraction, f"{label}: iteration {iteration}" + (f" ({shown})" if shown else ""), metrics
        )

    result = run(solver, budget, on_progress=on_progress, should_stop=context.should_stop)
    if result.stop_reason == "canceled":
        raise JobCanceledError(f"canceled after {result.iterations} iterations")
    return result


def _curve(result: RunResult) -> list[ConvergencePoint]:
    return [
        ConvergencePoint(
            iteration=int(point["iteration"]),
            metrics={k: v for k, v in point.items() if k != "iteration" and math.isfinite(v)},
        )
        for point in result.curve
    ]


def solve_matrix(params: MatrixSolveInput, context: JobContext) -> MatrixSolveOutput:
    game = MatrixGame(params.payoff)
    solver: Solver
    if params.algorithm == "lp":
        solver = MatrixLPSolver(game)
        budget = Budget(max_iterations=1)
    else:
        solver = MatrixFictitiousPlay(game, target_gap=params.target_gap)
        budget = Budget(max_iterations=params.iterations, max_seconds=params.max_seconds)
    result = run_with_context(solver, budget, context, params.algorithm)
    row, column = solver.strategy()
    evaluation = evaluate(game, row, column)
    value = solver.value if isinstance(solver, MatrixLPSolver) else evaluation.rewards[0]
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
        iterations=result.iterations,
        wall_time_s=result.elapsed_s,
        stop_reason=result.stop_reason,
        convergence=_curve(result) if params.algorithm != "lp" else [],
    )


def build_continuous_game(name: str, params: dict[str, float]) -> ScalarActionGame:
    if name == "concave_convex":
        return ConcaveConvexGame()
    if name == "cournot":
        return CournotGame(a=params.get("a", 2.0), c=params.get("c", 1.0))
    raise ValueError(f"unknown continuous game {name!r}")


def solve_continuous(params: ContinuousSolveInput, context: JobContext) -> ContinuousSolveOutput:
    game = build_continuous_game(params.game, params.params)
    analytic = game.analytic_equilibrium()
    solver = ContinuousFictitiousPlay(game, initial=params.initial, target=analytic)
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
        convergence=_curve(result),
    )


class SleepSolver:
    """A solver whose every step is a sleep: drives the real loop for progress and cancel drills."""

    done = False

    def __init__(self, pause_s: float) -> None:
        self.pause_s = pause_s

    def step(self) -> dict[str, float]:
        time.sleep(self.pause_s)
        return {}

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        raise NotImplementedError("a sleep has no strategy")


def sleep(params: SleepInput, context: JobContext) -> DebugOutput:
    """Debug job: the shared loop over `steps` sleeps, so cancellation is exercised for real."""
    solver = SleepSolver(params.seconds / params.steps)
    result = run_with_context(solver, Budget(max_iterations=params.steps), context, "sleep")
    return DebugOutput(detail={"slept_s": result.elapsed_s, "steps": result.iterations})


Handler = Callable[[Any, JobContext], BaseModel]
HANDLERS: dict[str, Handler] = {
    "matrix.solve": solve_matrix,
    "continuous.solve": solve_continuous,
    "debug.sleep": sleep,
}
