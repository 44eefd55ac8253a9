"""Seeded families of coverage forests for tests and benchmarks (Table 7.1 uses "5 different forest
instances differing in shape and tree density"; the thesis does not publish them, so these are ours).

Five shapes, each drawn from its own seeded random stream so a name and a seed always give the same
forest, whatever else is built:

- `hexagon`: a convex polygon (the hull of jittered points on an ellipse), uniform density.
- `l_clusters`: an L-shaped (concave) polygon with its trees as points in Gaussian clusters.
- `ring_raster`: a polygon with an off-centre hole, the density a smooth random raster.
- `strip`: a thin rotated strip with a density that rises along it (a raster).
- `two_patches`: a MultiPolygon of two disjoint patches, uniform tree points, one patch twice as dense.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import shapely
import torch
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from engine.coverage.field import CoverageForest, Grid

DEFAULT_TREES = 50_000
"""trees (or total mass) per forest"""
_EXTENT = shapely.box(-0.98, -0.98, 0.98, 0.98)
"""every forest stays inside [-1, 1]² with a margin of one bin at 100 bins"""

ForestBuilder = Callable[[np.random.Generator, Grid, int], CoverageForest]


def _jittered_polygon(
    rng: np.random.Generator, centre: tuple[float, float], radius: float, vertices: int, jitter: float
) -> shapely.Polygon:
    """A star-shaped polygon: `vertices` points at radius × U[1 - jitter, 1], angles jittered."""
    angles = (np.arange(vertices) + rng.uniform(-0.3, 0.3, vertices)) * (2 * math.pi / vertices)
    radii = radius * rng.uniform(1 - jitter, 1.0, vertices)
    points = np.stack([centre[0] + radii * np.cos(angles), centre[1] + radii * np.sin(angles)], axis=1)
    return shapely.Polygon(points)


def _clip(geometry: BaseGeometry) -> BaseGeometry:
    return shapely.make_valid(geometry).intersection(_EXTENT)


def hexagon(rng: np.random.Generator, grid: Grid, trees: int) -> CoverageForest:
    angles = (np.arange(6) + rng.uniform(-0.25, 0.25, 6)) * (2 * math.pi / 6)
    axes = rng.uniform(0.6, 0.85, 2)
    points = np.stack([axes[0] * np.cos(angles), axes[1] * np.sin(angles)], axis=1)
    polygon = shapely.MultiPoint(points + rng.uniform(-0.1, 0.1, 2)).convex_hull
    return CoverageForest.uniform(_clip(polygon), float(trees), grid)


def l_clusters(rng: np.random.Generator, grid: Grid, trees: int) -> CoverageForest:
    arm = rng.uniform(0.45, 0.6)  # width of each arm of the L
    low, high = -0.85, rng.uniform(0.7, 0.85)
    shape = shapely.union(shapely.box(low, low, high, low + arm), shapely.box(low, low, low + arm, high))
    shape = affinity.rotate(shape, float(rng.choice([0, 90, 180, 270])), origin=(0, 0))
    shape = _clip(shape)
    # cluster centres inside the L; clusters spill over its edges, and those trees are dropped
    minx, miny, maxx, maxy = shape.bounds
    centres: list[np.ndarray] = []
    while len(centres) < 4:
        candidate = rng.uniform((minx, miny), (maxx, maxy))
        if shape.contains(shapely.Point(*candidate)):
            centres.append(candidate)
    spreads = rng.uniform(0.08, 0.2, 4)
    shares = rng.dirichlet(np.full(4, 2.0))
    counts = rng.multinomial(2 * trees, shares)  # twice over: trees falling outside Q are dropped
    points = np.concatenate(
        [rng.normal(c, s, (n, 2)) for c, s, n in zip(centres, spreads, counts, strict=True)]
    )
    points = points[shapely.contains_xy(shape, points[:, 0], points[:, 1])]
    points = points[rng.permutation(len(points))[:trees]]
    return CoverageForest.from_trees(shape, torch.from_numpy(points), grid)


def _smooth_field(rng: np.random.Generator, grid: Grid, waves: int, frequency: float) -> torch.Tensor:
    """[B1, B2] a smooth random field: a sum of `waves` random plane waves at the bin centres."""
    xy = grid.centres.numpy()  # [B1, B2, 2]
    field = np.zeros(xy.shape[:2])
    for _ in range(waves):
        direction = rng.normal(size=2)
        direction *= rng.uniform(0.5, 1.0) * frequency / np.linalg.norm(direction)
        field += np.cos(xy @ direction + rng.uniform(0, 2 * math.pi)) / waves
    return torch.from_numpy(field)


def ring_raster(rng: np.random.Generator, grid: Grid, trees: int) -> CoverageForest:
    shell = _jittered_polygon(rng, (0.0, 0.0), rng.uniform(0.8, 0.92), 9, 0.2)
    hole = _jittered_polygon(rng, tuple(rng.uniform(-0.2, 0.2, 2)), rng.uniform(0.22, 0.32), 7, 0.2)
    density = torch.exp(2.0 * _smooth_field(rng, grid, waves=5, frequency=4.0))  # ratios up to ~e⁴
    return CoverageForest.from_grid(_clip(shell.difference(hole)), density, float(trees), grid)


def strip(rng: np.random.Generator, grid: Grid, trees: int) -> CoverageForest:
    width = rng.uniform(0.18, 0.3)
    shape = affinity.rotate(
        shapely.box(-0.9, -width / 2, 0.9, width / 2), float(rng.uniform(0, 180)), origin=(0, 0)
    )
    shape = affinity.translate(shape, *rng.uniform(-0.05, 0.05, 2))
    angle = math.radians(float(rng.uniform(0, 360)))
    along = grid.centres[..., 0] * math.cos(angle) + grid.centres[..., 1] * math.sin(angle)
    return CoverageForest.from_grid(_clip(shape), 1.0 + 0.8 * along, float(trees), grid)


def two_patches(rng: np.random.Generator, grid: Grid, trees: int) -> CoverageForest:
    corner = rng.choice([-1.0, 1.0], 2) * rng.uniform(0.35, 0.5, 2)
    first = _jittered_polygon(rng, tuple(corner), rng.uniform(0.35, 0.45), 5, 0.3)
    second = _jittered_polygon(rng, tuple(-corner), rng.uniform(0.3, 0.4), 6, 0.3)
    second = second.difference(first.buffer(0.05))  # disjoint whatever the draw
    patches = [_clip(first), _clip(second)]
    shape = shapely.MultiPolygon([p for patch in patches for p in getattr(patch, "geoms", [patch])])
    counts = rng.multinomial(
        trees, np.array([2 * patches[0].area, patches[1].area]) / (2 * patches[0].area + patches[1].area)
    )
    points = []
    for patch, count in zip(patches, counts, strict=True):
        minx, miny, maxx, maxy = patch.bounds
        kept = np.empty((0, 2))
        while len(kept) < count:  # rejection sampling inside the patch
            candidates = rng.uniform((minx, miny), (maxx, maxy), (2 * count, 2))
            kept = np.concatenate(
                [kept, candidates[shapely.contains_xy(patch, candidates[:, 0], candidates[:, 1])]]
            )
        points.append(kept[:count])
    return CoverageForest.from_trees(shape, torch.from_numpy(np.concatenate(points)), grid)


FOREST_BUILDERS: dict[str, ForestBuilder] = {
    "hexagon": hexagon,
    "l_clusters": l_clusters,
    "ring_raster": ring_raster,
    "strip": strip,
    "two_patches": two_patches,
}
FOREST_NAMES = tuple(FOREST_BUILDERS)


def coverage_forest(
    name: str, seed: int = 0, grid: Grid | None = None, trees: int = DEFAULT_TREES
) -> CoverageForest:
    """The forest `name` of family `seed` on `grid` (200 × 200 by default)."""
    if name not in FOREST_BUILDERS:
        raise KeyError(f"unknown forest {name!r}; known: {', '.join(FOREST_NAMES)}")
    rng = np.random.default_rng([seed, FOREST_NAMES.index(name)])
    return FOREST_BUILDERS[name](rng, grid or Grid(), trees)


def coverage_forest_family(
    seed: int = 0, grid: Grid | None = None, trees: int = DEFAULT_TREES
) -> dict[str, CoverageForest]:
    """All five forests of family `seed`, by name."""
    return {name: coverage_forest(name, seed, grid, trees) for name in FOREST_NAMES}
