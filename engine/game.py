"""The `Game` interface every game implements, and mixed strategies held as samples."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor


class Player(IntEnum):
    """Two players: the defender D (row player, player 1) and the attacker A (column, player 2)."""

    DEFENDER = 0
    ATTACKER = 1

    @property
    def opponent(self) -> Player:
        return Player(1 - int(self))


@dataclass(frozen=True)
class GameInfo:
    name: str
    zero_sum: bool
    differentiable: bool
    action_shapes: tuple[tuple[int, ...], tuple[int, ...]]
    """per player, the shape of one pure action (without the batch dimension)"""
    discrete: bool = False
    """actions are indices into a finite action set (a matrix game)"""


@dataclass
class MixedStrategy:
    """A mixed strategy as samples of pure actions, optionally weighted.

    `weights=None` means the samples are equally likely (an empirical distribution, as fictitious
    play's belief); finite games carry every pure action once with its probability as weight.
    """

    samples: Tensor  # [N, *action_shape]
    weights: Tensor | None = None  # [N], sums to 1

    def __post_init__(self) -> None:
        if self.samples.shape[0] == 0:
            raise ValueError("a mixed strategy needs at least one sample")
        if self.weights is not None and self.weights.shape != self.samples.shape[:1]:
            raise ValueError("weights must have one entry per sample")

    @property
    def probabilities(self) -> Tensor:
        """[N] the probability of each sample."""
        if self.weights is not None:
            return self.weights
        count = self.samples.shape[0]
        return torch.full((count,), 1.0 / count, dtype=torch.float64)

    def mean(self) -> Tensor:
        """[*action_shape] the expected action."""
        probs = self.probabilities.to(self.samples.dtype)
        return torch.tensordot(probs, self.samples, dims=1)

    def thinned(self, max_samples: int) -> MixedStrategy:
        """At most `max_samples` evenly spaced samples (keeps an empirical belief's shape cheaply)."""
        count = self.samples.shape[0]
        if count <= max_samples or self.weights is not None:
            return self
        index = torch.linspace(0, count - 1, max_samples).round().long()
        return MixedStrategy(self.samples[index])


@dataclass(frozen=True)
class BestResponse:
    """A pure best response of `player` and the expected reward it earns against the opponent's mix."""

    player: Player
    action: Tensor  # [*action_shape]
    value: float


@runtime_checkable
class Game(Protocol):
    """Two-player game with batched rewards; rows of a batch are independent games."""

    info: GameInfo

    def sample_actions(self, player: Player, count: int, generator: torch.Generator) -> Tensor:
        """[count, *action_shape] uniformly random pure actions of `player`."""
        ...

    def reward(self, u_defender: Tensor, u_attacker: Tensor) -> tuple[Tensor, Tensor]:
        """[B, *Sd], [B, *Sa] -> (r_defender [B], r_attacker [B])."""
        ...


@runtime_checkable
class ExactBestResponseGame(Game, Protocol):
    """A game that can compute an exact pure best response to any mixed strategy of the opponent."""

    def best_response(self, player: Player, opponent: MixedStrategy) -> BestResponse: ...


class PayoffMatrixGame(Game, Protocol):
    """A finite zero-sum game given by the defender's payoff matrix (what LP and matrix fictitious play
    need of it; `engine.classic.matrix.MatrixGame` is one)."""

    payoff: Tensor
    """[rows, cols] r_D of each pure pair; r_A = -r_D"""

    @property
    def shape(self) -> tuple[int, int]: ...

    def mixed(self, probabilities: Tensor, player: Player) -> MixedStrategy:
        """The mixed strategy over all of `player`'s pure actions with these probabilities."""
        ...


class ScalarGame(Game, Protocol):
    """A game of one bounded real action each, with a closed-form best response to the opponent's
    mean action (what continuous fictitious play needs; `engine.classic.continuous`'s games are)."""

    bounds: tuple[tuple[float, float], tuple[float, float]]

    def best_response_to_mean(self, player: Player, opponent_mean: float) -> float: ...

    def clip(self, player: Player, action: float) -> float: ...


def expected_rewards(
    game: Game, defender: MixedStrategy, attacker: MixedStrategy, max_samples: int = 1000
) -> tuple[float, float]:
    """(E[r_D], E[r_A]) when both players mix independently: every pair of (thinned) samples."""
    defender, attacker = defender.thinned(max_samples), attacker.thinned(max_samples)
    count_d, count_a = defender.samples.shape[0], attacker.samples.shape[0]
    u_defender = defender.samples.repeat_interleave(count_a, dim=0)  # [Nd*Na, *Sd]
    u_attacker = attacker.samples.repeat(count_d, *([1] * (attacker.samples.dim() - 1)))  # [Nd*Na, *Sa]
    pair_probs = torch.outer(defender.probabilities, attacker.probabilities).reshape(-1)  # [Nd*Na]
    r_defender, r_attacker = game.reward(u_defender, u_attacker)
    pair_probs = pair_probs.to(r_defender.dtype)
    return float(pair_probs @ r_defender), float(pair_probs @ r_attacker)
