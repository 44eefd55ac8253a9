"""The fast kernels of `engine.coverage.kernels` against the full-forest sums they replace: windowed
sums, the closed-form lens gradient, the kept miss factors, and which kernel `rewards` picks.
(The full sums themselves are checked against exact per-tree sums in test_coverage.py.)"""

from __future__ import annotations

import pytest
import torch

from engine.coverage import kernels
from engine.coverage.field import CoverageForest, Grid
from engine.coverage.game import AdversarialCoverageGame
from engine.coverage.kernels import (
    ChopValue,
    LensArea,
    SurveillanceReward,
    WindowedChopValue,
    WindowedSurveillance,
    lens_area,
)
from engine.coverage.rewards import (
    CoverageParams,
    attacker_rewards,
    chop_values,
    sensing_quality,
    surveillance_reward,
)
from engine.game import Player
from tests.engine.coverage_fixtures import SHAPE, random_drones, two_clusters

PARAMS = CoverageParams()


def test_windowed_chop_values_equal_the_full_forest_sums() -> None:
    """Values only: the backward is ChopValue's own (checked against finite differences in
    test_coverage.py)."""
    forest = two_clusters(200)
    lumberjacks = torch.rand(6, 3, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1
    lumberjacks[0, 0] = torch.tensor([1.0, -1.0])  # a corner: the window runs off the grid
    fast, slow = (
        WindowedChopValue.apply(lumberjacks, forest, PARAMS),
        ChopValue.apply(lumberjacks, forest, PARAMS),
    )
    assert torch.allclose(fast, slow, rtol=1e-12, atol=1e-9)
    assert float(slow.max()) > 10  # the points do sit in trees


@pytest.mark.parametrize(("m", "high"), [(1, 0.4), (3, 0.4), (3, 1.0)])
def test_windowed_surveillance_equals_the_framework_in_value_and_gradient(m: int, high: float) -> None:
    forest = two_clusters(200)
    drones = random_drones(5, m, seed=m, high=high)
    ours = drones.clone().requires_grad_(True)
    assert_full_sums(WindowedSurveillance.apply(ours, forest, PARAMS), ours, forest)


def assert_full_sums(rewards: torch.Tensor, drones: torch.Tensor, forest: CoverageForest) -> None:
    """`rewards` of the leaf `drones` equal the full-forest kernel's in value and theorem gradient."""
    theirs = drones.detach().clone().requires_grad_(True)
    slow = SurveillanceReward.apply(theirs, forest, PARAMS)
    assert torch.allclose(rewards, slow, rtol=1e-9)
    rewards.sum().backward()
    slow.sum().backward()
    assert drones.grad is not None and theirs.grad is not None
    assert torch.allclose(drones.grad, theirs.grad, rtol=1e-9, atol=1e-6 * float(theirs.grad.abs().max()))


def test_the_closed_form_lens_gradient_equals_autograd_through_the_lens_area() -> None:
    generator = torch.Generator().manual_seed(0)
    distance = torch.rand(3000, generator=generator, dtype=torch.float64) * 0.8  # apart, partial, nested
    radius = torch.rand(3000, generator=generator, dtype=torch.float64) * 0.5
    chop = torch.full_like(distance, 0.1)
    weights = torch.rand(3000, generator=generator, dtype=torch.float64)
    ours = [t.clone().requires_grad_(True) for t in (distance, radius, chop)]
    theirs = [t.clone().requires_grad_(True) for t in (distance, radius, chop)]
    area = LensArea.apply(*ours)
    assert torch.equal(area, lens_area(*theirs))
    (area * weights).sum().backward()
    (lens_area(*theirs) * weights).sum().backward()
    for mine, reference in zip(ours, theirs, strict=True):
        assert mine.grad is not None and reference.grad is not None
        assert torch.allclose(mine.grad, reference.grad, atol=1e-9)
    moved = ours[0].grad
    assert moved is not None and float(moved.abs().max()) > 0.1  # the partial overlaps do move


def test_attacker_rewards_equal_the_formula_on_the_full_forest_sums() -> None:
    """r_A = Σ_j V_j (2 Π_i (1 - P_C,ij) - 1), with V from the full-forest ChopValue and the lens areas
    from the formula, against what the game computes (windowed values, `LensArea`)."""
    game = AdversarialCoverageGame(two_clusters(100), 3, 2)
    generator = torch.Generator().manual_seed(4)
    drones = game.sample_actions(Player.DEFENDER, 7, generator)
    lumberjacks = drones[:, :2, :2] + 0.05 * torch.randn(7, 2, 2, generator=generator, dtype=torch.float64)
    values = chop_values(lumberjacks, game.forest, game.params)
    assert torch.allclose(values, ChopValue.apply(lumberjacks, game.forest, PARAMS), rtol=1e-12)
    distance = (drones[:, :, None, :2] - lumberjacks[:, None]).norm(dim=-1)  # [7, m, n]
    radius = (drones[..., 2] * PARAMS.tan_view)[..., None].expand_as(distance)
    overlap = lens_area(distance, radius, torch.full_like(distance, PARAMS.chop_radius))
    caught = sensing_quality(drones[..., 2], PARAMS)[..., None] * (
        1 - torch.exp(-PARAMS.capture_rate * overlap / PARAMS.normaliser)
    )
    expected = (values * (2 * (1 - caught).prod(1) - 1)).sum(-1)
    assert float(expected.abs().max()) > 1  # the lumberjacks do sit in trees, near drones
    ours = attacker_rewards(drones, lumberjacks, values, game.params)
    assert torch.allclose(ours, expected, rtol=1e-12, atol=1e-9)
    assert torch.allclose(game.reward(drones, lumberjacks)[1], expected, rtol=1e-12, atol=1e-9)
    # broadcasting: every drone action against every lumberjack action
    table = attacker_rewards(drones[:, None], lumberjacks[None], values[None], game.params)  # [7, 7]
    assert torch.allclose(table[2, 5], game.reward(drones[2:3], lumberjacks[5:6])[1][0])


def test_the_coarsened_forest_keeps_every_tree_inside_its_bin() -> None:
    forest = two_clusters(200)
    coarse = forest.coarsened(50)
    assert coarse.grid.bins == 50
    assert coarse.total == pytest.approx(forest.total)
    points, _ = coarse.active
    row, column, inside = coarse.grid.bin_of(points)
    assert bool(inside.all())
    assert torch.equal(coarse.mass[row, column] > 0, torch.ones(len(points), dtype=torch.bool))
    drones = random_drones(50, 2, seed=3, low=0.15, high=0.4)
    fine, rough = surveillance_reward(drones, forest, PARAMS), surveillance_reward(drones, coarse, PARAMS)
    assert float(((fine - rough).abs() / fine.clamp(min=1)).mean()) < 0.08


class Calls:
    """Counts calls of a module function while passing them through."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> None:
        self.count = 0
        original = getattr(module, name)

        def counted(*args: object, **kwargs: object) -> object:
            self.count += 1
            return original(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)


@pytest.mark.parametrize(("m", "high", "windowed"), [(2, 0.3, True), (8, 0.25, True), (4, 1.0, False)])
def test_the_reward_takes_the_cheaper_kernel_with_the_full_sums_value_and_gradient(
    m: int, high: float, windowed: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Low discs on a 200 × 200 forest are summed in windows, high ones over the whole forest."""
    forest = two_clusters(200)
    drones = random_drones(6, m, seed=10 + m, high=high)
    window_calls = Calls(monkeypatch, kernels, "_windows")
    full_calls = Calls(monkeypatch, kernels, "_miss_at")
    ours = drones.clone().requires_grad_(True)
    fast = surveillance_reward(ours, forest, PARAMS)
    assert (window_calls.count, full_calls.count) == ((1, 0) if windowed else (0, 1))
    assert_full_sums(fast, ours, forest)


@pytest.mark.parametrize("kernel", ["full", "windowed"])
def test_kept_factors_give_the_gradient_recomputed_in_chunks(
    kernel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One chunk: the forward's factors serve the backward (nothing recomputed). Many chunks: none are
    kept (memory stays one chunk's) and the backward rebuilds them chunk by chunk, to the same gradient."""
    forest = two_clusters(100)
    drones = random_drones(5, 3, seed=7, high=0.6)
    function = SurveillanceReward if kernel == "full" else WindowedSurveillance
    builder = "_miss_at" if kernel == "full" else "_windows"
    kept = drones.clone().requires_grad_(True)
    calls = Calls(monkeypatch, kernels, builder)
    function.apply(kept, forest, PARAMS).sum().backward()
    assert calls.count == 1
    monkeypatch.setattr(kernels, "CHUNK_ELEMENTS", 1)  # one row per chunk
    chunked = drones.clone().requires_grad_(True)
    calls = Calls(monkeypatch, kernels, builder)
    function.apply(chunked, forest, PARAMS).sum().backward()
    assert calls.count == 2 * len(drones)
    assert kept.grad is not None and chunked.grad is not None
    assert float(kept.grad.abs().max()) > 0
    assert torch.allclose(kept.grad, chunked.grad, rtol=1e-12, atol=1e-12)


def test_an_empty_batch_has_empty_rewards_on_either_kernel() -> None:
    few_trees = CoverageForest.from_trees(SHAPE, torch.tensor([[0.1, 0.1], [0.2, -0.3]]), Grid(200))
    for forest in (two_clusters(50), few_trees):  # windowed, and full (2 bins with trees < any window)
        drones = torch.zeros(0, 3, 3, dtype=torch.float64, requires_grad=True)
        rewards = surveillance_reward(drones, forest, PARAMS)
        assert rewards.shape == (0,)
        rewards.sum().backward()
        assert chop_values(torch.zeros(0, 2, dtype=torch.float64), forest, PARAMS).shape == (0,)
    lumberjack = torch.tensor([[0.1, 0.12]], dtype=torch.float64)
    assert float(chop_values(lumberjack, few_trees, PARAMS)[0]) == pytest.approx(PARAMS.chop_value)
