"""The forest's policies for policy-gradient solving (dissertation §5.5; SPEC §2.1): every coordinate
of a forest action [k, 2] (radius, angle / 2π) independently logit-normal, with the normal's means
and standard deviations from a `PolicyNet`:
- `FreeParameters`: the means and raw deviations themselves (one state),
- `ForestCNN`: the thesis's CNN from a 120 × 120 image of the forest to them (Fig. 5.1), which
  also generalises over forests.
Deviations are ReLU(raw) + 0.1, as the thesis's heads: no policy collapses to a point.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor, nn

from engine.forest.game import TWO_PI, Forest
from engine.game import MixedStrategy

IMAGE_SIZE = 120
"""the policy networks' view of a forest: a 120 × 120 grayscale image (SPEC §2.1)"""
MIN_DEVIATION = 0.1
"""added to the ReLU of every standard deviation head (§5.5.3)"""


class PolicyNet(Protocol):
    resources: int

    def parameters(self) -> Iterator[nn.Parameter]: ...

    def __call__(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """images [B, 1, 120, 120] -> (means [B, k, 2], deviations [B, k, 2]) of the normals."""
        ...


class FreeParameters(nn.Module):
    """The normals' means and raw deviations as free parameters: one state, whatever the image."""

    def __init__(self, resources: int) -> None:
        super().__init__()
        self.resources = resources
        self.mean = nn.Parameter(0.5 * torch.randn(resources, 2))  # [k, 2]
        self.raw_deviation = nn.Parameter(0.5 + 0.1 * torch.randn(resources, 2))

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        batch = images.shape[0]
        deviation = torch.relu(self.raw_deviation) + MIN_DEVIATION
        return self.mean.expand(batch, -1, -1), deviation.expand(batch, -1, -1)


class ForestCNN(nn.Module):
    """Fig. 5.1: conv 64 8×8 /2 ReLU → conv 32 4×4 /2 ReLU → dense 64·k tanh → four heads of k units
    (the radius' and angle's means, linear; their deviations, ReLU + 0.1).

    `pool` > 1 averages the second conv's 27 × 27 maps over pool × pool cells before the dense
    layer: that layer is 23,328 × 64k weights at pool 1 (24 MB as float16 for k = 8, nearly all of
    the net and of its step time) and 2,592 × 64k at pool 3 (2.7 MB). Pool 1 is the thesis's net."""

    def __init__(self, resources: int, pool: int = 1) -> None:
        super().__init__()
        if pool < 1:
            raise ValueError("pool must be at least 1")
        self.resources, self.pool = resources, pool
        convolutions: list[nn.Module] = [
            nn.Conv2d(1, 64, 8, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 32, 4, stride=2),
            nn.ReLU(),
        ]
        side = ((IMAGE_SIZE - 8) // 2 + 1 - 4) // 2 + 1  # 27
        if pool > 1:
            convolutions.append(nn.AvgPool2d(pool))
            side //= pool
        self.features = nn.Sequential(*convolutions, nn.Flatten())
        self.hidden = nn.Linear(32 * side * side, 64 * resources)
        self.heads = nn.Linear(64 * resources, 4 * resources)  # the four heads side by side

    def widen(self, raw_deviation: float) -> ForestCNN:
        """Start the deviation heads at about ReLU(raw_deviation) + 0.1 for every image (their weights
        shrunk 10×): a policy that covers much of the disk explores where a narrow one, far from any
        catch, gets no policy-gradient signal at all."""
        with torch.no_grad():
            deviation_rows = slice(2 * self.resources, 4 * self.resources)
            self.heads.bias[deviation_rows] = raw_deviation
            self.heads.weight[deviation_rows] *= 0.1
        return self

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        hidden = torch.tanh(self.hidden(self.features(images)))  # [B, 64k]
        heads = self.heads(hidden).reshape(-1, 4, self.resources)  # [B, 4, k]
        mean = heads[:, :2].transpose(1, 2)  # [B, k, 2]
        deviation = torch.relu(heads[:, 2:].transpose(1, 2)) + MIN_DEVIATION  # [B, k, 2]
        return mean, deviation


@dataclass
class LogitNormalPolicy:
    """Forest actions [k, 2] polar: radius = sigmoid(z_0), angle = 2π·sigmoid(z_1), z ~ N(mean, dev²)
    with (mean, dev) = net(image). The log-probability is the normals' (the logit's Jacobian does
    not depend on the parameters, so the gradient is the same)."""

    net: nn.Module
    image: Tensor
    """[1, 1, 120, 120] the state the policy answers"""

    def parameters(self) -> Iterator[nn.Parameter]:
        return self.net.parameters()

    def _normal(self) -> tuple[Tensor, Tensor]:
        mean, deviation = self.net(self.image.to(next(iter(self.net.parameters())).dtype))
        return mean[0].to(torch.float64), deviation[0].to(torch.float64)  # [k, 2] each

    def sample(self, count: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        mean, deviation = self._normal()
        actions, log_prob = logit_normal_sample(mean[None], deviation[None], count, generator)
        return actions[0], log_prob[0]

    @torch.no_grad()
    def mixed(self, count: int, generator: torch.Generator) -> MixedStrategy:
        """`count` samples [count, k, 2], equally likely."""
        return MixedStrategy(self.sample(count, generator)[0])


def logit_normal_sample(
    mean: Tensor, deviation: Tensor, count: int, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """Per state (mean, deviation) [F, k, 2] -> (`count` polar actions [F, count, k, 2], their
    log-probabilities [F, count], differentiable in mean and deviation)."""
    mean, deviation = mean.double().unsqueeze(1), deviation.double().unsqueeze(1)  # [F, 1, k, 2]
    noise = torch.randn(mean.shape[0], count, *mean.shape[2:], generator=generator, dtype=torch.float64)
    logits = (mean + deviation * noise).detach()  # [F, count, k, 2]
    log_prob = (
        -0.5 * ((logits - mean) / deviation) ** 2 - torch.log(deviation) - 0.5 * math.log(2 * math.pi)
    ).sum((-1, -2))
    unit = torch.sigmoid(logits)
    return torch.stack((unit[..., 0], TWO_PI * unit[..., 1]), -1), log_prob


def forest_image(forest: Forest, size: int = IMAGE_SIZE) -> Tensor:
    """[1, 1, size, size] the forest's tree mass per pixel over [-1, 1]² (row 0 at y = +1), scaled
    to a maximum of 1: the state the policy networks see."""
    image = torch.zeros(size * size, dtype=torch.float64)
    if forest.points.shape[0]:
        column = ((forest.points[:, 0] + 1) / 2 * size).long().clamp(0, size - 1)
        row = ((1 - forest.points[:, 1]) / 2 * size).long().clamp(0, size - 1)
        image.index_add_(0, row * size + column, forest.weights.to(torch.float64))
        image /= image.max().clamp(min=1e-12)
    return image.reshape(1, 1, size, size).float()
