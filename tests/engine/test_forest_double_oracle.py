"""The double oracle, the defender's exact best response for one guard and the certified gap."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from engine.forest.double_oracle import (
    DoubleOracleConfig,
    ForestDoubleOracle,
    mix_samples,
)
from engine.forest.exploitability import (
    defender_best_response,
    exploitability,
    guard_values,
    meeting_maximum,
    placement_payoffs,
    polar_grid,
    separated_maxima,
)
from engine.forest.game import Forest, ForestGame
from engine.solvers.base import Budget, CanceledError, run
from engine.solvers.lp import GrowingZeroSumLP, solve_zero_sum

CLUMP_TREES = 50
PENALTY = 4.0


def mirrored_clumps() -> Forest:
    """50 trees within 0.01 of (0.5, 0) and their mirror image about the centre."""
    angles = np.linspace(0, 2 * np.pi, CLUMP_TREES, endpoint=False)
    radii = 0.01 * np.sqrt((np.arange(CLUMP_TREES) + 0.5) / CLUMP_TREES)
    clump = np.stack((0.5 + radii * np.cos(angles), radii * np.sin(angles)), -1)
    return Forest.from_trees(np.concatenate((clump, -clump)))


def solved(game: ForestGame, **config: float) -> ForestDoubleOracle:
    solver = ForestDoubleOracle(game, DoubleOracleConfig(**config))  # type: ignore[arg-type]
    result = run(solver, Budget(max_iterations=500, max_seconds=120))
    assert result.stop_reason == "converged"
    return solver


@pytest.mark.parametrize("lumberjacks", [1, 3])
def test_two_mirrored_clumps_have_the_known_value(lumberjacks: int) -> None:
    # a guard standing on a clump catches every lumberjack that chops any of it, and no guard
    # reaches both paths, so each side plays each clump half the time: per lumberjack the
    # attacker scores (50 - r_pen) / 2 and the value is n·(r_pen - 50) / 2
    game = ForestGame(mirrored_clumps(), lumberjacks=lumberjacks, ambush_penalty=PENALTY)
    solver = solved(game)
    value = lumberjacks * (PENALTY - CLUMP_TREES) / 2
    assert solver.game.lumberjacks * solver.lower <= value + 1e-9
    assert solver.game.lumberjacks * solver.upper >= value - 1e-9
    assert 0 <= solver.gap <= 0.01 * abs(value)
    (guards, guard_mix), (stops, stop_mix) = solver.mixes()
    clump_side = lambda points: torch.sign(torch.cos(points[:, 1]))  # noqa: E731 - +1 east, -1 west
    assert float(torch.from_numpy(guard_mix) @ clump_side(guards)) == pytest.approx(0.0, abs=0.02)
    assert float(torch.from_numpy(stop_mix) @ clump_side(stops)) == pytest.approx(0.0, abs=0.02)
    defender, attacker = solver.strategy()
    assert attacker.samples.shape == (1000, lumberjacks, 2)
    # the samples are the mixes: their exact ε_D is the value's bound
    assert exploitability(game, defender.samples).total == pytest.approx(-value, rel=0.01)


def clusters_forest(seed: int = 3) -> Forest:
    """300 trees in three Gaussian clusters of different sizes and spreads."""
    generator = np.random.default_rng(seed)
    centres, spreads, counts = [(0.4, 0.3), (-0.5, 0.1), (0.1, -0.6)], [0.05, 0.1, 0.03], [150, 100, 50]
    trees = np.concatenate(
        [
            generator.normal(centre, spread, (count, 2))
            for centre, spread, count in zip(centres, spreads, counts, strict=True)
        ]
    )
    trees = trees[np.hypot(trees[:, 0], trees[:, 1]) < 0.98]
    return Forest.from_trees(trees)


def test_the_certified_gap_is_never_negative_and_shrinks_to_the_tolerance() -> None:
    game = ForestGame(clusters_forest(), ambush_penalty=PENALTY)
    solver = ForestDoubleOracle(game, DoubleOracleConfig(tolerance=0.01))
    result = run(solver, Budget(max_iterations=500, max_seconds=120))
    assert result.stop_reason == "converged"
    certified = [point["duality_gap"] for point in result.curve if "duality_gap" in point]
    # each bound is a real best response to a real mix, so the gap cannot be negative: a
    # negative one would mean a search missed a best response
    assert min(certified) >= 0
    assert all(later <= earlier for earlier, later in itertools.pairwise(certified))
    assert certified[-1] <= 0.01 * abs(solver.value)
    screening = [point["screening_gap"] for point in result.curve]
    assert screening[0] > 10 * max(certified[-1], 1e-3)  # it did have to shrink


@pytest.mark.slow
def test_the_double_oracle_agrees_with_an_lp_over_a_fixed_grid() -> None:
    # An LP over a fixed grid of guard positions and stops (exact payoffs at the points) is the
    # game with both sides restricted, so its value is no bound; its mixes are real strategies,
    # though, so the exact best responses to them bracket the game's value. The double oracle's
    # bracket must lie inside the grid's, and be far narrower.
    game = ForestGame(clusters_forest(), ambush_penalty=PENALTY)
    solver = solved(game)
    grid = polar_grid(21, 96)  # the same 2016 points for guards and stops
    payoffs = placement_payoffs(game, grid.unsqueeze(1), grid).numpy()
    guard_mix, stop_mix, grid_value = solve_zero_sum(payoffs, method="highs-ipm")
    lower = -exploitability(game, grid.unsqueeze(1), weights=torch.from_numpy(guard_mix)).total
    upper = defender_best_response(game, grid.unsqueeze(1), weights=torch.from_numpy(stop_mix)).total
    assert lower <= grid_value <= upper + 1e-9
    assert lower <= solver.lower + 1e-9 and solver.upper <= upper + 1e-9
    assert solver.upper - solver.lower < 0.05 * (upper - lower)


def test_the_defender_best_response_finds_the_lens_where_three_capture_sets_meet() -> None:
    # three stops at radius 0.5, 0.198 rad apart: the outer two capture sets meet only in a lens
    # about 0.003 wide around radius 0.49, where a guard catches all three
    game = ForestGame(Forest.from_trees(np.zeros((0, 2))), ambush_penalty=PENALTY)
    stops = torch.tensor([[[0.5, 0.0]], [[0.5, 0.198]], [[0.5, 0.396]]], dtype=torch.float64)  # [3, 1, 2]
    response = defender_best_response(game, stops)
    assert response.value == pytest.approx(PENALTY)  # every lumberjack caught: r_pen each, a third each
    guard = torch.tensor([response.point], dtype=torch.float64)
    assert float(guard_values(game, stops, guard)) == pytest.approx(PENALTY)
    assert meeting_maximum(game, stops)[1] == pytest.approx(PENALTY)
    # the grid search alone stops at two of the three: what the meeting points are for
    grid_only = separated_maxima(lambda points: guard_values(game, stops, points), 1, 0.05)
    assert grid_only[0][1] == pytest.approx(2 * PENALTY / 3)


def test_weighted_best_responses_match_repeated_samples() -> None:
    game = ForestGame(clusters_forest(), ambush_penalty=PENALTY)
    points = torch.tensor([[0.3, 0.5], [0.6, 2.0], [0.1, 4.0]], dtype=torch.float64)
    repeated = points[torch.tensor([0, 0, 0, 1, 2, 2])].unsqueeze(1)  # probabilities 1/2, 1/6, 1/3
    weights = torch.tensor([0.5, 1 / 6, 1 / 3], dtype=torch.float64)
    weighted = exploitability(game, points.unsqueeze(1), weights=weights)
    assert weighted.value == pytest.approx(exploitability(game, repeated).value)
    weighted_guard = defender_best_response(game, points.unsqueeze(1), weights=weights)
    assert weighted_guard.value == pytest.approx(defender_best_response(game, repeated).value)


def test_the_growing_lp_agrees_with_the_one_shot_lp_at_every_size() -> None:
    payoffs = np.random.default_rng(0).normal(size=(60, 45))
    lp = GrowingZeroSumLP()
    lp.add_rows(payoffs[:1, :0])
    rows, columns = 1, 0
    while rows < 60 or columns < 45:  # grow as a double oracle does: a few of each at a time
        lp.add_rows(payoffs[rows : min(rows + 3, 60), :columns])
        rows = min(rows + 3, 60)
        lp.add_columns(payoffs[:rows, columns : min(columns + 2, 45)])
        columns = min(columns + 2, 45)
        row_mix, column_mix, value = lp.solve()
        reference = solve_zero_sum(payoffs[:rows, :columns])
        assert value == pytest.approx(reference[2], abs=1e-9)
        # both mixes are optimal: each guarantees the value against every pure reply
        assert (row_mix @ payoffs[:rows, :columns]).min() == pytest.approx(value, abs=1e-9)
        assert (payoffs[:rows, :columns] @ column_mix).max() == pytest.approx(value, abs=1e-9)
    with pytest.raises(ValueError, match="one payoff per column"):
        lp.add_rows(np.zeros((1, 3)))


def test_mix_samples_match_the_probabilities_to_one_sample() -> None:
    points = torch.arange(10, dtype=torch.float64).reshape(5, 2)
    probabilities = np.array([0.5, 0.2, 0.15, 0.1, 0.05]) + np.array([0.0001, 0, 0, 0, -0.0001])
    samples = mix_samples(points, probabilities, 333)
    counts = np.array([(samples[:, 0] == point[0]).sum().item() for point in points])
    assert counts.sum() == 333
    assert np.abs(counts - probabilities * 333).max() < 1


def test_the_double_oracle_refuses_more_than_one_guard_and_can_be_canceled() -> None:
    with pytest.raises(ValueError, match="one guard"):
        ForestDoubleOracle(ForestGame(clusters_forest(), guards=2))
    canceled = False
    solver = ForestDoubleOracle(ForestGame(clusters_forest()), should_stop=lambda: canceled)
    solver.step()
    canceled = True
    with pytest.raises(CanceledError):
        solver.step()


def test_a_solve_stopped_by_its_budget_still_certifies_its_strategies() -> None:
    game = ForestGame(clusters_forest(), ambush_penalty=PENALTY)
    solver = ForestDoubleOracle(game)
    run(solver, Budget(max_iterations=2))
    assert not math.isfinite(solver.gap)  # two iterations: never close enough to certify
    solver.mixes()  # certifies the last restricted game's mixes
    assert math.isfinite(solver.gap) and solver.gap >= 0
