"""Concave-convex and Cournot games: fictitious play against the analytic equilibria of SPEC §1."""

from __future__ import annotations

import pytest
import torch

from engine.classic.continuous import ConcaveConvexGame, CournotGame
from engine.classic.jobs import solve_continuous
from engine.game import MixedStrategy, Player
from engine.jobs import NullContext
from schemas.games import ContinuousSolveInput


def test_concave_convex_converges_to_one_third_five_sixths() -> None:
    output = solve_continuous(ContinuousSolveInput(game="concave_convex", iterations=20_000), NullContext())
    assert output.equilibrium[0] == pytest.approx(1 / 3, abs=1e-3)
    assert output.equilibrium[1] == pytest.approx(5 / 6, abs=1e-3)
    assert output.distance < 1e-3
    assert output.value[0] == pytest.approx(-7 / 12, abs=0.01)  # r_1* = -7/12, up to the belief's spread
    assert output.value[0] == pytest.approx(-output.value[1])


def test_cournot_thesis_parameters_converge_to_one_third() -> None:
    output = solve_continuous(ContinuousSolveInput(game="cournot", iterations=5_000), NullContext())
    assert output.analytic_equilibrium == pytest.approx([1 / 3, 1 / 3])
    assert output.equilibrium == pytest.approx([1 / 3, 1 / 3], abs=1e-3)


@pytest.mark.parametrize(("a", "c"), [(5.0, 2.0), (10.0, 0.0), (1.0, 0.7)])
def test_cournot_converges_to_a_minus_c_over_three(a: float, c: float) -> None:
    output = solve_continuous(
        ContinuousSolveInput(game="cournot", params={"a": a, "c": c}, iterations=5_000), NullContext()
    )
    assert output.equilibrium == pytest.approx([(a - c) / 3] * 2, abs=1e-3)


def test_cournot_asymmetric_start_converges_at_the_slow_mode_rate() -> None:
    # The antisymmetric mode of Cournot FP decays like t^(-1/2) (eigenvalue -1/2 of the averaged
    # dynamics), the symmetric one like t^(-3/2): quadrupling the budget about halves the distance.
    short, long = (
        solve_continuous(
            ContinuousSolveInput(game="cournot", initial=(0.0, 2.0), iterations=n), NullContext()
        )
        for n in (5_000, 20_000)
    )
    assert long.distance < 0.01
    assert long.distance / short.distance == pytest.approx(0.5, abs=0.1)


def test_best_responses_match_spec_closed_forms() -> None:
    game = ConcaveConvexGame()
    y_bar = MixedStrategy(torch.tensor([0.0, 1.0], dtype=torch.float64))  # mean 0.5
    assert float(game.best_response(Player.DEFENDER, y_bar).action) == pytest.approx(0.0)  # ȳ - 1/2
    x_bar = MixedStrategy(torch.tensor([0.25], dtype=torch.float64))
    assert float(game.best_response(Player.ATTACKER, x_bar).action) == pytest.approx(1.0)  # 3/2 - 2x̄
    far = MixedStrategy(torch.tensor([-2.0], dtype=torch.float64))
    assert float(game.best_response(Player.ATTACKER, far).action) == pytest.approx(
        2.0
    )  # projected onto [-2, 2]
    cournot = CournotGame(a=2.0, c=1.0)
    flood = MixedStrategy(torch.tensor([1.5], dtype=torch.float64))
    assert float(cournot.best_response(Player.DEFENDER, flood).action) == 0.0  # max(0, (a - c - q)/2)


def test_exploitability_vanishes_at_the_analytic_equilibrium() -> None:
    from engine.solvers.exploitability import evaluate

    game = ConcaveConvexGame()
    x_star, y_star = game.analytic_equilibrium()
    evaluation = evaluate(
        game,
        MixedStrategy(torch.tensor([x_star], dtype=torch.float64)),
        MixedStrategy(torch.tensor([y_star], dtype=torch.float64)),
    )
    assert evaluation.rewards[0] == pytest.approx(-7 / 12)
    assert evaluation.nash_conv == pytest.approx(0.0, abs=1e-12)
