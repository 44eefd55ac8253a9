"""Forests and drone placements shared by the coverage tests."""

from __future__ import annotations

import shapely
import torch

from engine.coverage.field import CoverageForest, Grid

SHAPE = shapely.Polygon([(-0.9, -0.8), (0.8, -0.9), (0.9, 0.7), (-0.1, 0.9), (-0.8, 0.4)])


def two_clusters(bins: int, total: float = 20_000.0) -> CoverageForest:
    """A dense cluster, a second one ~60% as dense, and a thin background, on `bins` × `bins`."""
    grid = Grid(bins)
    centres = grid.centres
    density = (
        torch.exp(-(centres - torch.tensor([0.35, 0.2])).square().sum(-1) / 0.03)
        + 0.6 * torch.exp(-(centres - torch.tensor([-0.4, -0.35])).square().sum(-1) / 0.02)
        + 0.05
    )
    return CoverageForest.from_grid(SHAPE, density, total, grid)


def random_drones(count: int, m: int, seed: int, low: float = 0.05, high: float = 0.5) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(count, m, 3, generator=generator, dtype=torch.float64)
    return torch.cat([1.6 * u[..., :2] - 0.8, low + (high - low) * u[..., 2:]], dim=-1)
