"""Conformance checks run over every game: shapes, batch equals loop, zero-sum, seeding."""

from __future__ import annotations

import pytest
import torch

from engine.classic.continuous import ConcaveConvexGame, CournotGame
from engine.classic.matrix import ROCK_PAPER_SCISSORS, MatrixGame
from engine.game import Game, Player

GAMES = [
    MatrixGame(ROCK_PAPER_SCISSORS),
    MatrixGame(torch.randn(4, 6)),
    ConcaveConvexGame(),
    CournotGame(3.0, 1.0),
]


@pytest.mark.parametrize("game", GAMES, ids=lambda g: g.info.name)
def test_game_conformance(game: Game) -> None:
    assert isinstance(game, Game)
    generator = torch.Generator().manual_seed(0)
    u_defender = game.sample_actions(Player.DEFENDER, 64, generator)
    u_attacker = game.sample_actions(Player.ATTACKER, 64, generator)
    assert u_defender.shape == (64, *game.info.action_shapes[0])
    r_defender, r_attacker = game.reward(u_defender, u_attacker)
    assert r_defender.shape == r_attacker.shape == (64,)
    for row in range(0, 64, 9):  # batch rows are independent games
        single_d, single_a = game.reward(u_defender[row : row + 1], u_attacker[row : row + 1])
        assert float(single_d) == pytest.approx(float(r_defender[row]))
        assert float(single_a) == pytest.approx(float(r_attacker[row]))
    if game.info.zero_sum:
        torch.testing.assert_close(r_defender, -r_attacker)
    again = game.sample_actions(Player.DEFENDER, 64, torch.Generator().manual_seed(0))
    torch.testing.assert_close(again, u_defender)  # seeding is reproducible


def test_cournot_rewards_by_hand() -> None:
    game = CournotGame(a=2.0, c=1.0)
    r_1, r_2 = game.reward(torch.tensor([0.5]), torch.tensor([0.25]))
    assert float(r_1) == pytest.approx((2 - 0.75 - 1) * 0.5)
    assert float(r_2) == pytest.approx((2 - 0.75 - 1) * 0.25)


def test_matrix_game_rejects_bad_payoffs() -> None:
    with pytest.raises(ValueError, match="finite"):
        MatrixGame([[0.0, float("nan")]])
    with pytest.raises(ValueError, match="2-D"):
        MatrixGame([])
