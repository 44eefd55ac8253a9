"""Continuous games with known equilibria (SPEC §1, dissertation §3.3.2–3.3.3).

Both are used as sanity checks: each payoff is concave in the player's own action and depends on
the opponent only through the opponent's mean action, so the best response to any mixed
strategy is the closed form of SPEC §1 evaluated at the opponent's mean, projected onto the range.
"""

from __future__ import annotations

import torch
from torch import Tensor

from engine.game import BestResponse, GameInfo, MixedStrategy, Player


class ScalarActionGame:
    """Shared plumbing of games where each player picks one real number in [low, high]."""

    info: GameInfo
    bounds: tuple[tuple[float, float], tuple[float, float]]

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        low, high = self.bounds[int(player)]
        return low + (high - low) * torch.rand(count, generator=generator, dtype=torch.float64)

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        """[B], [B] -> (r_defender [B], r_attacker [B])."""
        raise NotImplementedError

    def best_response_to_mean(self, player: Player, opponent_mean: float) -> float:
        raise NotImplementedError

    def analytic_equilibrium(self) -> tuple[float, float]:
        """The game's Nash equilibrium in closed form (SPEC §1)."""
        raise NotImplementedError

    def best_response(self, player: Player, opponent: MixedStrategy) -> BestResponse:
        action = self.best_response_to_mean(player, float(opponent.mean()))
        opponent_samples = opponent.samples.to(torch.float64)
        own = torch.full_like(opponent_samples, action)
        rewards = (
            self.reward(own, opponent_samples)[0]
            if player is Player.DEFENDER
            else self.reward(opponent_samples, own)[1]
        )
        value = float(opponent.probabilities.to(torch.float64) @ rewards)
        return BestResponse(player=player, action=torch.tensor(action, dtype=torch.float64), value=value)

    def clip(self, player: Player, action: float) -> float:
        low, high = self.bounds[int(player)]
        return min(max(action, low), high)


class ConcaveConvexGame(ScalarActionGame):
    """r_1(x, y) = -2x² + 4xy + y² - 2x - 3y + 1, r_2 = -r_1, x, y ∈ [-2, 2]; NE (1/3, 5/6)."""

    def __init__(self, low: float = -2.0, high: float = 2.0) -> None:
        if not low < high:
            raise ValueError("low must be below high")
        self.bounds = ((low, high), (low, high))
        self.info = GameInfo(
            name="concave_convex", zero_sum=True, differentiable=True, action_shapes=((), ())
        )

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        x, y = u_defender, u_attacker  # [B], [B]
        r_1 = -2 * x**2 + 4 * x * y + y**2 - 2 * x - 3 * y + 1
        return r_1, -r_1

    def best_response_to_mean(self, player: Player, opponent_mean: float) -> float:
        if player is Player.DEFENDER:
            return self.clip(player, opponent_mean - 0.5)  # argmax_x of r_1 at ȳ
        return self.clip(player, 1.5 - 2 * opponent_mean)  # argmin_y of r_1 at x̄

    def analytic_equilibrium(self) -> tuple[float, float]:
        return 1.0 / 3.0, 5.0 / 6.0


class CournotGame(ScalarActionGame):
    """Cournot duopoly: R_p = (a - q_1 - q_2)·q_p - c·q_p, q_p ∈ [0, a]; NE q* = (a - c)/3 each.

    General-sum: r_A is not -r_D.
    """

    def __init__(self, a: float = 2.0, c: float = 1.0) -> None:
        if not a > 0:
            raise ValueError("a (the price intercept) must be positive")
        if not 0 <= c < a:
            raise ValueError("c (the unit cost) must satisfy 0 <= c < a")
        self.a, self.c = a, c
        self.bounds = ((0.0, a), (0.0, a))
        self.info = GameInfo(name="cournot", zero_sum=False, differentiable=True, action_shapes=((), ()))

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        q_1, q_2 = u_defender, u_attacker  # [B], [B]
        price = self.a - q_1 - q_2
        return (price - self.c) * q_1, (price - self.c) * q_2

    def best_response_to_mean(self, player: Player, opponent_mean: float) -> float:
        return self.clip(player, (self.a - self.c - opponent_mean) / 2)

    def analytic_equilibrium(self) -> tuple[float, float]:
        q_star = (self.a - self.c) / 3
        return q_star, q_star
