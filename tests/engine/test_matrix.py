"""Matrix games: LP and fictitious play against nashpy, an independent solver."""

from __future__ import annotations

import nashpy
import numpy as np
import pytest
import torch

from engine.classic.jobs import solve_matrix
from engine.classic.matrix import ROCK_PAPER_SCISSORS, MatrixGame
from engine.game import Player
from engine.jobs import NullContext
from engine.solvers.exploitability import evaluate, exploitability
from engine.solvers.lp import solve_zero_sum
from schemas.games import MatrixSolveInput


def test_rps_lp_is_uniform_with_value_zero() -> None:
    row, column, value = solve_zero_sum(np.array(ROCK_PAPER_SCISSORS))
    np.testing.assert_allclose(row, [1 / 3] * 3, atol=1e-9)
    np.testing.assert_allclose(column, [1 / 3] * 3, atol=1e-9)
    assert abs(value) < 1e-9


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("shape", [(2, 2), (3, 5), (7, 4), (12, 12)])
def test_lp_value_matches_nashpy(seed: int, shape: tuple[int, int]) -> None:
    payoff = np.random.default_rng(seed).normal(size=shape)
    row, column, value = solve_zero_sum(payoff)
    reference_row, reference_column = nashpy.Game(payoff).linear_program()
    reference_value = float(reference_row @ payoff @ reference_column)
    assert value == pytest.approx(reference_value, abs=1e-6)
    # both are equilibria: neither side can gain against the other
    assert (payoff @ column).max() == pytest.approx(value, abs=1e-6)
    assert (row @ payoff).min() == pytest.approx(value, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_lp_agrees_with_vertex_enumeration_on_small_games(seed: int) -> None:
    payoff = np.random.default_rng(100 + seed).normal(size=(3, 3))  # generic: a unique equilibrium
    _, _, value = solve_zero_sum(payoff)
    row, column = next(iter(nashpy.Game(payoff).vertex_enumeration()))
    assert value == pytest.approx(float(row @ payoff @ column), abs=1e-6)


def test_fictitious_play_duality_gap_falls_below_001_on_rps() -> None:
    output = solve_matrix(
        MatrixSolveInput(payoff=ROCK_PAPER_SCISSORS, algorithm="fictitious_play", iterations=50_000),
        NullContext(),
    )
    assert output.duality_gap < 0.01
    np.testing.assert_allclose(output.row_strategy, [1 / 3] * 3, atol=0.01)
    gaps = [point.metrics["duality_gap"] for point in output.convergence]
    assert gaps[-1] < gaps[len(gaps) // 4] < gaps[0]  # it shrinks along the way


def test_fictitious_play_approaches_the_lp_value_on_a_random_game() -> None:
    payoff = np.random.default_rng(7).normal(size=(30, 20))
    _, _, value = solve_zero_sum(payoff)
    output = solve_matrix(
        MatrixSolveInput(payoff=payoff.tolist(), algorithm="fictitious_play", iterations=40_000),
        NullContext(),
    )
    assert output.duality_gap < 0.05
    # the value is bracketed by what each side's average guarantees
    assert -output.row_exploitability - 1e-9 <= value <= output.column_exploitability + 1e-9


def test_target_gap_stops_fictitious_play_early() -> None:
    output = solve_matrix(
        MatrixSolveInput(
            payoff=ROCK_PAPER_SCISSORS, algorithm="fictitious_play", iterations=100_000, target_gap=0.05
        ),
        NullContext(),
    )
    assert output.stop_reason == "converged"
    assert output.iterations < 100_000
    assert output.duality_gap <= 0.05 + 1e-12


def test_exploitability_of_a_pure_rps_strategy_is_one() -> None:
    game = MatrixGame(ROCK_PAPER_SCISSORS)
    rock = game.mixed(torch.tensor([1.0, 0.0, 0.0]), Player.DEFENDER)
    response = exploitability(game, rock)
    assert response.value == pytest.approx(1.0)
    assert int(response.action) == 1  # paper beats rock


def test_duality_gap_is_the_sum_of_exploitabilities() -> None:
    game = MatrixGame([[3.0, -1.0], [-2.0, 1.0]])
    row = game.mixed(torch.tensor([0.5, 0.5]), Player.DEFENDER)
    column = game.mixed(torch.tensor([0.2, 0.8]), Player.ATTACKER)
    evaluation = evaluate(game, row, column)
    # row mix: columns pay the row (0.5, 0) -> attacker best gets max(-0.5, 0) = 0
    # column mix: rows earn (-0.2, 0.4) -> defender best gets 0.4
    assert evaluation.best_responses[Player.ATTACKER].value == pytest.approx(0.0)
    assert evaluation.best_responses[Player.DEFENDER].value == pytest.approx(0.4)
    assert evaluation.duality_gap == pytest.approx(0.4)
    assert evaluation.nash_conv == pytest.approx(0.4)


def test_large_matrix_lp_solves() -> None:
    payoff = np.random.default_rng(3).normal(size=(300, 250))
    row, column, value = solve_zero_sum(payoff)
    assert (payoff @ column).max() - (row @ payoff).min() < 1e-6
    assert (row @ payoff).min() == pytest.approx(value, abs=1e-6)
