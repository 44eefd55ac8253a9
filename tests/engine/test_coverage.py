"""The coverage framework against independent references: shapely's areas, exact per-tree sums,
and central finite differences of the exact (shapely, inclusion–exclusion) reward."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
import torch

from engine.coverage.field import BOUNDARY, INTERIOR, CoverageForest, Grid, disc_classes, rasterise
from engine.coverage.rewards import (
    CoverageParams,
    adversarial_rewards,
    capture_probabilities,
    lens_area,
    sensing_quality,
    surveillance_reward,
)

PARAMS = CoverageParams()
GRID = Grid(200)


def random_polygon(rng: np.random.Generator) -> shapely.Polygon:
    """A star-shaped polygon around a random centre, sometimes with a hole."""
    count = int(rng.integers(5, 14))
    angles = np.sort(rng.uniform(0, 2 * np.pi, count))
    radii = rng.uniform(0.3, 0.9, count)
    centre = rng.uniform(-0.1, 0.1, 2)
    shell = np.stack([centre[0] + radii * np.cos(angles), centre[1] + radii * np.sin(angles)], axis=1)
    polygon = shapely.Polygon(np.clip(shell, -0.99, 0.99))
    if rng.random() < 0.5:
        polygon = polygon.difference(shapely.Point(*centre).buffer(0.1))
    return shapely.make_valid(polygon)


def bin_box(row: int, column: int) -> shapely.Polygon:
    w = GRID.width
    return shapely.box(-1 + column * w, -1 + row * w, -1 + (column + 1) * w, -1 + (row + 1) * w)


@pytest.mark.parametrize("seed", range(6))
def test_rasterised_polygons_match_shapely_within_one_ring_of_boundary_bins(seed: int) -> None:
    polygon = random_polygon(np.random.default_rng(seed))
    classes = rasterise(polygon, GRID)
    interior = int((classes == INTERIOR).sum()) * GRID.bin_area
    boundary = int((classes == BOUNDARY).sum()) * GRID.bin_area
    assert interior <= polygon.area <= interior + boundary
    # boundary bins are exactly those the outline passes through: one ring, no thicker
    rows, columns = torch.nonzero(classes == BOUNDARY, as_tuple=True)
    outline = polygon.boundary
    assert all(
        outline.intersects(bin_box(r, c)) for r, c in zip(rows.tolist(), columns.tolist(), strict=True)
    )
    rows, columns = torch.nonzero(classes == INTERIOR, as_tuple=True)
    sample = np.random.default_rng(seed).choice(len(rows), size=min(300, len(rows)), replace=False)
    assert not any(outline.intersects(bin_box(int(rows[i]), int(columns[i]))) for i in sample)


def test_the_closed_form_disc_matches_the_rasteriser_on_a_fine_polygon() -> None:
    centres = torch.tensor([[0.1, -0.2], [-0.5, 0.4]], dtype=torch.float64)
    radii = torch.tensor([0.3, 0.07], dtype=torch.float64)
    closed = disc_classes(centres, radii, GRID)
    for index in range(2):
        disc = shapely.Point(*centres[index].tolist()).buffer(float(radii[index]), quad_segs=512)
        filled = rasterise(disc, GRID)
        # the 2048-gon is a hair inside the circle: they may differ only on bins the circle grazes
        differ = closed[index] != filled
        assert bool(((closed[index] == BOUNDARY) | (filled == BOUNDARY))[differ].all())
        assert int(differ.sum()) <= 0.1 * int((closed[index] == BOUNDARY).sum())


def exact_surveillance_on_trees(trees: np.ndarray, drones: np.ndarray) -> float:
    covered = np.zeros(len(trees))
    miss = np.ones(len(trees))
    for x, y, h in drones:
        inside = np.hypot(trees[:, 0] - x, trees[:, 1] - y) <= h * PARAMS.tan_view
        miss *= 1 - float(sensing_quality(torch.tensor(h), PARAMS)) * inside
        covered += inside
    return float((1 - miss).sum())


def exact_adversarial_on_trees(trees: np.ndarray, drones: np.ndarray, lumberjacks: np.ndarray) -> float:
    escape = 1 - capture_probabilities(torch.tensor(drones)[None], torch.tensor(lumberjacks)[None], PARAMS)
    escape = escape.prod(1)[0].numpy()
    values = [
        PARAMS.chop_value * (np.hypot(trees[:, 0] - x, trees[:, 1] - y) <= PARAMS.chop_radius).sum()
        for x, y in lumberjacks
    ]
    return float(sum(v * (2 * e - 1) for v, e in zip(values, escape, strict=True)))


def clustered_trees(rng: np.random.Generator, count: int = 4000) -> np.ndarray:
    centres = rng.uniform(-0.6, 0.6, (4, 2))
    trees = centres[rng.integers(0, 4, count)] + rng.normal(0, 0.15, (count, 2))
    return np.clip(trees, -0.99, 0.99)


def test_both_rewards_equal_the_exact_per_tree_sums_within_2_percent() -> None:
    """Averaged over random polygons, clustered trees and placements (m = 1, 4, 8): a disc's edge
    crossing a bin misplaces the trees on its far side, so single small discs vary more."""
    errors: dict[str, list[float]] = {"surveillance": [], "adversarial": []}
    for seed in range(6):
        rng = np.random.default_rng(seed)
        polygon = random_polygon(rng)
        forest = CoverageForest.from_trees(polygon, torch.tensor(clustered_trees(rng)), GRID)
        assert forest.trees is not None and len(forest.trees) > 0
        kept = forest.trees.numpy()
        for m in (1, 4, 8):
            drones = np.concatenate([rng.uniform(-0.6, 0.6, (m, 2)), rng.uniform(0.15, 0.5, (m, 1))], axis=1)
            reward = float(surveillance_reward(torch.tensor(drones)[None], forest, PARAMS)[0])
            exact = exact_surveillance_on_trees(kept, drones)
            errors["surveillance"].append(abs(reward - exact) / max(exact, 1.0))
            lumberjacks = kept[rng.choice(len(kept), m)]  # where the trees are, so their discs are full
            r_attacker = adversarial_rewards(
                torch.tensor(drones)[None], torch.tensor(lumberjacks)[None], forest, PARAMS
            )[1]
            exact_a = exact_adversarial_on_trees(kept, drones, lumberjacks)
            scale = PARAMS.chop_value * max(
                1.0,
                float(np.mean([(np.hypot(*(kept - p).T) <= PARAMS.chop_radius).sum() for p in lumberjacks])),
            )
            errors["adversarial"].append(abs(float(r_attacker[0]) - exact_a) / (scale * m))
    assert np.mean(errors["surveillance"]) < 0.02, errors["surveillance"]
    assert np.mean(errors["adversarial"]) < 0.02, errors["adversarial"]


def test_lens_area_matches_shapely_and_its_limits() -> None:
    for distance, r_a, r_b in [
        (0.05, 0.3, 0.1),
        (0.25, 0.2, 0.1),
        (0.29, 0.2, 0.1),
        (0.35, 0.2, 0.1),
        (0.0, 0.1, 0.1),
    ]:
        expected = (
            shapely.Point(0, 0)
            .buffer(r_a, quad_segs=1024)
            .intersection(shapely.Point(distance, 0).buffer(r_b, quad_segs=1024))
            .area
        )
        area = float(lens_area(torch.tensor(distance), torch.tensor(r_a), torch.tensor(r_b)))
        assert area == pytest.approx(expected, rel=1e-4, abs=1e-9)


# --- gradients against finite differences of the exact reward -----------------------------------

FOREST_SHAPE = shapely.Polygon([(-0.9, -0.8), (0.7, -0.9), (0.95, 0.6), (0.0, 0.95), (-0.7, 0.3)])
UNIFORM_TREES = 1000.0


def exact_uniform_surveillance(drones: np.ndarray) -> float:
    """∫_Q cvg ρ for uniform ρ by inclusion–exclusion over the drones' discs (shapely areas)."""
    rho = UNIFORM_TREES / FOREST_SHAPE.area
    discs = [shapely.Point(x, y).buffer(h * PARAMS.tan_view, quad_segs=256) for x, y, h in drones]
    quality = [float(sensing_quality(torch.tensor(h), PARAMS)) for _, _, h in drones]
    total = 0.0
    for size in range(1, len(drones) + 1):
        for subset in itertools.combinations(range(len(drones)), size):
            region = FOREST_SHAPE
            for i in subset:
                region = region.intersection(discs[i])
                if region.is_empty:
                    break
            total += (-1) ** (size + 1) * math.prod(quality[i] for i in subset) * rho * region.area
    return total


def exact_uniform_attacker(drones: np.ndarray, lumberjacks: np.ndarray) -> float:
    rho = UNIFORM_TREES / FOREST_SHAPE.area
    escape = 1 - capture_probabilities(torch.tensor(drones)[None], torch.tensor(lumberjacks)[None], PARAMS)
    escape = escape.prod(1)[0].numpy()
    total = 0.0
    for (x, y), e in zip(lumberjacks, escape, strict=True):
        value = (
            PARAMS.chop_value
            * rho
            * FOREST_SHAPE.intersection(shapely.Point(x, y).buffer(PARAMS.chop_radius, quad_segs=256)).area
        )
        total += value * (2 * e - 1)
    return total


def central_differences(function, point: np.ndarray, step: float = 1e-4) -> np.ndarray:  # type: ignore[no-untyped-def]
    gradient = np.zeros_like(point)
    for index in np.ndindex(point.shape):
        plus, minus = point.copy(), point.copy()
        plus[index] += step
        minus[index] -= step
        gradient[index] = (function(plus) - function(minus)) / (2 * step)
    return gradient


def relative_error(gradient: np.ndarray, reference: np.ndarray) -> float:
    return float(np.abs(gradient - reference).sum() / np.abs(reference).sum())


def random_drones(rng: np.random.Generator, m: int) -> np.ndarray:
    return np.concatenate([rng.uniform(-0.6, 0.6, (m, 2)), rng.uniform(0.1, 0.5, (m, 1))], axis=1)


def test_the_surveillance_gradient_agrees_with_finite_differences_of_the_exact_reward() -> None:
    forest = CoverageForest.uniform(FOREST_SHAPE, UNIFORM_TREES, GRID)
    rng = np.random.default_rng(7)
    errors = []
    for m in (1, 2, 3, 5, 8):
        drones = random_drones(rng, m)
        tensor = torch.tensor(drones)[None].requires_grad_(True)
        surveillance_reward(tensor, forest, PARAMS).sum().backward()
        assert tensor.grad is not None
        errors.append(
            relative_error(tensor.grad[0].numpy(), central_differences(exact_uniform_surveillance, drones))
        )
    assert np.mean(errors) < 0.02, errors


def test_the_adversarial_gradients_agree_with_finite_differences_of_the_exact_reward() -> None:
    forest = CoverageForest.uniform(FOREST_SHAPE, UNIFORM_TREES, GRID)
    rng = np.random.default_rng(3)
    errors = []
    for m in (1, 2, 4, 8):
        drones = random_drones(rng, m)
        lumberjacks = drones[:, :2] + rng.normal(0, 0.1, (m, 2))  # near the drones, so captures matter
        d = torch.tensor(drones)[None].requires_grad_(True)
        lj = torch.tensor(lumberjacks)[None].requires_grad_(True)
        adversarial_rewards(d, lj, forest, PARAMS)[1].sum().backward()
        assert d.grad is not None and lj.grad is not None
        reference_d = central_differences(lambda x: exact_uniform_attacker(x, lumberjacks), drones)  # noqa: B023
        reference_l = central_differences(lambda x: exact_uniform_attacker(drones, x), lumberjacks)  # noqa: B023
        # drones and lumberjacks together: a lone drone far from every lumberjack has no gradient
        errors.append(
            relative_error(
                np.concatenate([d.grad[0].numpy().ravel(), lj.grad[0].numpy().ravel()]),
                np.concatenate([reference_d.ravel(), reference_l.ravel()]),
            )
        )
    assert np.mean(errors) < 0.02, errors


def test_a_batch_equals_its_rows_one_by_one() -> None:
    forest = CoverageForest.uniform(FOREST_SHAPE, UNIFORM_TREES, GRID)
    generator = torch.Generator().manual_seed(0)
    drones = torch.cat(
        [torch.rand(5, 3, 2, generator=generator) * 2 - 1, torch.rand(5, 3, 1, generator=generator)], -1
    ).double()
    lumberjacks = torch.rand(5, 2, 2, generator=generator).double() * 2 - 1
    batched = surveillance_reward(drones, forest, PARAMS)
    rows = torch.cat([surveillance_reward(drones[i : i + 1], forest, PARAMS) for i in range(5)])
    assert torch.allclose(batched, rows)
    batched_a = adversarial_rewards(drones, lumberjacks, forest, PARAMS)[1]
    rows_a = torch.cat(
        [adversarial_rewards(drones[i : i + 1], lumberjacks[i : i + 1], forest, PARAMS)[1] for i in range(5)]
    )
    assert torch.allclose(batched_a, rows_a)
