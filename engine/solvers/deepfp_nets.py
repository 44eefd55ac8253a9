"""The networks of DeepFP (dissertation §6.2, Appendix A.1): best-response generators and the game model.

Only modules and their action codecs live here; the algorithm is in `engine.solvers.deepfp`.
A codec says how a player's raw network output becomes a legal action and how an action is fed
to the game model, so the same two modules serve every game.
"""

from __future__ import annotations

import itertools
import math
from typing import Protocol

import torch
from torch import Tensor, nn


class ActionCodec(Protocol):
    """Maps between a best-response network's raw output and a player's actions."""

    raw_size: int
    """width of the raw output the best-response network produces"""
    feature_size: int
    """width of one action row as the game model sees it"""

    def decode(self, raw: Tensor) -> Tensor:
        """[B, raw_size] -> [B, *action_shape], differentiable."""
        ...

    def features(self, actions: Tensor) -> Tensor:
        """[B, *action_shape] -> [B, rows, feature_size] (rows: the player's resources)."""
        ...


class ScalarCodec:
    """One real action in [low, high]: low + (high - low)·sigmoid(raw) (SPEC §2.2's 4σ - 2 and a·σ)."""

    raw_size = 1
    feature_size = 1

    def __init__(self, low: float, high: float) -> None:
        self.low, self.high = low, high

    def decode(self, raw: Tensor) -> Tensor:
        return self.low + (self.high - self.low) * torch.sigmoid(raw[:, 0])  # [B]

    def features(self, actions: Tensor) -> Tensor:
        return actions.reshape(-1, 1, 1)  # [B, 1, 1]


class PolarCodec:
    """k resources at polar (radius, angle): sigmoid radii, linear angles ×π taken mod 2π (Appendix A.1).

    Appendix A.1's linear angle head covers [-1, 1] before the modulo; scaling it by π makes that
    span the whole circle, so a freshly initialised network already spreads its lumberjacks around
    the forest instead of sending them all within a radian of angle 0.

    The game model sees each resource as (x, y, radius) rather than (radius, angle): the same
    information without the jump at 2π, which a smooth network would otherwise have to learn.
    """

    feature_size = 3

    def __init__(self, resources: int) -> None:
        self.resources = resources
        self.raw_size = 2 * resources

    def decode(self, raw: Tensor) -> Tensor:
        radius = torch.sigmoid(raw[:, : self.resources])  # [B, k]
        angle = torch.remainder(math.pi * raw[:, self.resources :], math.tau)  # [B, k]
        return torch.stack((radius, angle), dim=-1)  # [B, k, 2]

    def features(self, actions: Tensor) -> Tensor:
        radius, angle = actions[..., 0], actions[..., 1]  # [B, k]
        return torch.stack((radius * torch.cos(angle), radius * torch.sin(angle), radius), dim=-1)


def mlp(sizes: list[int], final_activation: bool) -> nn.Sequential:
    """Dense layers with ReLU between them, Glorot-uniform weights and zero biases.

    That is the thesis's TensorFlow default; PyTorch's default init shrinks the signal so much that a
    fresh best-response network put every lumberjack within ±0.01 of one radius.
    """
    layers: list[nn.Module] = []
    for index, (width_in, width_out) in enumerate(itertools.pairwise(sizes)):
        linear = nn.Linear(width_in, width_out)
        nn.init.xavier_uniform_(linear.weight)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if final_activation or index < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class BestResponseNet(nn.Module):
    """z ~ N(0, I) -> an action: an implicit density over the player's actions (§6.2.2)."""

    def __init__(self, codec: ActionCodec, noise_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.codec, self.noise_dim = codec, noise_dim
        self.body = mlp([noise_dim, *hidden, codec.raw_size], final_activation=False)

    def forward(self, noise: Tensor) -> Tensor:
        return self.codec.decode(self.body(noise))  # [B, noise_dim] -> [B, *action_shape]

    def sample(self, count: int, generator: torch.Generator) -> Tensor:
        noise = torch.randn(count, self.noise_dim, generator=generator)  # [B, noise_dim]
        return self(noise)


class GameModelNet(nn.Module):
    """(u_D, u_A) -> (r̂_D, r̂_A): per-player DeepSets embeddings, concatenated, then an MLP (Appendix A.1).

    Each player's action rows pass through an embedding shared across that player's rows and
    are summed, so the prediction ignores the order of guards and of lumberjacks.
    """

    def __init__(
        self,
        codecs: tuple[ActionCodec, ActionCodec],
        embedding: tuple[int, ...],
        hidden: tuple[int, ...],
        reward_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.codecs = codecs
        self.embeddings = nn.ModuleList(
            mlp([codec.feature_size, *embedding], final_activation=True) for codec in codecs
        )
        self.head = mlp([2 * embedding[-1], *hidden, 2], final_activation=False)
        # Rewards of tens to hundreds of trees: predicting r / scale keeps the targets O(1).
        self.register_buffer("reward_scale", torch.tensor(float(reward_scale)))

    def forward(self, u_defender: Tensor, u_attacker: Tensor) -> Tensor:
        embedded = [
            net(codec.features(actions)).sum(dim=1)  # [B, rows, F] -> [B, E]
            for net, codec, actions in zip(
                self.embeddings, self.codecs, (u_defender, u_attacker), strict=True
            )
        ]
        return self.head(torch.cat(embedded, dim=-1)) * self.reward_scale  # [B, 2]


def default_reward_scale(reward_bound: float) -> float:
    """A round scale near the largest reward magnitude (the game model predicts reward / scale)."""
    return float(10 ** math.floor(math.log10(max(reward_bound, 1e-6)))) if reward_bound > 0 else 1.0
