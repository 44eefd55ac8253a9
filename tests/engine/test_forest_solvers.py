"""Forest exploitability (exact by separability, evolutionary) and the DLP baseline."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor

from engine.forest.dlp import DLPConfig, DLPSolver
from engine.forest.exploitability import (
    GuardScores,
    StopScores,
    defender_best_response,
    evolutionary_exploitability,
    exploitability,
    polar_grid,
    sample_value,
    search_grid,
    stop_values,
)
from engine.forest.game import TWO_PI, ForestGame
from engine.forest.presets import PRESETS, preset_forest
from engine.game import MixedStrategy, Player, expected_rewards


@pytest.fixture(scope="module")
def games() -> dict[str, ForestGame]:
    return {name: ForestGame(preset_forest(name), guards=2, lumberjacks=2) for name in PRESETS}


def test_no_guard_nearby_means_the_best_stop_is_the_densest_spot() -> None:
    game = ForestGame(preset_forest("F1"))
    far_guard = torch.tensor([[[1.0, math.pi]]], dtype=torch.float64)  # at the boundary, far left
    response = exploitability(game, far_guard)
    assert response.value == pytest.approx(float(game.chop.table.max()), rel=0.01)
    assert response.point[0] < 0.1  # F1's dense patch is at the centre


def test_stop_values_average_over_guard_samples() -> None:
    game = ForestGame(preset_forest("F2"), ambush_penalty=4.0)
    on_path = torch.tensor([[[0.7, 0.0]]], dtype=torch.float64)
    away = torch.tensor([[[0.7, math.pi]]], dtype=torch.float64)
    stop = torch.tensor([[0.5, 0.0]], dtype=torch.float64)
    chop = float(game.chop(torch.tensor([[0.5, 0.0]], dtype=torch.float64)))
    assert float(stop_values(game, torch.cat((on_path, away)), stop)) == pytest.approx(0.5 * chop - 0.5 * 4.0)


def _placements(kind: str, count: int, per: int, generator: torch.Generator) -> Tensor:
    """[count, per, 2] polar points: uniform in the disc, on the search grids' own points (where
    paths meet guards at exactly R_g), or on its edges (the centre, the boundary, angle 0)."""
    if kind == "random":
        radius = torch.rand(count, per, generator=generator, dtype=torch.float64).sqrt()
        angle = TWO_PI * torch.rand(count, per, generator=generator, dtype=torch.float64)
        return torch.stack((radius, angle), -1)
    if kind == "edges":
        choices = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, math.pi], [0.1, 0.0], [0.9, 0.05], [0.0, 3.0]])
        return choices.to(torch.float64)[torch.randint(0, 6, (count, per), generator=generator)]
    grid = torch.cat((polar_grid(101, 360), polar_grid(51, 180)))
    return grid[torch.randint(0, grid.shape[0], (count, per), generator=generator)]


@pytest.mark.parametrize("kind", ["random", "aligned", "edges"])
@pytest.mark.parametrize("per", [1, 3])
def test_whole_grid_scores_equal_the_pointwise_ones(kind: str, per: int) -> None:
    """`on_grid`'s threshold and interval sums against the direct catch test at every grid point,
    for guard mixes (m = per) and attacker mixes (n = per) of every kind of placement."""
    generator = torch.Generator().manual_seed(per)
    game = ForestGame(preset_forest("F3"), guards=per, lumberjacks=per)
    weights = torch.rand(200, generator=generator, dtype=torch.float64)
    stops = StopScores(game, _placements(kind, 200, per, generator), weights)
    guards = GuardScores(game, _placements(kind, 200, per, generator), weights)
    for radial, angular in ((101, 360), (51, 180), (7, 12)):
        points = search_grid(radial, angular)
        assert torch.allclose(stops.on_grid(radial, angular), stops(points), rtol=0, atol=1e-9)
        assert torch.allclose(guards.on_grid(radial, angular), guards(points), rtol=0, atol=1e-9)


@pytest.mark.parametrize("per", [1, 3])
def test_the_value_of_a_sample_pair_is_every_pair_averaged(per: int) -> None:
    """`sample_value` (distinct placements × distinct stops) against playing every pair of samples,
    and the bounds it must lie in once each side's search also tries the other's samples."""
    generator = torch.Generator().manual_seed(per)
    game = ForestGame(preset_forest("F3"), guards=per, lumberjacks=per)
    grid = polar_grid(21, 36)  # repeated points, as a double oracle's rounded samples
    defender = grid[torch.randint(0, grid.shape[0], (300, per), generator=generator)]
    attacker = grid[torch.randint(0, grid.shape[0], (400, per), generator=generator)]
    every_pair = expected_rewards(game, MixedStrategy(defender), MixedStrategy(attacker))[0]
    assert sample_value(game, defender, attacker) == pytest.approx(every_pair, rel=1e-12)
    epsilon_defender = exploitability(game, defender, candidates=attacker).total
    assert -epsilon_defender <= sample_value(game, defender, attacker) + 1e-9
    if per == 1:
        epsilon_attacker = defender_best_response(game, attacker, candidates=defender).total
        assert sample_value(game, defender, attacker) <= epsilon_attacker + 1e-9


@pytest.mark.parametrize("name", list(PRESETS))
def test_evolutionary_search_is_a_close_lower_bound_of_the_exact_method(
    games: dict[str, ForestGame], name: str
) -> None:
    game = games[name]
    # a known strategy: guards uniform on a ring of radius 0.5
    samples = 500
    generator = torch.Generator().manual_seed(1)
    ring = torch.stack(
        (
            torch.full((samples, 2), 0.5, dtype=torch.float64),
            2 * math.pi * torch.rand(samples, 2, generator=generator, dtype=torch.float64),
        ),
        -1,
    )
    exact = exploitability(game, ring).total
    evolutionary = evolutionary_exploitability(game, ring, games=150_000).total
    assert evolutionary <= exact + 0.01 * abs(exact) + 1e-6
    assert evolutionary >= 0.85 * exact


def test_defender_best_response_finds_the_guard_that_blocks_a_pure_attacker() -> None:
    game = ForestGame(preset_forest("F2"))
    attacker = torch.tensor([[[0.3, 1.0]]], dtype=torch.float64)  # always the same stop
    response = defender_best_response(game, attacker)
    assert response.total == pytest.approx(game.ambush_penalty)  # the guard catches it every time


@pytest.mark.slow
def test_dlp_value_and_exploitability_agree_up_to_the_discretisation_gap() -> None:
    game = ForestGame(preset_forest("F1"), ambush_penalty=4.0)
    solver = DLPSolver(game, DLPConfig(samples=1000, seed=0))
    solver.step()
    defender, attacker = (mix.samples for mix in solver.strategy())
    assert defender.shape == (1000, 1, 2) and attacker.shape == (1000, 1, 2)
    epsilon_defender = exploitability(game, defender).total
    epsilon_attacker = defender_best_response(game, attacker).total
    lp_loss = -solver.value  # what the LP promises the attacker gets
    assert lp_loss - 0.5 <= epsilon_defender <= 1.25 * lp_loss  # sampling inside bins costs a little
    assert epsilon_defender + epsilon_attacker >= -1e-6  # a duality gap is never negative
    # F1's dense centre is worth defending: DLP concedes far less than an unguarded forest or random guards
    random_guards = game.sample_actions(Player.DEFENDER, 1000, torch.Generator().manual_seed(0))
    assert epsilon_defender < 0.8 * exploitability(game, random_guards).total
    assert epsilon_defender < 0.8 * float(game.chop.table.max())


def test_dlp_refuses_more_than_one_resource() -> None:
    with pytest.raises(ValueError, match="m = n = 1"):
        DLPSolver(ForestGame(preset_forest("F2"), guards=2, lumberjacks=1))


def test_evaluation_accepts_cartesian_samples_and_can_be_canceled() -> None:
    from engine.forest.jobs import evaluate_forest
    from engine.jobs import NullContext
    from engine.solvers.base import CanceledError
    from media.presets import preset_density
    from media.records import ForestData
    from schemas.forests import ForestEvaluateInput

    forest_id = "00000000-0000-4000-8000-000000000009"
    context = NullContext({forest_id: ForestData("preset", 10_000.0, density=preset_density("F2"))})
    polar = [[(0.5, 0.25 * k)] for k in range(8)]
    cartesian = [[(0.5 * math.cos(0.25 * k), 0.5 * math.sin(0.25 * k))] for k in range(8)]
    by_polar = evaluate_forest(ForestEvaluateInput(forest=forest_id, defender={"samples": polar}), context)
    by_xy = evaluate_forest(
        ForestEvaluateInput(forest=forest_id, defender={"samples": cartesian, "coordinates": "cartesian"}),
        context,
    )
    assert by_xy.exploitability == pytest.approx(by_polar.exploitability, abs=1e-9)
    game = ForestGame(preset_forest("F2"))
    with pytest.raises(CanceledError):
        exploitability(game, torch.tensor(polar, dtype=torch.float64), should_stop=lambda: True)


@pytest.mark.slow
def test_dlp_solves_a_generated_forest_whose_lp_interior_point_called_infeasible() -> None:
    """A strips forest no benchmark uses (seed 902): HiGHS' interior point reported its 1440 × 1440
    LP infeasible, which a zero-sum game's LP never is; dual simplex solves it, and the answer beats
    the trivial baseline, the best of 20 rings."""
    from engine.forest.baselines import best_ring
    from engine.forest.jobs.shared import build_forest_game
    from engine.forest.jobs.solve import solve_forest
    from engine.jobs import NullContext
    from media.generated import generated_density
    from media.presets import PRESET_TREES
    from media.records import ForestData
    from schemas.forests import ForestParams, ForestSolveInput

    forest_id = "00000000-0000-4000-8000-000000000902"
    data = ForestData("preset", PRESET_TREES, density=generated_density("strips", 902))
    request = ForestSolveInput.model_validate({"forest": forest_id, "algorithm": "dlp"})
    answer = solve_forest(request, NullContext({forest_id: data}))
    ring, _ = best_ring(build_forest_game(data, 1, 1, ForestParams()))
    assert answer.lp_value is not None and math.isfinite(answer.lp_value)
    assert answer.exploitability < ring  # 644.7 against 653.5
