"""Discretised LP baseline for the forest game with one guard and one lumberjack (SPEC §2.2).

Polar space is cut into 72 angular × 20 radial bins of equal widths; R_ij is the mean defender
reward of 20 random placements of the guard in bin i and the lumberjack in bin j; the defender's
maximin mix over bins solves max v s.t. Σ_i π_i R_ij >= v ∀j (HiGHS). Its duals are the
attacker's minimax mix. Mixed strategies are returned as samples: a bin drawn by its
probability, then a point uniform in the bin (uniform in radius and in angle, as the bins are).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from engine.forest.game import TWO_PI, ForestGame
from engine.game import MixedStrategy
from engine.solvers.lp import solve_zero_sum


@dataclass(frozen=True)
class DLPConfig:
    angular_bins: int = 72
    """bins in angle, each 2π/72 wide"""
    radial_bins: int = 20
    """bins in radius, each 1/20 wide"""
    placements: int = 20
    """random (guard, lumberjack) placements averaged per bin pair"""
    samples: int = 1000
    """samples drawn from each side's mixed strategy"""
    seed: int = 0


def bin_points(bins: Tensor, config: DLPConfig, generator: torch.Generator) -> Tensor:
    """Uniform points inside polar bins: [K] bin index -> [K, 2] (rho, phi)."""
    radial = bins % config.radial_bins
    angular = bins // config.radial_bins
    u = torch.rand(bins.shape[0], 2, generator=generator, dtype=torch.float64)
    rho = (radial + u[:, 0]) / config.radial_bins
    phi = (angular + u[:, 1]) * (TWO_PI / config.angular_bins)
    return torch.stack((rho, phi), dim=-1)


def payoff_matrix(game: ForestGame, config: DLPConfig, generator: torch.Generator) -> np.ndarray:
    """R [bins, bins]: mean defender reward with the guard in bin i and the lumberjack in bin j."""
    count = config.angular_bins * config.radial_bins
    every = torch.arange(count)
    guards = torch.stack(
        [bin_points(every, config, generator) for _ in range(config.placements)], 1
    )  # [N, P, 2]
    lumberjacks = torch.stack([bin_points(every, config, generator) for _ in range(config.placements)], 1)
    payoff = torch.empty(count, count, dtype=torch.float64)
    for i in range(count):  # one guard bin at a time: [N*P] games, the k-th guard with the k-th lumberjack
        u_defender = guards[i].unsqueeze(0).expand(count, -1, -1).reshape(-1, 1, 2)  # [N*P, 1, 2]
        u_attacker = lumberjacks.reshape(-1, 1, 2)  # [N*P, 1, 2]
        payoff[i] = game.reward(u_defender, u_attacker)[0].reshape(count, config.placements).mean(-1)
    return payoff.numpy()


class DLPSolver:
    """One `step()`: build R, solve the LP. `strategy()` then samples both mixes."""

    def __init__(self, game: ForestGame, config: DLPConfig | None = None) -> None:
        if game.guards != 1 or game.lumberjacks != 1:
            raise ValueError("DLP handles one guard and one lumberjack only (m = n = 1)")
        self.game, self.config = game, config or DLPConfig()
        self.generator = torch.Generator().manual_seed(self.config.seed)
        self.defender_mix: np.ndarray | None = None
        self.attacker_mix: np.ndarray | None = None
        self.value = math.nan

    @property
    def done(self) -> bool:
        return self.defender_mix is not None

    def step(self) -> dict[str, float]:
        payoff = payoff_matrix(self.game, self.config, self.generator)
        # Dual simplex: on this 1440 × 1440 dense LP 3.9-4.6x faster than interior point (F1, F4, a
        # generated forest; same values), which also reported a generated forest's LP infeasible
        self.defender_mix, self.attacker_mix, self.value = solve_zero_sum(payoff, method="highs-ds")
        return {"lp_value": self.value}

    def sample(self, mix: np.ndarray, count: int) -> Tensor:
        """[count, 1, 2] polar samples of a mix over bins."""
        bins = torch.multinomial(torch.from_numpy(mix), count, replacement=True, generator=self.generator)
        return bin_points(bins, self.config, self.generator).unsqueeze(1)

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        """`config.samples` equally likely samples of each side's mix, [samples, 1, 2] each."""
        if self.defender_mix is None or self.attacker_mix is None:
            raise RuntimeError("call step() first")
        return (
            MixedStrategy(self.sample(self.defender_mix, self.config.samples)),
            MixedStrategy(self.sample(self.attacker_mix, self.config.samples)),
        )
