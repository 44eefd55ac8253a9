"""Ring strategies: the forest defender baseline that DeepFP must beat for m, n > 1 (issue 4).

Guard i stands on a circle of radius r_i at a uniform random angle, independently of the others,
so coverage is rotation-invariant; `best_ring` draws `candidates` radius vectors from the grid
{0.05, 0.10, ..., 1.0} (for m = 1 it tries the whole grid) and keeps the one the exact evaluator
scores lowest. It is a strong heuristic wherever trees lie in rings (F3's arch), not a straw man.
"""

from __future__ import annotations

import torch
from torch import Tensor

from engine.forest.exploitability import StopCheck, exploitability
from engine.forest.game import TWO_PI, ForestGame

RADIUS_GRID = torch.arange(1, 21, dtype=torch.float64) * 0.05


def ring_strategy(radii: Tensor, samples: int, generator: torch.Generator) -> Tensor:
    """[m] radii -> [samples, m, 2] polar guard placements at independent uniform angles."""
    angles = TWO_PI * torch.rand(samples, radii.shape[0], generator=generator, dtype=torch.float64)
    return torch.stack((radii.double().expand(samples, -1), angles), dim=-1)


def best_ring(
    game: ForestGame, candidates: int = 20, samples: int = 2000, seed: int = 0, should_stop: StopCheck = None
) -> tuple[float, Tensor]:
    """(ε_D, radii [m]) of the best of `candidates` random ring strategies, on `samples` samples
    (`should_stop`: the exact evaluator's cancellation check)."""
    generator = torch.Generator().manual_seed(seed)
    if game.guards == 1:
        radii_sets = RADIUS_GRID.reshape(-1, 1)
    else:
        radii_sets = RADIUS_GRID[
            torch.randint(len(RADIUS_GRID), (candidates, game.guards), generator=generator)
        ]
    best_epsilon, best_radii = float("inf"), radii_sets[0]
    for radii in radii_sets:
        strategy = ring_strategy(radii, samples, generator)
        epsilon = exploitability(game, strategy, should_stop=should_stop).total
        if epsilon < best_epsilon:
            best_epsilon, best_radii = epsilon, radii
    return best_epsilon, best_radii
