"""The forest game: hand-computed games, batch against an independent per-game loop, the chop field."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from engine.forest import game as forest_module
from engine.forest.game import Forest, ForestGame
from engine.forest.presets import GENERATED, PRESETS, generated_forest, preset_density, preset_forest
from engine.game import Game, Player
from media.generated import generated_density, named_density

THREE_TREES = Forest.from_trees([[0.3, 0.0], [0.32, 0.0], [0.5, 0.0]])


def polar(*pairs: tuple[float, float]) -> torch.Tensor:
    return torch.tensor([pairs], dtype=torch.float64)  # [1, k, 2]


def cartesian_guard(x: float, y: float) -> tuple[float, float]:
    return math.hypot(x, y), math.atan2(y, x) % (2 * math.pi)


def score(game: ForestGame, guard: tuple[float, float], stop: tuple[float, float]) -> float:
    return float(game.lumberjack_scores(polar(guard), polar(stop))[0, 0])


def test_ambush_on_the_path_but_far_from_the_stop() -> None:
    game = ForestGame(THREE_TREES, ambush_penalty=4.0)
    # the lumberjack walks in along angle 0 from r = 1 to 0.31; the guard at x = 0.8 is on the path
    assert score(game, (0.8, 0.0), (0.31, 0.0)) == -4.0
    # a guard past the stop, towards the centre, 0.21 away from the closest path point: no ambush
    assert score(game, (0.1, 0.0), (0.31, 0.0)) == pytest.approx(2.0)  # trees at 0.30 and 0.32


def test_guard_exactly_at_the_guard_radius_ambushes() -> None:
    game = ForestGame(THREE_TREES, guard_radius=0.1)
    assert score(game, cartesian_guard(0.6, 0.1), (0.31, 0.0)) == -4.0  # perpendicular distance 0.1
    assert score(game, cartesian_guard(0.6, 0.1 + 1e-6), (0.31, 0.0)) == pytest.approx(2.0)
    # beyond the stop the distance is to the stop itself: sqrt(0.06² + 0.08²) = 0.1
    assert score(game, cartesian_guard(0.25, -0.08), (0.31, 0.0)) == -4.0


def test_lumberjack_at_the_centre_walks_the_whole_radius() -> None:
    game = ForestGame(Forest.from_trees([[0.0, 0.0]]), ambush_penalty=10.0)
    assert score(game, (0.05, math.pi / 2), (0.0, 0.0)) == -10.0  # 0.05 from the path through the centre
    assert score(game, (0.5, math.pi), (0.0, 1.0)) == pytest.approx(1.0)  # guard on the far side: safe


def test_zero_trees_scores_zero_or_the_penalty() -> None:
    game = ForestGame(Forest.from_trees(np.zeros((0, 2))), guards=2, lumberjacks=3)
    u_defender = torch.tensor([[[0.5, 0.0], [0.9, math.pi]]], dtype=torch.float64)
    u_attacker = torch.tensor([[[0.5, 0.0], [0.2, math.pi / 2], [0.95, math.pi]]], dtype=torch.float64)
    assert game.lumberjack_scores(u_defender, u_attacker).tolist() == [[-4.0, 0.0, -4.0]]
    r_defender, r_attacker = game.reward(u_defender, u_attacker)
    assert float(r_attacker) == -8.0 and float(r_defender) == 8.0


def test_rejects_trees_outside_the_disk_and_empty_sides() -> None:
    with pytest.raises(ValueError, match="unit disk"):
        Forest.from_trees([[0.9, 0.9]])
    with pytest.raises(ValueError, match="at least one"):
        ForestGame(THREE_TREES, guards=0)


def test_chop_field_is_exact_at_grid_nodes_and_close_between() -> None:
    forest = preset_forest("F3")
    game = ForestGame(forest)
    generator = torch.Generator().manual_seed(0)
    axis = torch.linspace(-1.0, 1.0, 401, dtype=torch.float64)  # the field's own node coordinates
    nodes = axis[torch.randint(0, 401, (500, 2), generator=generator)]
    nodes = nodes[nodes.norm(dim=-1) <= 1]
    torch.testing.assert_close(game.chop(nodes), forest.chop_mass_exact(nodes, 0.04), rtol=0, atol=1e-9)
    between = game.sample_actions(Player.ATTACKER, 2000, generator)[:, 0, :]
    xy = torch.stack((between[:, 0] * torch.cos(between[:, 1]), between[:, 0] * torch.sin(between[:, 1])), -1)
    error = (game.chop(xy) - forest.chop_mass_exact(xy, 0.04)).abs()
    assert float(error.mean()) < 0.01 * float(game.chop.table.max())
    # the rim's extreme points, in float32 too (a network's stops): they are nodes, so exact
    rim = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]], dtype=torch.float64)
    for dtype in (torch.float64, torch.float32):
        torch.testing.assert_close(
            game.chop(rim.to(dtype)).double(), forest.chop_mass_exact(rim, 0.04), rtol=1e-6, atol=1e-4
        )


def test_presets_hold_ten_thousand_trees_and_are_deterministic() -> None:
    for name in PRESETS:
        assert preset_forest(name).total == pytest.approx(10_000)
        np.testing.assert_array_equal(preset_density(name), preset_density(name))
    uniform = ForestGame(preset_forest("F2"))
    assert float(uniform.chop(torch.zeros(1, 2))) == pytest.approx(16.0, rel=0.05)  # SPEC: ~16 per lumberjack
    with pytest.raises(ValueError, match="unknown preset"):
        preset_forest("F9")


def loop_reward(game: ForestGame, u_defender: np.ndarray, u_attacker: np.ndarray) -> float:
    """An independent per-game loop in plain Python floats (no torch): r_A of one game."""
    table, size = game.chop.table.numpy(), game.chop.size
    total = 0.0
    for rho, phi in u_attacker:
        ux, uy = math.cos(phi), math.sin(phi)
        caught = False
        for distance, theta in u_defender:
            gx, gy = distance * math.cos(theta), distance * math.sin(theta)
            t = min(max(gx * ux + gy * uy, rho), 1.0)  # the closest point of the path, radius t
            if (gx - t * ux) ** 2 + (gy - t * uy) ** 2 <= game.guard_radius**2 + 1e-12:
                caught = True
        if caught:
            total -= game.ambush_penalty
            continue
        fx_, fy_ = (rho * ux + 1) * (size - 1) / 2, (rho * uy + 1) * (size - 1) / 2
        fx_, fy_ = min(max(fx_, 0), size - 1 - 1e-6), min(max(fy_, 0), size - 1 - 1e-6)
        x0, y0 = int(fx_), int(fy_)
        ax, ay = fx_ - x0, fy_ - y0
        top = table[y0, x0] * (1 - ax) + table[y0, x0 + 1] * ax
        bottom = table[y0 + 1, x0] * (1 - ax) + table[y0 + 1, x0 + 1] * ax
        total += top * (1 - ay) + bottom * ay
    return total


@pytest.mark.parametrize("name", list(PRESETS))
def test_batched_rewards_match_a_per_game_loop_on_10000_games(name: str) -> None:
    game = ForestGame(preset_forest(name), guards=3, lumberjacks=4)
    generator = torch.Generator().manual_seed(7)
    u_defender = game.sample_actions(Player.DEFENDER, 10_000, generator)
    u_attacker = game.sample_actions(Player.ATTACKER, 10_000, generator)
    # put a third of the guards right next to a path, where ambush decisions are close calls
    near = u_attacker[:3000, :1, :].clone()
    near[..., 0] = (near[..., 0] + 0.3).clamp(max=1.0)
    u_defender[:3000, :1, :] = near
    r_defender, r_attacker = game.reward(u_defender, u_attacker)
    expected = [
        loop_reward(game, d, a) for d, a in zip(u_defender.tolist(), u_attacker.tolist(), strict=True)
    ]
    np.testing.assert_allclose(r_attacker.numpy(), expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(r_defender.numpy(), -np.asarray(expected), rtol=0, atol=1e-6)


def test_forest_game_follows_the_game_interface() -> None:
    game = ForestGame(preset_forest("F2"), guards=2, lumberjacks=2)
    assert isinstance(game, Game) and game.info.action_shapes == ((2, 2), (2, 2))
    actions = game.sample_actions(Player.DEFENDER, 100, torch.Generator().manual_seed(0))
    assert actions.shape == (100, 2, 2)
    assert float(actions[..., 0].max()) <= 1 and float(actions[..., 1].max()) < 2 * math.pi


def brute_force_mass(points: np.ndarray, weights: np.ndarray, stops: np.ndarray, radius: float) -> np.ndarray:
    distance = np.hypot(stops[:, None, 0] - points[None, :, 0], stops[:, None, 1] - points[None, :, 1])
    return (weights[None, :] * (distance <= radius)).sum(-1)


def test_chop_counts_match_a_brute_force_count_even_for_trees_on_nodes() -> None:
    rng = np.random.default_rng(3)
    trees = np.concatenate([rng.uniform(-0.6, 0.6, (300, 2)), [[0.5, 0.5], [0.0, 0.0], [0.3, -0.2]]])
    forest = Forest.from_trees(trees)
    # 0.0402, not 0.04: node-to-node distances hit 0.04 exactly, where rounding, not counting, decides
    game = ForestGame(forest, chop_radius=0.0402)
    axis = np.linspace(-1.0, 1.0, 401)  # trees at (0.5, 0.5), (0, 0), (0.3, -0.2) sit exactly on nodes
    nodes = np.stack(np.meshgrid(axis[150:250], axis[150:250]), -1).reshape(-1, 2)
    expected = brute_force_mass(trees, np.ones(len(trees)), nodes, 0.0402)
    np.testing.assert_allclose(game.chop(torch.from_numpy(nodes)).numpy(), expected, atol=1e-9)
    single = Forest.from_trees([[0.5, 0.5]])
    assert float(single.chop_mass_exact(torch.tensor([[0.5, 0.5]], dtype=torch.float64), 0.04)) == 1.0


@pytest.mark.slow
def test_chop_counts_are_chunked_without_changing_them() -> None:
    forest = preset_forest("F1")
    stops = torch.rand(3000, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 0.5
    whole = forest.chop_mass_exact(stops, 0.1)
    torch.testing.assert_close(forest.chop_mass_exact(stops, 0.1, max_pairs=10_000), whole)
    expected = brute_force_mass(forest.points.numpy(), forest.weights.numpy(), stops.numpy(), 0.1)
    np.testing.assert_allclose(whole.numpy(), expected, rtol=1e-9)


def test_chop_fields_are_built_once_per_forest_and_radius() -> None:
    forest = Forest.from_trees([[0.1, 0.2], [-0.4, 0.3]])
    first = ForestGame(forest)
    again = ForestGame(Forest.from_trees([[0.1, 0.2], [-0.4, 0.3]]))  # equal content, another object
    assert again.chop is first.chop
    assert ForestGame(forest, chop_radius=0.05).chop is not first.chop
    moved = ForestGame(Forest.from_trees([[0.1, 0.2], [-0.4, 0.31]]))
    assert moved.chop is not first.chop  # content, not identity, is the key: no stale field
    assert float(moved.chop(torch.tensor([[-0.4, 0.31]], dtype=torch.float64))) == pytest.approx(1.0)
    for radius in np.linspace(0.011, 0.2, forest_module.CHOP_CACHE_ENTRIES + 4):  # the cache stays bounded
        ForestGame(forest, chop_radius=float(radius))
    assert len(forest_module._chop_cache) <= forest_module.CHOP_CACHE_ENTRIES


@pytest.mark.parametrize("name", list(GENERATED))
def test_generated_forests_are_fixed_and_unlike_each_other(name: str) -> None:
    density = named_density(name)
    assert np.array_equal(density, named_density(name))  # a name always means one forest
    assert density.shape == (200, 200) and density.min() >= 0
    forest = generated_forest(name)
    assert forest.total == pytest.approx(10_000)
    kind, seed = GENERATED[name]
    other = generated_density(kind, seed + 100)
    assert not np.allclose(density, other)
    # every kind concentrates its trees: the densest tenth of the disc holds most of them
    weights = np.sort(forest.weights.numpy())[::-1]
    assert weights[: len(weights) // 10].sum() > 0.5 * weights.sum()
