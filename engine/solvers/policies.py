"""Stochastic policies for policy-gradient game solving (dissertation ch. 5, §5.5; SPEC §2.1).

A policy samples actions together with their log-probabilities, so REINFORCE-style updates
(`optgradfp.py`) need nothing else from it. `SoftmaxPolicy` is a distribution over a finite action
set (matrix games; RPS in §5.6.4); the forest's logit-normal policies and its CNN are in
`engine/forest/cnn.py`. Modules draw their initial weights from torch's global generator: build them
under `seeded`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Protocol, TypeVar

import torch
from torch import Tensor, nn

from engine.game import MixedStrategy

T = TypeVar("T")


class Policy(Protocol):
    """What the policy-gradient solvers need of a policy."""

    def parameters(self) -> Iterator[nn.Parameter]: ...

    def sample(self, count: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        """(`count` actions [count, *action_shape], their log-probabilities [count], differentiable
        in the policy's parameters)."""
        ...

    def mixed(self, count: int, generator: torch.Generator) -> MixedStrategy:
        """The policy as a mixed strategy: exact for a finite one, else `count` samples."""
        ...


class SoftmaxPolicy(nn.Module):
    """A mixed strategy over `actions` pure actions: softmax of free logits."""

    def __init__(self, actions: int) -> None:
        super().__init__()
        self.logits = nn.Parameter(torch.randn(actions, dtype=torch.float64))  # [K]

    def probabilities(self) -> Tensor:
        return torch.softmax(self.logits, -1)  # [K]

    def sample(self, count: int, generator: torch.Generator) -> tuple[Tensor, Tensor]:
        probabilities = self.probabilities()
        actions = torch.multinomial(probabilities.detach(), count, replacement=True, generator=generator)
        return actions, torch.log_softmax(self.logits, -1)[actions]  # [count], [count]

    @torch.no_grad()
    def mixed(self, count: int, generator: torch.Generator) -> MixedStrategy:
        probabilities = self.probabilities()
        return MixedStrategy(torch.arange(probabilities.shape[0]), probabilities.clone())


def seeded(build: Callable[[], T], seed: int) -> T:
    """`build()` with torch's global generator seeded, and restored afterwards."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return build()
