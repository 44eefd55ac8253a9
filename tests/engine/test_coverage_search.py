"""The surveillance searches (SPEC §3, Algorithm 4) and the forest families, on small budgets and
coarse grids: Algorithm 4's invariants, the reward models' wiring, a one-drone optimum computed
independently, and Table 7.1's order on generated forests."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
import torch

from engine.coverage.field import CoverageForest, Grid, disc_forest_geometry
from engine.coverage.forests import DEFAULT_TREES, FOREST_NAMES, coverage_forest, coverage_forest_family
from engine.coverage.game import SurveillanceGame, sample_drones
from engine.coverage.models import SurveillanceGraphNet, SurveillanceMLP
from engine.coverage.rewards import CoverageParams
from engine.coverage.search import (
    SERVICE_OVERRIDES,
    SURVEILLANCE_ALGORITHMS,
    GeneticSearch,
    SurveillanceConfig,
    crossover,
    mutate,
    service_config,
)
from engine.solvers.base import Budget, run

COARSE = Grid(40)
PARAMS = CoverageParams()


@pytest.fixture(scope="module")
def family() -> dict[str, CoverageForest]:
    return coverage_forest_family(0, COARSE)


def in_bounds(drones: torch.Tensor) -> bool:
    positions, heights = drones[..., :2], drones[..., 2]
    return bool((positions.abs() <= 1).all() and (heights >= 0).all() and (heights <= 1).all())


# forests


def test_the_family_has_five_distinct_shapes_each_with_the_trees_it_was_asked_for(
    family: dict[str, CoverageForest],
) -> None:
    assert tuple(family) == FOREST_NAMES and len(FOREST_NAMES) == 5
    for forest in family.values():
        assert forest.total == pytest.approx(DEFAULT_TREES, rel=1e-9)
        assert forest.geometry.within(shapely.box(-1, -1, 1, 1))
        assert float(forest.mass[forest.classes == 0].sum()) == 0  # no mass outside Q
    hexagon, l_shape, ring, strip, patches = (family[name] for name in FOREST_NAMES)
    assert hexagon.geometry.area == pytest.approx(hexagon.geometry.convex_hull.area)  # convex
    assert l_shape.geometry.area < 0.8 * l_shape.geometry.convex_hull.area  # concave
    assert len(ring.geometry.interiors) == 1  # a hole
    assert patches.geometry.geom_type == "MultiPolygon" and len(patches.geometry.geoms) == 2
    rectangle = strip.geometry.minimum_rotated_rectangle.exterior.coords
    sides = sorted(math.dist(rectangle[i], rectangle[i + 1]) for i in range(2))
    assert sides[0] < 0.35 < 1.5 < sides[1]  # thin and long
    assert l_shape.trees is not None and patches.trees is not None  # tree points
    uniform = hexagon.mass[hexagon.classes == 2]
    assert float(uniform.max() - uniform.min()) < 1e-9 * float(uniform.max())
    raster = ring.mass[ring.classes == 2]
    assert float(raster.max()) > 3 * float(raster.min())  # a real density raster


def test_a_name_and_a_seed_always_give_the_same_forest_and_other_seeds_other_forests() -> None:
    again = coverage_forest("l_clusters", 0, COARSE)
    assert torch.equal(again.mass, coverage_forest_family(0, COARSE)["l_clusters"].mass)
    assert not torch.equal(again.mass, coverage_forest("l_clusters", 1, COARSE).mass)
    with pytest.raises(KeyError):
        coverage_forest("no such forest")


# Algorithm 4's operators


def partner(first: torch.Tensor, second: torch.Tensor, elites: torch.Tensor, k: int) -> int | None:
    """The elite p such that, drone by drone, children (first, second) hold elite k's and elite p's."""
    for p in range(len(elites)):
        if all(
            {tuple(first[i].tolist()), tuple(second[i].tolist())}
            == {tuple(elites[k, i].tolist()), tuple(elites[p, i].tolist())}
            for i in range(elites.shape[1])
        ):
            return p
    return None


def test_crossover_swaps_whole_drones_between_each_elite_and_its_shuffled_partner() -> None:
    generator = torch.Generator().manual_seed(0)
    elites = sample_drones(3, 8, generator)  # [3, 8, 3]
    unswapped = crossover(elites, 0.0, generator)
    assert torch.equal(unswapped[:3], elites)
    swapped, paired = 0, 0
    for _ in range(200):
        children = crossover(elites, 0.5, generator)  # [6, 8, 3]
        assert children.shape == (6, 8, 3)
        partners = [partner(children[k], children[k + 3], elites, k) for k in range(3)]
        assert sorted(partners) == [0, 1, 2]  # type: ignore[type-var]  # the shuffled copy
        for k, p in enumerate(partners):
            if p != k:
                paired += 8
                swapped += int((~(children[k] == elites[k]).all(-1)).sum())
    assert swapped / paired == pytest.approx(0.5, abs=0.03)  # each drone swaps with probability ½


def test_mutation_moves_each_coordinate_by_up_to_a_tenth_and_clamps_into_bounds() -> None:
    generator = torch.Generator().manual_seed(1)
    parents = torch.tensor([[[1.0, -1.0, 0.0], [0.0, 0.5, 1.0]]]).expand(5000, 2, 3)
    children = mutate(parents, 0.1, generator)
    assert in_bounds(children)
    moved = children - parents
    assert float(moved.abs().max()) <= 0.1 + 1e-12
    free = moved[:, 1, :2]  # coordinates away from the bounds: the noise unclamped
    assert float(free.abs().max()) > 0.099 and abs(float(free.mean())) < 0.003
    assert float(free.std()) == pytest.approx(0.2 / math.sqrt(12), rel=0.05)  # U[-0.1, 0.1]
    assert (moved[:, 0, 0] <= 0).all() and (moved[:, 0, 1] >= 0).all() and (moved[:, 0, 2] >= 0).all()


def test_gen_keeps_the_top_third_unchanged_and_mutates_only_the_children(
    family: dict[str, CoverageForest],
) -> None:
    game = SurveillanceGame(family["ring_raster"], 3)
    solver = GeneticSearch(game, SurveillanceConfig(iterations=30, seed=3))
    for _ in range(30):
        before, fitness = solver.population.clone(), solver.fitness.clone()
        top = before[torch.argsort(fitness, descending=True)[:2]]
        solver.step()
        assert torch.equal(solver.population[:2], top)  # elites survive, unmutated
        children = solver.population[2:]
        for child in children:
            # each drone is one elite's drone at the same index, moved by at most 0.1 per coordinate
            nearest = (child[None] - top).abs().amax(-1).amin(0)  # [m]
            assert float(nearest.max()) <= 0.1 + 1e-6
            assert not any(torch.equal(child, elite) for elite in top)  # mutated
        assert in_bounds(solver.population)
        with torch.no_grad():
            assert torch.allclose(solver.fitness, game.coverage(solver.population), rtol=1e-5)
    assert solver.done


@pytest.mark.parametrize("algorithm", ["gen", "agen-diff", "ga-diff", "ga-nn"])
def test_the_best_reward_never_drops_and_is_the_exact_reward_of_the_strategy(
    family: dict[str, CoverageForest], algorithm: str
) -> None:
    game = SurveillanceGame(family["l_clusters"], 2)
    config = SurveillanceConfig(
        iterations=40, gradient_steps=5, reward_model_iterations=100, reward_model_samples=256
    )
    solver = SURVEILLANCE_ALGORITHMS[algorithm](game, config)
    rewards = []
    while not solver.done:
        rewards.append(solver.step()["reward"])
    assert all(b >= a for a, b in itertools.pairwise(rewards))
    assert rewards[-1] > rewards[0] or algorithm == "ga-nn"  # a 100-step model may find nothing better
    defender, attacker = solver.strategy()
    assert defender.samples.shape == (1, 2, 3) and attacker.samples.shape == (1, 0)
    assert in_bounds(defender.samples)
    with torch.no_grad():
        assert float(game.coverage(defender.samples)[0]) == pytest.approx(rewards[-1], rel=1e-12)


# reward models


def test_the_graph_network_is_blind_to_the_order_of_the_drones_and_the_mlp_is_not() -> None:
    torch.manual_seed(0)
    drones = sample_drones(4, 5, torch.Generator().manual_seed(0)).float()
    order = torch.tensor([3, 0, 4, 1, 2])
    graph, flat = SurveillanceGraphNet(), SurveillanceMLP(5)
    assert torch.allclose(graph(drones), graph(drones[:, order]), atol=1e-5)
    assert not torch.allclose(flat(drones), flat(drones[:, order]), atol=1e-5)
    assert graph(drones[:, :1]).shape == (4,)  # one drone: no edges, still a prediction


def test_the_reward_model_fits_inside_the_steps_and_run_can_cancel_it(
    family: dict[str, CoverageForest],
) -> None:
    game = SurveillanceGame(family["hexagon"], 1)
    config = SurveillanceConfig(iterations=5, reward_model_iterations=1000, reward_model_samples=1024, seed=2)
    solver = SURVEILLANCE_ALGORITHMS["ga-nn"](game, config)
    assert solver.total_steps == 4 + 4 + 5  # 4 labelling chunks of 256, 4 fitting chunks of 250
    canceled = run(solver, Budget(solver.total_steps), should_stop=lambda: True, progress_interval_s=0)
    assert canceled.stop_reason == "canceled" and canceled.iterations == 1
    first = solver.step()
    assert first["iteration"] == 0 and first["labelled"] == 512
    result = run(solver, Budget(solver.total_steps))
    assert result.stop_reason == "converged" and result.metrics["iteration"] == 5
    trainer = solver.trainer
    assert trainer is not None
    # fitted: on fresh placements it explains most of the reward's variance (m = 1 is easy)
    fresh = sample_drones(512, 1, torch.Generator().manual_seed(9)).float()
    with torch.no_grad():
        truth, predicted = game.coverage(fresh), trainer.model(fresh) * trainer.scale
    explained = 1 - float((predicted - truth).var() / truth.var())
    assert explained > 0.8


# a known answer


def one_drone_optimum(forest_radius: float) -> tuple[float, float]:
    """A drone centred over a uniform disc forest of radius R earns P_H(h)·min(h tan θ, R)²/R² of its
    trees: a fine 1-D search gives the best height and that share."""
    heights = np.linspace(1e-6, 1.0, 2_000_001)
    k, h_opt = PARAMS.quality_sharpness, PARAMS.optimal_height
    quality = np.exp(k * (h_opt - heights)) * (heights / h_opt) ** (k * h_opt)
    share = quality * np.minimum(heights * PARAMS.tan_view, forest_radius) ** 2 / forest_radius**2
    best = int(np.argmax(share))
    return float(heights[best]), float(share[best])


@pytest.mark.parametrize("forest_radius", [0.3, 0.6])
def test_ga_diff_puts_one_drone_where_the_one_dimensional_optimum_is(forest_radius: float) -> None:
    height, share = one_drone_optimum(forest_radius)
    if forest_radius == 0.3:  # the drone's disc just covers the forest: h = R / tan θ, at the centre
        assert height == pytest.approx(0.3 / PARAMS.tan_view, abs=1e-5)
    else:  # the disc fits inside: h maximises exp(-K h)·h^(K h_opt + 2), so h = (K h_opt + 2)/K = 0.7
        assert height == pytest.approx(0.7, abs=1e-5)
    forest = CoverageForest.uniform(disc_forest_geometry(forest_radius), 10_000.0, Grid(100))
    game = SurveillanceGame(forest, 1)
    solver = SURVEILLANCE_ALGORITHMS["ga-diff"](game, SurveillanceConfig(iterations=200, seed=0))
    result = run(solver, Budget(solver.total_steps))
    drone = solver.strategy()[0].samples[0, 0]
    assert result.metrics["reward"] / 10_000 == pytest.approx(share, rel=0.01)
    # R = 0.3: a kink in h, so h is sharp; R = 0.6: a flat top (±0.04 in h costs 0.5% of the share),
    # where the bins' discretisation decides
    assert float(drone[2]) == pytest.approx(height, abs=0.01 if forest_radius == 0.3 else 0.04)
    # any centre that keeps the disc over the forest (R = 0.3) or inside it (R = 0.6) is optimal
    slack = abs(forest_radius - height * PARAMS.tan_view)
    assert float(drone[:2].norm()) <= slack + 0.01


# Table 7.1's order (means over forests there; per forest here, on small budgets at m = 4)

SMALL = {
    "gen": SurveillanceConfig(iterations=60),
    "agen-diff": SurveillanceConfig(iterations=12, gradient_steps=10),
    "ga-diff": SurveillanceConfig(iterations=150),
    "ga-nn": SurveillanceConfig(iterations=150, reward_model_iterations=300, reward_model_samples=512),
    "ga-gnn": SurveillanceConfig(iterations=150, reward_model_iterations=300, reward_model_samples=512),
}


def solve(forest: CoverageForest, algorithm: str, drones: int = 4) -> float:
    solver = SURVEILLANCE_ALGORITHMS[algorithm](SurveillanceGame(forest, drones), SMALL[algorithm])
    return run(solver, Budget(solver.total_steps)).metrics["reward"]


@pytest.mark.parametrize("name", FOREST_NAMES)
def test_agen_diff_beats_gen_at_four_drones(family: dict[str, CoverageForest], name: str) -> None:
    assert solve(family[name], "agen-diff") >= solve(family[name], "gen")


@pytest.mark.parametrize("name", FOREST_NAMES)
def test_ga_diff_beats_ga_on_both_learned_reward_models_at_four_drones(
    family: dict[str, CoverageForest], name: str
) -> None:
    exact = solve(family[name], "ga-diff")
    assert exact > solve(family[name], "ga-nn")
    assert exact > solve(family[name], "ga-gnn")


def test_the_registry_and_the_service_defaults() -> None:
    assert set(SURVEILLANCE_ALGORITHMS) == {
        "gen", "ga-diff", "agen-diff", "ga-nn", "ga-gnn", "agen-nn", "agen-gnn"
    }  # fmt: skip
    assert set(SERVICE_OVERRIDES) == set(SURVEILLANCE_ALGORITHMS)
    assert SurveillanceConfig() == SurveillanceConfig(
        iterations=1000, population=6, gradient_steps=100, reward_model_iterations=100_000
    )
    assert service_config("agen-diff", seed=4).seed == 4
    # gen keeps SPEC's budget; every service search starts from a screen of random placements
    assert service_config("gen") == SurveillanceConfig(screen=4096)
    assert all(service_config(name).screen == 4096 for name in SURVEILLANCE_ALGORITHMS)
    with pytest.raises(ValueError):
        SurveillanceConfig(population=5)


def test_a_screened_start_beats_the_best_random_placement_on_far_apart_clusters() -> None:
    """Two tight tree clusters in opposite corners of a comb-shaped forest: local moves from
    uniform starts never reach them, so unscreened gen ends below the best of as many random
    placements; the screened start must not (the trivial baseline: best of 2000 uniform placements)."""
    comb = shapely.union_all(
        [shapely.box(-0.9, -0.9, 0.9, -0.5)]
        + [shapely.box(x, -0.5, x + 0.25, 0.9) for x in (-0.9, -0.15, 0.6)]
    )
    rng = np.random.default_rng(123)
    trees = np.concatenate(
        [
            rng.normal([-0.78, 0.7], 0.05, (3000, 2)),
            rng.normal([0.72, 0.7], 0.05, (3000, 2)),
            rng.uniform(-1, 1, (2000, 2)),
        ]
    )
    game = SurveillanceGame(CoverageForest.from_trees(comb, torch.tensor(trees), Grid(100)), 4)
    generator = torch.Generator().manual_seed(1)
    baseline = float(game.coverage(sample_drones(2000, 4, generator)).max())
    search = SURVEILLANCE_ALGORITHMS["gen"](game, SurveillanceConfig(iterations=200, screen=2000))
    assert run(search, Budget(search.total_steps)).metrics["reward"] >= baseline
