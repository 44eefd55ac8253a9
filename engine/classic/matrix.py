"""Finite two-player zero-sum games given by the row player's payoff matrix."""

from __future__ import annotations

import torch
from torch import Tensor

from engine.game import BestResponse, GameInfo, MixedStrategy, Player

ROCK_PAPER_SCISSORS = [[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]


class MatrixGame:
    """Zero-sum matrix game; the defender picks a row, the attacker a column.

    A pure action is an index (an action of shape `()`); r_D = payoff[i, j] and r_A = -r_D.
    """

    def __init__(self, payoff: Tensor | list[list[float]]) -> None:
        payoff = torch.as_tensor(payoff, dtype=torch.float64)
        if payoff.dim() != 2 or payoff.shape[0] == 0 or payoff.shape[1] == 0:
            raise ValueError("payoff must be a non-empty 2-D matrix")
        if not torch.isfinite(payoff).all():
            raise ValueError("payoff entries must be finite")
        self.payoff = payoff  # [rows, cols]
        self.info = GameInfo(
            name="matrix", zero_sum=True, differentiable=False, action_shapes=((), ()), discrete=True
        )

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.payoff.shape[0]), int(self.payoff.shape[1])

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        return torch.randint(self.shape[int(player)], (count,), generator=generator)

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        r_defender = self.payoff[u_defender.long(), u_attacker.long()]  # [B]
        return r_defender, -r_defender

    def mixed(self, probabilities: Tensor, player: Player) -> MixedStrategy:
        """The mixed strategy over all of `player`'s pure actions with these probabilities."""
        return MixedStrategy(torch.arange(self.shape[int(player)]), probabilities.to(torch.float64))

    def payoff_against(self, player: Player, opponent_probs: Tensor) -> Tensor:
        """Each pure action's expected reward for `player` against the opponent's mix."""
        if player is Player.DEFENDER:
            return self.payoff @ opponent_probs  # [rows]
        return -(opponent_probs @ self.payoff)  # [cols]

    def best_response(self, player: Player, opponent: MixedStrategy) -> BestResponse:
        opponent_probs = torch.zeros(self.shape[int(player.opponent)], dtype=torch.float64)
        opponent_probs.index_add_(0, opponent.samples.long(), opponent.probabilities)
        values = self.payoff_against(player, opponent_probs)
        best = int(torch.argmax(values))
        return BestResponse(player=player, action=torch.tensor(best), value=float(values[best]))
