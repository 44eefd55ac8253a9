"""The job's deadline: `run()` stops there with 'time' whatever the budget asked, budgets past it
are clamped (and logged), and every kind of handler returns its result so far instead of running
into the soft time limit. The handlers run here with a context whose deadline is a second or two
away; tests/workers/test_time_budget.py drives the same through a real worker."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from engine.classic.jobs import solve_continuous, solve_matrix
from engine.coverage.jobs import solve_coverage
from engine.forest.jobs.solve import solve_forest
from engine.jobs.context import NullContext, clamped_seconds, loop_deadline, run_with_context
from engine.jobs.debug import sleep
from engine.solvers.base import Budget, run
from engine.trajectories.jobs import train_trajectory
from media.records import ForestData
from schemas.coverage import CoverageSolveInput
from schemas.forests import ForestSolveInput
from schemas.games import ContinuousSolveInput, MatrixSolveInput, SleepInput
from schemas.trajectories import TrajectoryTrainInput
from tests.engine.fixtures_engine import Counter, straight_walker_rows

RPS = [[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]


class Deadlined(NullContext):
    """A library context with a deadline `seconds` from now, keeping its log."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.deadline = time.monotonic() + seconds
        self.logs: list[tuple[str, str, dict[str, Any] | None]] = []

    def log(self, message: str, level: str = "info", data: dict[str, Any] | None = None) -> None:
        self.logs.append((message, level, data))


def test_the_deadline_leaves_a_quarter_of_the_soft_limit_within_a_minute_and_five() -> None:
    assert loop_deadline(100.0, 900) == 100.0 + 675  # forest.solve, coverage.solve
    assert loop_deadline(0.0, 600) == 450  # matrix.solve, the evaluations
    assert loop_deadline(0.0, 3500) == 3200  # the trainers: five minutes
    assert loop_deadline(0.0, 120) == 60  # debug.sleep: the minute
    assert loop_deadline(0.0, 19) == 9.5  # a test's tiny limit: half


def test_run_stops_at_the_deadline_whatever_the_budget() -> None:
    for max_seconds in (None, 3000.0):
        started = time.monotonic()
        result = run(
            Counter(pause_s=0.01),
            Budget(max_iterations=10**9, max_seconds=max_seconds),
            deadline=started + 0.2,
        )
        assert result.stop_reason == "time" and 5 < result.iterations < 100
        assert result.elapsed_s < 1.0
    # a shorter budget still wins, and a deadline already past still takes one step
    assert run(Counter(pause_s=0.01), Budget(10**9, 0.05), deadline=time.monotonic() + 60).elapsed_s < 1
    late = run(Counter(), Budget(max_iterations=10), deadline=time.monotonic() - 1)
    assert late.iterations == 1 and late.stop_reason == "time"
    assert run(Counter(converge_at=1), Budget(10), deadline=time.monotonic() - 1).stop_reason == "converged"


def test_progress_counts_against_the_deadline_not_the_asked_budget() -> None:
    seen: list[float] = []
    run(
        Counter(pause_s=0.01),
        Budget(max_iterations=10**9, max_seconds=3000),
        on_progress=lambda _i, fraction, _m: seen.append(fraction),
        progress_interval_s=0.05,
        deadline=time.monotonic() + 0.4,
    )
    assert seen[-1] == 1.0 and max(seen[:-1]) > 0.5  # of the 0.4 s left, not of 3000 s


def test_clamping_is_logged_and_no_deadline_clamps_nothing() -> None:
    context = Deadlined(10)
    assert 9 < clamped_seconds(3000, context, "deepfp") <= 10
    assert clamped_seconds(5, context, "deepfp") == 5
    ((message, level, data),) = context.logs
    assert level == "warning" and "3000 s" in message and data is not None and data["requested_s"] == 3000
    assert clamped_seconds(3000, NullContext(), "deepfp") == 3000  # library use: no time limit
    result = run_with_context(Counter(), Budget(max_iterations=50, max_seconds=1e6), NullContext(), "x")
    assert result.stop_reason == "iterations"


def test_fictitious_play_with_a_huge_budget_returns_its_strategy_at_the_deadline() -> None:
    context = Deadlined(1.0)
    params = MatrixSolveInput(payoff=RPS, algorithm="fictitious_play", iterations=2_000_000, max_seconds=600)
    out = solve_matrix(params, context)
    assert out.stop_reason == "time" and out.iterations < 2_000_000
    assert out.wall_time_s < 2.0 and out.duality_gap < 0.1  # the strategy so far, evaluated
    assert any("clamped" in message for message, _, _ in context.logs)


def test_continuous_deepfp_and_policy_gradients_stop_at_the_deadline() -> None:
    deepfp = ContinuousSolveInput(game="concave_convex", algorithm="deepfp", iterations=200_000)
    assert solve_continuous(deepfp, Deadlined(1.0)).stop_reason == "time"
    optgradfp = MatrixSolveInput(payoff=RPS, algorithm="optgradfp", episodes=20_000)
    out = solve_matrix(optgradfp, Deadlined(1.0))
    assert out.stop_reason == "time" and out.average_row_strategy is not None


def test_forest_deepfp_past_its_deadline_skips_reweighting_and_evaluates_its_belief() -> None:
    generator = np.random.default_rng(0)
    radius, angle = np.sqrt(generator.uniform(0, 0.8, 2000)), generator.uniform(0, 2 * np.pi, 2000)
    forest_id = "00000000-0000-4000-8000-000000000001"
    context = Deadlined(2.0)
    context.forests = {
        forest_id: ForestData(
            "trees", 2000.0, trees=np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
        )
    }
    settings = {"games": 400_000, "max_seconds": 3000, "evaluate_every": 0, "reweight_seconds": 30}
    params = ForestSolveInput.model_validate({"forest": forest_id, "algorithm": "deepfp", "deepfp": settings})
    out = solve_forest(params, context)
    assert out.stop_reason == "time" and out.games is not None and out.games < 400_000
    assert out.timings["reweighting"] == 0.0 and out.exploitability > 0
    assert len([message for message, _, _ in context.logs if "clamped" in message]) == 2  # play, reweighting


def test_coverage_search_reports_the_clamped_budget() -> None:
    params = CoverageSolveInput.model_validate(
        {
            "forest": {"boundary": [[-0.8, -0.7], [0.8, -0.7], [0.6, 0.8], [-0.7, 0.6]]},
            "algorithm": "gen",
            "bins": 50,
            "budget": {"iterations": 100_000, "max_seconds": 3600},
        }
    )
    out = solve_coverage(params, Deadlined(1.5))
    assert out.stop_reason == "time" and out.max_seconds <= 1.5 and out.iterations < 100_000


def test_trajectory_training_ends_with_the_best_model_so_far_at_the_deadline() -> None:
    params = TrajectoryTrainInput.model_validate(
        {
            "name": "mine",
            "dataset": "custom",
            "data": {"rows": straight_walker_rows(5)},
            "model": "vlstm",
            "training": {"max_epochs": 1000, "min_epochs": 1000, "batch_size": 1, "max_seconds": 3300},
        }
    )
    context = Deadlined(1.5)
    started = time.monotonic()
    out = train_trajectory(params, context)
    assert out.stop_reason == "time" and out.epochs < 1000 and time.monotonic() - started < 10
    assert "mine" in context.models  # registered: the best model so far


@pytest.mark.parametrize("ignore", [False, True])
def test_the_sleep_drill_ends_at_the_deadline_unless_told_to_sleep_on(ignore: bool) -> None:
    out = sleep(SleepInput(seconds=1.0, steps=20, ignore_deadline=ignore), Deadlined(0.3))
    assert out.detail["stop_reason"] == ("iterations" if ignore else "time")
    assert (out.detail["slept_s"] > 0.9) == ignore
