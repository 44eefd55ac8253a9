"""The coverage games on the `Game` interface: areal surveillance (one player) and adversarial
coverage (drones against lumberjacks, zero-sum), rewards batched over action sets."""

from __future__ import annotations

import torch
from torch import Tensor

from engine.coverage.field import CoverageForest
from engine.coverage.rewards import (
    MAX_DRONES,
    MAX_LUMBERJACKS,
    CoverageParams,
    adversarial_rewards,
    surveillance_reward,
)
from engine.game import GameInfo, Player


def sample_drones(count: int, drones: int, generator: torch.Generator) -> Tensor:
    """[count, m, 3] uniform drones: positions in [-1, 1]², heights in [0, 1]."""
    u = torch.rand(count, drones, 3, generator=generator, dtype=torch.float64)
    return torch.cat([2 * u[..., :2] - 1, u[..., 2:]], dim=-1)


def clamp_drones(drones: Tensor) -> Tensor:
    """Drones projected into [-1, 1]² × [0, 1]."""
    return torch.cat([drones[..., :2].clamp(-1.0, 1.0), drones[..., 2:].clamp(0.0, 1.0)], dim=-1)


def clamp_lumberjacks(lumberjacks: Tensor) -> Tensor:
    return lumberjacks.clamp(-1.0, 1.0)


class SurveillanceGame:
    """Areal surveillance: m drones maximise r_D,1p = ∫_Q cvg ρ. A one-player game: the attacker's
    action is empty ([B, 0]) and its reward 0."""

    def __init__(self, forest: CoverageForest, drones: int, params: CoverageParams | None = None) -> None:
        if not 1 <= drones <= MAX_DRONES:
            raise ValueError(f"drones must be in [1, {MAX_DRONES}]")
        self.forest, self.drones, self.params = forest, drones, params or CoverageParams()
        self.info = GameInfo(
            name="coverage_surveillance",
            zero_sum=False,
            differentiable=True,
            action_shapes=((drones, 3), (0,)),
        )

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        if player is Player.ATTACKER:
            return torch.zeros(count, 0, dtype=torch.float64)
        return sample_drones(count, self.drones, generator)

    def coverage(self, u_defender: Tensor) -> Tensor:
        """[B, m, 3] -> r_D,1p [B], differentiable by the coverage gradient theorem."""
        return surveillance_reward(clamp_drones(u_defender), self.forest, self.params)

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        r_defender = self.coverage(u_defender)
        return r_defender, torch.zeros_like(r_defender)


class AdversarialCoverageGame:
    """Adversarial coverage: m drones [B, m, 3] against n lumberjacks [B, n, 2], zero-sum."""

    def __init__(
        self, forest: CoverageForest, drones: int, lumberjacks: int, params: CoverageParams | None = None
    ) -> None:
        if not 1 <= drones <= MAX_DRONES:
            raise ValueError(f"drones must be in [1, {MAX_DRONES}]")
        if not 1 <= lumberjacks <= MAX_LUMBERJACKS:
            raise ValueError(f"lumberjacks must be in [1, {MAX_LUMBERJACKS}]")
        self.forest, self.drones, self.lumberjacks = forest, drones, lumberjacks
        self.params = params or CoverageParams()
        self.info = GameInfo(
            name="coverage_adversarial",
            zero_sum=True,
            differentiable=True,
            action_shapes=((drones, 3), (lumberjacks, 2)),
        )

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        if player is Player.DEFENDER:
            return sample_drones(count, self.drones, generator)
        return 2 * torch.rand(count, self.lumberjacks, 2, generator=generator, dtype=torch.float64) - 1

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        """The reported rewards (r_D, r_A) [B]: no intrinsic term."""
        return adversarial_rewards(
            clamp_drones(u_defender), clamp_lumberjacks(u_attacker), self.forest, self.params
        )

    def defender_learning_reward(self, u_defender: Tensor, u_attacker: Tensor) -> Tensor:
        """r_D + μ·r_D,1p: what the defender learns on (§7.2.6), never reported."""
        r_defender, _ = self.reward(u_defender, u_attacker)
        surveillance = surveillance_reward(clamp_drones(u_defender), self.forest, self.params)
        return r_defender + self.params.intrinsic_weight * surveillance
