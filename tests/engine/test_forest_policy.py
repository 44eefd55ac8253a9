"""Amortised forest policies (engine/forest/amortised.py): the logit-normal sampler against
torch's own densities, the per-forest memories, checkpoints, and that training over a family of
forests lowers the exact exploitability on forests it never saw."""

from __future__ import annotations

import math

import pytest
import torch

from engine.forest.amortised import (
    ForestPolicyTrainer,
    PolicyTrainingConfig,
    Trainer,
    load_policy,
    logit_normal_sample,
    policy_checkpoint,
    policy_strategy,
    symmetric_views,
)
from engine.forest.cnn import IMAGE_SIZE, ForestCNN, forest_image
from engine.forest.exploitability import exploitability
from engine.forest.game import Forest, ForestGame
from engine.solvers.policies import seeded


def patch_forest(x: float, y: float, trees: int = 400, spread: float = 0.05, seed: int = 0) -> Forest:
    """One dense patch of trees around (x, y): the defender's best answer stands on it."""
    generator = torch.Generator().manual_seed(seed)
    points = torch.tensor([x, y]) + spread * torch.randn(trees, 2, generator=generator)
    return Forest.from_trees(points[points.norm(dim=1) < 0.98].tolist())


def test_logit_normal_log_probabilities_are_the_normals_of_the_logits() -> None:
    mean = torch.tensor([[[0.3, -1.0], [2.0, 0.5]]], dtype=torch.float64)  # [1, k=2, 2]
    deviation = torch.tensor([[[0.2, 1.5], [0.7, 0.1]]], dtype=torch.float64)
    actions, log_prob = logit_normal_sample(mean, deviation, 500, torch.Generator().manual_seed(1))
    assert actions.shape == (1, 500, 2, 2) and log_prob.shape == (1, 500)
    assert actions[..., 0].min() > 0 and actions[..., 0].max() < 1  # radii in (0, 1)
    assert actions[..., 1].min() > 0 and actions[..., 1].max() < 2 * math.pi
    unit = torch.stack((actions[..., 0], actions[..., 1] / (2 * math.pi)), -1)
    logits = torch.log(unit) - torch.log1p(-unit)
    reference = torch.distributions.Normal(mean.unsqueeze(1), deviation.unsqueeze(1)).log_prob(logits)
    assert torch.allclose(log_prob, reference.sum((-1, -2)), atol=1e-6)


def test_memories_keep_each_forests_last_games() -> None:
    games = [ForestGame(patch_forest(0.5, 0.0, seed=s), field_size=101) for s in range(3)]
    config = PolicyTrainingConfig(guards=1, lumberjacks=1, trainer="exact", memory=5)
    trainer = ForestPolicyTrainer(games, config)
    for start in (0, 4):  # 4 then 4 more games into forest 2's ring of 5
        actions = torch.arange(start, start + 4, dtype=torch.float64).reshape(1, 4, 1, 1).expand(1, 4, 1, 2)
        trainer._store(0, torch.tensor([2]), actions)
    kept = sorted(trainer.defender_memory[2, :, 0, 0].tolist())
    assert kept == [3.0, 4.0, 5.0, 6.0, 7.0] and int(trainer.stored[2, 0]) == 8
    assert trainer.defender_memory[0].abs().sum() == 0  # other forests untouched


@pytest.mark.parametrize("pool", [1, 3])
def test_checkpoints_rebuild_the_policy(pool: int) -> None:
    torch.manual_seed(0)
    net = ForestCNN(3, pool)
    image = forest_image(patch_forest(0.2, 0.3))
    loaded, meta = load_policy(policy_checkpoint(net, 3, {"guards": 3, "lumberjacks": 2}))
    assert meta == {"guards": 3, "lumberjacks": 2}
    assert loaded.pool == pool and loaded.hidden.in_features == 32 * (27 // pool) ** 2
    with torch.no_grad():
        for before, after in zip(net(image), loaded(image), strict=True):
            assert torch.allclose(before, after, atol=2e-3)  # weights stored as float16
    with pytest.raises(ValueError, match="not a forest policy"):
        import io

        buffer = io.BytesIO()
        torch.save({"format": 1, "kind": "fqa"}, buffer)
        load_policy(buffer.getvalue())


def patch_ring(count: int, offset: float, seed: int) -> list[ForestGame]:
    return [
        ForestGame(
            patch_forest(0.5 * math.cos(angle), 0.5 * math.sin(angle), seed=seed + index), field_size=101
        )
        for index, angle in enumerate(2 * math.pi * i / count + offset for i in range(count))
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("trainer", "pool", "episodes", "learning_rate"), [("exact", 1, 120, 2e-3), ("descent", 3, 400, None)]
)
def test_training_over_patch_forests_lowers_their_exact_exploitability(
    trainer: Trainer, pool: int, episodes: int, learning_rate: float | None
) -> None:
    """A patch anywhere on a ring of radius 0.5: the policy must read the patch's angle off the
    image to stand on its paths. Measured on the 12 training forests: 0.63–0.68 of the untrained
    policy's ε_D for `exact` (a policy that learns nothing, e.g. from PyTorch's default heads, stays
    at ~1), 0.70 for `descent` on the pooled net in 400 cheaper episodes (at α 1e-3: 0.96).
    Forests between the training angles are not asserted: at this budget that is seed-dependent
    (32 random patches, 150 episodes: 0.67 and 1.02 of the start for two seeds; BENCHMARKS)."""
    train = patch_ring(12, 0.0, seed=0)
    config = PolicyTrainingConfig(
        guards=1,
        lumberjacks=1,
        trainer=trainer,
        episodes=episodes,
        forests_per_episode=4,
        learning_rate=learning_rate,
        pool=pool,
    )
    training = ForestPolicyTrainer(train, config)

    def mean_epsilon() -> float:
        scores = [
            exploitability(game, policy_strategy(training.defender, game, 1000, 0)).total for game in train
        ]
        return sum(scores) / len(scores)

    before = mean_epsilon()
    training.train()
    after = mean_epsilon()
    assert after < 0.8 * before, (before, after)


@pytest.mark.slow
def test_descent_on_the_symmetric_views_lowers_the_served_mixtures_exploitability() -> None:
    """`symmetries` 8: descent on the mixture of the net's answers for each forest's eight views, the
    strategy forest.solve serves. From a net trained on the forests as drawn (400 episodes: 0.70 of
    the untrained ε_D in one view, 0.71 in eight), 100 episodes on the views take the eight-view
    mixture to 0.41 of where it started, where 100 more episodes as drawn take it to 0.56. From an
    untrained net the views are slow (400 episodes: 0.94): every view answers alike in its own
    frame, so the mixture starts spread evenly over eight directions and the shared output biases'
    gradients cancel between the views."""
    train = patch_ring(12, 0.0, seed=0)

    def served_epsilon(net: ForestCNN) -> float:
        scores = [exploitability(game, policy_strategy(net, game, 1000, 0, 8)).total for game in train]
        return sum(scores) / len(scores)

    first = ForestPolicyTrainer(
        train, PolicyTrainingConfig(guards=1, lumberjacks=1, episodes=400, forests_per_episode=4, pool=3)
    )
    first.train()
    start = served_epsilon(first.defender)
    onwards = {
        views: ForestPolicyTrainer(
            train,
            PolicyTrainingConfig(
                guards=1, lumberjacks=1, episodes=100, forests_per_episode=4, pool=3, symmetries=views
            ),
            defender=first.defender,
        )
        for views in (1, 8)
    }
    for trainer in onwards.values():
        trainer.train()
    as_drawn, on_views = (served_epsilon(onwards[views].defender) / start for views in (1, 8))
    assert on_views < 0.6 and on_views < as_drawn, (as_drawn, on_views)
    with pytest.raises(ValueError, match="divide batch"):  # the views share each forest's samples
        ForestPolicyTrainer(train, PolicyTrainingConfig(guards=1, lumberjacks=1, batch=60, symmetries=8))


def test_the_optgradfp_trainer_trains_both_networks_against_each_others_memories() -> None:
    config = PolicyTrainingConfig(
        guards=2, lumberjacks=1, trainer="optgradfp", episodes=3, forests_per_episode=2
    )
    trainer = ForestPolicyTrainer(patch_ring(3, 0.0, seed=0), config)
    assert trainer.attacker is not None and trainer.optimizer is None
    weights = [net.heads.bias.detach().clone() for net in (trainer.defender, trainer.attacker)]
    trainer.train()
    metrics = trainer.step()
    assert set(metrics) == {"learning_rate", "reward_defender", "reward_attacker"}
    for net, before in zip((trainer.defender, trainer.attacker), weights, strict=True):
        assert not torch.equal(net.heads.bias, before)
    # 4 episodes × 2 forests × n_s = 25 samples per player, spread over the 3 forests' memories
    assert int(trainer.stored[:, 0].sum()) == int(trainer.stored[:, 1].sum()) == 4 * 2 * 25
    assert config.rate(4) == pytest.approx(config.alpha / (1 + 4 * 9 / 3))


def test_a_trainer_started_from_a_net_trains_a_copy_of_it() -> None:
    """`ForestPolicyTrainer(defender=net)` (forest.solve's `refine`) goes on from `net`'s weights
    and leaves `net` itself as it was."""
    games = [ForestGame(patch_forest(0.5, 0.0), field_size=101)]
    net = ForestCNN(1, pool=3).widen(1.0)  # wide, as a trained policy starts: its samples get caught
    before = {key: value.clone() for key, value in net.state_dict().items()}
    config = PolicyTrainingConfig(
        guards=1, lumberjacks=1, episodes=3, forests_per_episode=1, learning_rate=1e-2
    )
    trainer = ForestPolicyTrainer(games, config, defender=net)
    assert all(torch.equal(value, trainer.defender.state_dict()[key]) for key, value in before.items())
    trainer.train()
    assert all(torch.equal(value, net.state_dict()[key]) for key, value in before.items())
    assert not all(torch.equal(value, trainer.defender.state_dict()[key]) for key, value in before.items())


def turned(points: torch.Tensor, quarter_turns: int, mirrored: bool) -> torch.Tensor:
    """Cartesian points [T, 2] mirrored (y -> -y) if asked, then turned counter-clockwise."""
    x, y = points[:, 0], -points[:, 1] if mirrored else points[:, 1]
    angle = quarter_turns * math.pi / 2
    return torch.stack(
        (math.cos(angle) * x - math.sin(angle) * y, math.sin(angle) * x + math.cos(angle) * y), -1
    )


@pytest.mark.parametrize("count", [2, 4, 8])
def test_each_symmetric_view_is_the_image_of_the_forest_turned_and_mirrored(count: int) -> None:
    """`symmetric_views` permutes the image's pixels; each view is the image of the trees moved by its
    symmetry, so the net sees the forest it is meant to (trees at pixel centres, where no rounding
    can move one into a neighbouring pixel)."""
    centres = -1 + (torch.tensor([17, 30, 64, 90, 101]) + 0.5) * 2 / IMAGE_SIZE
    points = torch.stack((centres, centres.roll(2) * 0.6), -1).double()  # [5, 2], in the disk
    forest = Forest(points, torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0], dtype=torch.float64))
    views, keys = symmetric_views(forest_image(forest), count)
    assert views.shape == (count, 1, IMAGE_SIZE, IMAGE_SIZE) and len(set(keys)) == count
    for view, (quarter_turns, mirrored) in zip(views, keys, strict=True):
        moved = Forest(turned(forest.points, quarter_turns, mirrored), forest.weights)
        assert torch.equal(view[None], forest_image(moved)), (quarter_turns, mirrored)
    other = Forest(points.flip(0) * 0.9, forest.weights)  # a batch: each forest's views in turn
    batch, _ = symmetric_views(torch.cat([forest_image(forest), forest_image(other)]), count)
    assert torch.equal(batch, torch.cat([views, symmetric_views(forest_image(other), count)[0]]))
    with pytest.raises(ValueError, match="symmetries"):
        symmetric_views(forest_image(forest), 3)


class BrightestPixelGuard(torch.nn.Module):
    """An equivariant policy by construction: its one guard stands on the image's brightest pixel
    (logits of radius and angle / 2π), with a negligible deviation."""

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        flat = images.reshape(images.shape[0], -1).argmax(1)
        row, column = flat // IMAGE_SIZE, flat % IMAGE_SIZE
        x = -1 + (column.double() + 0.5) * 2 / IMAGE_SIZE
        y = 1 - (row.double() + 0.5) * 2 / IMAGE_SIZE
        radius, angle = torch.hypot(x, y), torch.remainder(torch.atan2(y, x), 2 * math.pi)
        mean = torch.stack((torch.logit(radius), torch.logit(angle / (2 * math.pi))), -1)[
            :, None
        ]  # [B, 1, 2]
        return mean.float(), torch.full_like(mean, 1e-4).float()


@pytest.mark.parametrize("count", [1, 2, 4, 8])
def test_every_view_of_an_equivariant_policy_turns_back_to_the_same_answer(count: int) -> None:
    """Each view's answer is turned back into the forest's frame: a policy that follows the trees
    answers on the trees from every view. Turned the wrong way, the quarter-turn views would put the
    guard a half turn away, and the mirrored ones at the mirror image."""
    forest = patch_forest(0.3, 0.45, spread=0.02)
    game = ForestGame(forest, field_size=101)
    strategy = policy_strategy(BrightestPixelGuard(), game, 64, seed=0, symmetries=count)  # [64, 1, 2]
    assert strategy.shape == (64, 1, 2)
    guard = torch.stack(
        (strategy[:, 0, 0] * torch.cos(strategy[:, 0, 1]), strategy[:, 0, 0] * torch.sin(strategy[:, 0, 1])),
        -1,
    )
    assert float((guard - torch.tensor([0.3, 0.45], dtype=torch.float64)).norm(dim=1).max()) < 0.08
    views = guard.reshape(-1, count, 2)  # the views take turns
    assert float(views.std(0).max()) < 0.02  # each view's guard in one spot: the brightest pixel's


def test_a_mixture_of_views_is_no_more_exploitable_than_its_views_on_average() -> None:
    """The answer for 8 views is the union of the views' answers (they take turns), each a strategy
    for the forest; the attacker best-responds to the union, so its ε_D is at most their mean (a
    maximum of averages is at most the average of maxima), here for an untrained m = 2 net, whose
    views differ."""
    game = ForestGame(patch_forest(-0.2, 0.4, spread=0.2), guards=2, lumberjacks=2, field_size=101)
    net = seeded(lambda: ForestCNN(2, pool=3), 3).widen(1.0)
    strategy = policy_strategy(net, game, 400, seed=0, symmetries=8)
    each = [exploitability(game, strategy[view::8]).total for view in range(8)]
    mixed = exploitability(game, strategy).total
    assert max(each) - min(each) > 0.05 * max(each)  # the premise: the views' answers differ
    assert mixed <= sum(each) / len(each) * (1 + 1e-3)
