"""Amortised defender policies: one CNN from a forest's image to a logit-normal strategy, trained over
many forests, that answers for a forest it has never seen without solving (dissertation §5.6.5.5,
"multiple forest states"; SPEC §2.1).

Each episode draws `forests_per_episode` training forests. Per forest the trainer keeps a replay
memory of the opponent's past actions (fictitious play within each forest), and the defender's CNN
takes one clipped policy-gradient step on all the episode's forests at once: ∇J = mean over forests
and n_b stored games of (r − r̄_forest)·∇log π(a | forest), with learning rate α/(1 + ep·β) as in
Algorithm 1. The per-forest mean reward r̄ is subtracted as a baseline: rewards run from −r_pen to
thousands of trees across forests, and without it one forest's scale would set every step's sign.

Three trainers (`PolicyTrainingConfig.trainer`):
- `"optgradfp"`, the thesis's: the attacker is a CNN too, trained by the same steps against the
  defender's stored actions (OptGradFP over forest states), each a plain step clipped to ±0.5.
- `"exact"`: the attacker's memory holds exact best responses (`engine.forest.exploitability`'s stop, all
  n lumberjacks at it, as DeepFP's oracle) to `response_samples` samples of the defender's current
  policy on that forest: fictitious play against the exact response, no attacker network to learn.
  Its per-episode response is also the defender's exact ε_D on those forests, a free training curve.
  Its steps are Adam's on the advantage scaled to unit deviation (rewards differ by 100× between
  forests), at the decayed rate.
- `"descent"` (the default): exploitability descent (Lockhart et al. 2019, "Computing approximate
  equilibria in sequential adversarial games by exploitability descent"), for this game's
  separable best response. ε_D = n · max_p E[score(p)] (`engine.forest.exploitability`), so each step
  scores a jittered polar grid of stops p against `batch` reparameterised samples of the policy,
  with the soft capture of `ForestGame.surrogate_reward` in place of the step at R_g, and descends
  a soft maximum (logsumexp at `temperature`, in units of the forest's densest stop) of those
  scores: pathwise gradients of the policy's own exploitability, with no memory and no
  best-response search (BENCHMARKS "Amortised policies" compares the trainers). Its samples are
  drawn here, differentiably in float32, not by `logit_normal_sample`, which detaches them for the
  score-function trainers.

Both start the CNNs' deviation heads wide (`ForestCNN.widen`): with the default initialisation a
policy sits in a narrow spot of the disk, far from every catch, and learns nothing (patch forests,
m = 1: ε_D 111 → 107 in 150 episodes; started wide, 111 → 35; BENCHMARKS).
"""

from __future__ import annotations

import copy
import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn

from engine.forest.cnn import ForestCNN, forest_image, logit_normal_sample
from engine.forest.exploitability import exploitability
from engine.forest.game import TWO_PI, ForestGame, path_distance_sq
from engine.solvers.optgradfp import clipped_ascent
from engine.solvers.policies import seeded

Trainer = Literal["descent", "exact", "optgradfp"]
CHECKPOINT_FORMAT = 1
DEFAULT_LEARNING_RATES: dict[str, float] = {"descent": 2e-4, "exact": 5e-4, "optgradfp": 5e-4}
"""α when none is given: `descent`'s Adam steps move a CNN's outputs far at 1e-3 and strand it in
saturated sigmoids (patch forests, m = 1: 0.96 of the start at 1e-3, 0.56 at 2e-4; BENCHMARKS)"""
DESCENT_STOPS = (24, 96)
"""`descent`: the radial × angular grid of attacker stops scored each step, shifted by a random
fraction of a cell every step so no fixed gap between its stops can hide an escape"""


SYMMETRIES = (1, 2, 4, 8)
"""how many of the square's symmetries a policy's answer mixes (`symmetric_views`): 1 the net's own
output; 2 with the half turn; 4 the quarter turns; 8 those and their mirror images"""


@dataclass(frozen=True)
class PolicyTrainingConfig:
    guards: int
    lumberjacks: int
    trainer: Trainer = "descent"
    episodes: int = 2000
    forests_per_episode: int = 8
    samples: int = 25
    """n_s: actions each learning player samples per forest per episode into the memory"""
    batch: int = 64
    """n_b: stored games per forest in each gradient step"""
    memory: int = 200
    """E per forest: the opponent actions kept for each training forest"""
    learning_rate: float | None = None
    """α; None: the trainer's `DEFAULT_LEARNING_RATES` entry"""
    decay: float | None = None
    """β of α/(1 + ep·β); None: 9 / episodes for `optgradfp`, as the thesis, and 0 for `exact` and
    `descent` (Adam adapts its own steps; decayed, short `exact` runs learnt nothing)"""
    clip: float = 0.5
    response_samples: int = 100
    """`exact`: samples of the defender's policy its best response answers"""
    initial_deviation: float = 1.0
    """the deviation heads' starting raw value (`ForestCNN.widen`): deviations ≈ 1.1 in logit space"""
    temperature: float = 0.02
    """`descent`: the soft maximum's temperature over stops, in units of the densest stop's chop"""
    softness: float = 0.15
    """`descent`: the soft capture's width, in units of R_g (`ForestGame.surrogate_reward`'s)"""
    pool: int = 3
    """`ForestCNN`'s pooling before its dense layer (1: the thesis's net)"""
    symmetries: int = 1
    """`descent`: train the equal mixture of the net's answers for this many symmetric views of each
    forest (`symmetric_views`), the strategy `policy_strategy` serves with as many; `batch` is split
    between them"""
    seed: int = 0

    def rate(self, episode: int) -> float:
        default = 9.0 / self.episodes if self.trainer == "optgradfp" else 0.0
        decay = default if self.decay is None else self.decay
        return self.alpha / (1.0 + episode * decay)

    @property
    def alpha(self) -> float:
        return DEFAULT_LEARNING_RATES[self.trainer] if self.learning_rate is None else self.learning_rate


class ForestPolicyTrainer:
    """Trains a defender `ForestCNN` over `games` (one per training forest, same m, n and constants);
    a `Stepper` for the one `run()` loop."""

    def __init__(
        self,
        games: list[ForestGame],
        config: PolicyTrainingConfig,
        should_stop: Callable[[], bool] | None = None,
        defender: ForestCNN | None = None,
    ) -> None:
        """`defender`: a trained net to go on from (a copy is trained; `refine_policy`) instead of
        a fresh one drawn from `config.seed`."""
        if not games:
            raise ValueError("at least one training forest is needed")
        if min(config.episodes, config.forests_per_episode, config.samples, config.batch, config.memory) < 1:
            raise ValueError("episodes, forests_per_episode, samples, batch and memory must be at least 1")
        if config.symmetries not in SYMMETRIES or config.batch % config.symmetries:
            raise ValueError(f"symmetries must be one of {SYMMETRIES} and divide batch")
        if config.symmetries > 1 and config.trainer != "descent":
            raise ValueError("symmetries > 1 is for the descent trainer only")
        self.games, self.config, self.should_stop = games, config, should_stop
        self.generator = torch.Generator().manual_seed(config.seed)
        self.images = torch.cat([forest_image(game.forest) for game in games])  # [F, 1, 120, 120]
        if defender is not None:
            self.defender = copy.deepcopy(defender).train()
        else:
            self.defender = seeded(lambda: ForestCNN(config.guards, config.pool), config.seed).widen(
                config.initial_deviation
            )
        self.attacker = (
            seeded(lambda: ForestCNN(config.lumberjacks, config.pool), config.seed + 1).widen(
                config.initial_deviation
            )
            if config.trainer == "optgradfp"
            else None
        )
        self.optimizer = (
            torch.optim.Adam(self.defender.parameters(), lr=config.alpha)
            if config.trainer != "optgradfp"
            else None
        )
        forests = len(games)
        # per forest, ring memories of each player's past actions (the opponent's, for the other);
        # descent keeps none
        capacity = 0 if config.trainer == "descent" else config.memory
        self.defender_memory = torch.zeros(forests, capacity, config.guards, 2, dtype=torch.float64)
        self.attacker_memory = torch.zeros(forests, capacity, config.lumberjacks, 2, dtype=torch.float64)
        self.stored = torch.zeros(forests, 2, dtype=torch.long)  # per forest and player, games stored
        self.episode = 0

    @property
    def done(self) -> bool:
        return False

    def train(self) -> None:
        """All `config.episodes` episodes, without the run loop."""
        while self.episode < self.config.episodes:
            self.step()

    def _store(self, player: int, forests: Tensor, actions: Tensor) -> None:
        """Append `actions` [K, count, k, 2] to the memories of `forests` [K] (rings of E)."""
        memory = self.defender_memory if player == 0 else self.attacker_memory
        capacity, count = self.config.memory, actions.shape[1]
        for row, forest in enumerate(forests.tolist()):
            where = (self.stored[forest, player] + torch.arange(count)) % capacity
            memory[forest, where[-capacity:]] = actions[row, -capacity:]
            self.stored[forest, player] += count

    def _opponent_games(self, player: int, forests: Tensor) -> Tensor:
        """n_b stored opponent actions per forest: [K, n_b, k_opponent, 2]."""
        memory = self.attacker_memory if player == 0 else self.defender_memory
        held = self.stored[forests, 1 - player].clamp(max=self.config.memory)  # [K]
        picks = (
            torch.rand(forests.shape[0], self.config.batch, generator=self.generator) * held[:, None]
        ).long()
        return memory[forests[:, None], picks]

    def _soft_step(self, player: int, net: nn.Module, forests: Tensor, rate: float) -> float:
        """One clipped policy-gradient step of `net` on n_b stored games per forest -> mean reward."""
        mean, deviation = net(self.images[forests])  # [K, k, 2] each
        own, log_prob = logit_normal_sample(mean, deviation, self.config.batch, self.generator)
        opponent = self._opponent_games(player, forests)
        rewards = []
        for row, forest in enumerate(forests.tolist()):
            pair = (own[row], opponent[row]) if player == 0 else (opponent[row], own[row])
            rewards.append(self.games[forest].reward(*pair)[player])
        reward = torch.stack(rewards)  # [K, n_b]
        advantage = reward - reward.mean(1, keepdim=True)
        if self.optimizer is not None and net is self.defender:
            for group in self.optimizer.param_groups:
                group["lr"] = rate
            scale = advantage.detach().std(correction=0).clamp(min=1e-9)
            loss = -(advantage.detach() * log_prob).mean() / scale
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            return float(reward.mean())
        clipped_ascent(net, (advantage.detach() * log_prob).mean(), self.config.clip, rate)
        return float(reward.mean())

    def _descent_step(self, forests: Tensor, rate: float) -> float:
        """One Adam step down the soft maximum of the stops' expected scores on `forests` [K] -> the
        mean over forests of n × the grid's hard maximum (an estimate of ε_D under soft capture)."""
        config, game = self.config, self.games[0]  # the constants are the same for every forest
        count, views = forests.shape[0], config.symmetries
        images = symmetric_views(self.images[forests], views)[0]  # [K·V, 1, H, W]: the net answers
        mean, deviation = self.defender(images)  # [K·V, m, 2] for each view; the policy is their mixture
        mean, deviation = mean.unflatten(0, (count, views)), deviation.unflatten(0, (count, views))
        noise = torch.randn(  # the views take turns in the batch, as in `policy_strategy`
            count, config.batch // views, views, *mean.shape[2:], generator=self.generator, dtype=mean.dtype
        )
        unit = torch.sigmoid(mean.unsqueeze(1) + deviation.unsqueeze(1) * noise)  # [K, B / V, V, m, 2]
        radius = unit[..., 0].flatten(1, 2)  # [K, B, m]
        angle = turned_back(TWO_PI * unit[..., 1], view_keys(views)).flatten(1, 2)
        guard_x, guard_y = radius * torch.cos(angle), radius * torch.sin(angle)  # [K, B, m]
        radial, angular = DESCENT_STOPS
        jitter = torch.rand(radial + 1, generator=self.generator)
        rho = (torch.arange(radial) + jitter[:radial]) / radial  # [R]
        phi = TWO_PI * (torch.arange(angular) + jitter[radial]) / angular  # [A]
        rho, phi = (grid.reshape(-1) for grid in torch.meshgrid(rho, phi, indexing="ij"))  # [G]
        cos_phi, sin_phi = torch.cos(phi), torch.sin(phi)
        stops = torch.stack((rho * cos_phi, rho * sin_phi), -1).double()  # [G, 2]
        chop = torch.stack([self.games[forest].chop(stops) for forest in forests.tolist()]).float()  # [K, G]
        distance_sq = path_distance_sq(guard_x[..., None], guard_y[..., None], rho, cos_phi, sin_phi)
        escape_each = game.soft_escape(distance_sq, config.softness)  # [K, B, m, G]
        escape = escape_each.prod(2).mean(1)  # [K, G]: no guard on the path, over the policy's samples
        score = game.expected_chop(chop, escape)  # [K, G]
        scale = chop.amax(1, keepdim=True).clamp(min=1.0)  # forests' trees differ by 100×
        loss = (config.temperature * torch.logsumexp(score / scale / config.temperature, 1)).mean()
        assert self.optimizer is not None
        for group in self.optimizer.param_groups:
            group["lr"] = rate
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return float(config.lumberjacks * score.detach().amax(1).mean())

    def step(self) -> dict[str, float]:
        config, rate = self.config, self.config.rate(self.episode)
        forests = torch.randperm(len(self.games), generator=self.generator)[: config.forests_per_episode]
        metrics: dict[str, float] = {"learning_rate": rate}
        if config.trainer == "descent":
            metrics["grid_exploitability"] = self._descent_step(forests, rate)
            self.episode += 1
            return metrics
        with torch.no_grad():
            defender_actions = self.sample(forests, max(config.samples, config.response_samples))
        self._store(0, forests, defender_actions[:, : config.samples])
        if self.attacker is None:
            responses = []
            for row, forest in enumerate(forests.tolist()):
                game = self.games[forest]
                response = exploitability(game, defender_actions[row], should_stop=self.should_stop)
                responses.append(response.total)
                stops = torch.tensor([response.point], dtype=torch.float64).expand(config.lumberjacks, 2)
                self._store(1, forests[row : row + 1], stops.reshape(1, 1, config.lumberjacks, 2))
            metrics["exploitability"] = sum(responses) / len(responses)
        else:
            with torch.no_grad():
                mean, deviation = self.attacker(self.images[forests])
                attacker_actions = logit_normal_sample(mean, deviation, config.samples, self.generator)[0]
            self._store(1, forests, attacker_actions)
        metrics["reward_defender"] = self._soft_step(0, self.defender, forests, rate)
        if self.attacker is not None:
            metrics["reward_attacker"] = self._soft_step(1, self.attacker, forests, rate)
        self.episode += 1
        return metrics

    @torch.no_grad()
    def sample(self, forests: Tensor, count: int) -> Tensor:
        """`count` defender actions per forest of `forests` [K] -> [K, count, m, 2]."""
        mean, deviation = self.defender(self.images[forests])
        return logit_normal_sample(mean, deviation, count, self.generator)[0]


def policy_checkpoint(net: ForestCNN, guards: int, meta: dict[str, Any]) -> bytes:
    """A defender CNN as checkpoint bytes: its config (m, the pooling), weights stored as float16
    (the m = 8 net at pool 1 is 24 MB so, at pool 3 2.7 MB), and JSON-like `meta`."""
    buffer = io.BytesIO()
    weights = {key: value.detach().cpu().half() for key, value in net.state_dict().items()}
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "kind": "forest_policy",
            "guards": guards,
            "pool": net.pool,
            "state_dict": weights,
            "meta": meta,
        },
        buffer,
    )
    return buffer.getvalue()


def load_policy(data: bytes) -> tuple[ForestCNN, dict[str, Any]]:
    """(the defender CNN in float32, eval mode; its meta) from `policy_checkpoint` bytes."""
    payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if payload.get("format") != CHECKPOINT_FORMAT or payload.get("kind") != "forest_policy":
        raise ValueError("not a forest policy checkpoint")
    net = ForestCNN(int(payload["guards"]), int(payload.get("pool", 1)))  # pool 1 before it was stored
    net.load_state_dict({key: value.float() for key, value in payload["state_dict"].items()})
    net.eval()
    return net, payload["meta"]


def view_keys(count: int) -> list[tuple[int, bool]]:
    """(quarter turns k, mirrored) of each of `count` symmetric views, in `symmetric_views`' order."""
    if count not in SYMMETRIES:
        raise ValueError(f"symmetries must be one of {SYMMETRIES}")
    turns = {1: (0,), 2: (0, 2)}.get(count, (0, 1, 2, 3))
    return [(k, mirrored) for mirrored in ((False, True) if count == 8 else (False,)) for k in turns]


def turned_back(angle: Tensor, keys: list[tuple[int, bool]]) -> Tensor:
    """Angles [..., V, m] in each view's frame (V = len(keys)) -> the same in the forest's frame
    (unwrapped): the view's quarter turns undone, then its mirror."""
    turns = torch.tensor([[k] for k, _ in keys], dtype=angle.dtype)  # [V, 1]
    mirror = torch.tensor([[-1.0 if mirrored else 1.0] for _, mirrored in keys], dtype=angle.dtype)
    return mirror * (angle - turns * (TWO_PI / 4))


def symmetric_views(image: Tensor, count: int) -> tuple[Tensor, list[tuple[int, bool]]]:
    """Forest images [K, 1, H, W] seen under `count` of the square's symmetries -> ([K·count, 1, H,
    W], each forest's views in turn; each view's (quarter turns k, mirrored)): view =
    rotate_k(mirror(image)), the mirror taking y
    to -y and each quarter turn counter-clockwise. The game is the same in every view (its disk, its
    constants), so a strategy for a view, turned back, is one for the forest; the pixel grid is
    symmetric, so every view is an exact permutation of the image's pixels."""
    keys = view_keys(count)
    views = []
    for k, mirrored in keys:
        view = torch.flip(image, dims=(2,)) if mirrored else image  # rows run from y = +1 down
        views.append(torch.rot90(view, k, dims=(2, 3)))  # row -> column: counter-clockwise in the plane
    return torch.stack(views, 1).flatten(0, 1), keys


@torch.no_grad()
def policy_strategy(net: ForestCNN, game: ForestGame, samples: int, seed: int, symmetries: int = 1) -> Tensor:
    """The policy's mixed strategy for `game`'s forest: `samples` guard placements [S, m, 2].

    `symmetries` > 1: the net answers for each of that many symmetric views of the forest in one
    batch, each answer is turned back into the forest's frame, and the strategy is their equal
    mixture (the views take turns, so each holds S / count samples, ±1). The attacker best-responds
    to the mixture, so its ε_D is at most the mean of the views' (a maximum of averages is at most
    the average of maxima), and lower where the net's answers differ between views: the net is not
    equivariant (on one held-out forest its eight views' ε_D differ by 1.7×; BENCHMARKS)."""
    views, keys = symmetric_views(forest_image(game.forest), symmetries)
    mean, deviation = net(views)  # [K, m, 2] each
    per_view = -(-samples // symmetries)
    polar = logit_normal_sample(mean, deviation, per_view, torch.Generator().manual_seed(seed))[0]
    polar = polar.transpose(0, 1)  # [per_view, K, m, 2]: the views take turns
    angle = torch.remainder(turned_back(polar[..., 1], keys), TWO_PI)
    mixture = torch.stack((polar[..., 0], angle), -1)
    return mixture.reshape(-1, *mixture.shape[2:])[:samples]
