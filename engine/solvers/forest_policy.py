"""Amortised defender policies: one CNN from a forest's image to a logit-normal strategy, trained over
many forests, that answers for a forest it has never seen without solving (dissertation §5.6.5.5,
"multiple forest states"; SPEC §2.1).

Each episode draws `forests_per_episode` training forests. Per forest the trainer keeps a replay
memory of the opponent's past actions (fictitious play within each forest), and the defender's CNN
takes one clipped policy-gradient step on all the episode's forests at once: ∇J = mean over forests
and n_b stored games of (r − r̄_forest)·∇log π(a | forest), with learning rate α/(1 + ep·β) as in
Algorithm 1. The per-forest mean reward r̄ is subtracted as a baseline: rewards run from −r_pen to
thousands of trees across forests, and without it one forest's scale would set every step's sign.

Two trainers (`PolicyTrainingConfig.trainer`):
- `"optgradfp"`, the thesis's: the attacker is a CNN too, trained by the same steps against the
  defender's stored actions (OptGradFP over forest states), each a plain step clipped to ±0.5.
- `"exact"`: the attacker's memory holds exact best responses (`forest_exploitability`'s stop, all
  n lumberjacks at it, as DeepFP's oracle) to `response_samples` samples of the defender's current
  policy on that forest: fictitious play against the exact response, no attacker network to learn.
  Its per-episode response is also the defender's exact ε_D on those forests, a free training curve.
  Its steps are Adam's on the advantage scaled to unit deviation (rewards differ by 100× between
  forests), at the decayed rate.

Both start the CNNs' deviation heads wide (`ForestCNN.widen`): with the default initialisation a
policy sits in a narrow spot of the disk, far from every catch, and learns nothing (patch forests,
m = 1: ε_D 111 → 107 in 150 episodes; started wide, 111 → 35; BENCHMARKS).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn

from engine.games.forest import ForestGame
from engine.solvers.forest_exploitability import exploitability
from engine.solvers.optgradfp import clipped_ascent
from engine.solvers.policies import ForestCNN, forest_image, logit_normal_sample, seeded

Trainer = Literal["exact", "optgradfp"]
CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class PolicyTrainingConfig:
    guards: int
    lumberjacks: int
    trainer: Trainer = "exact"
    episodes: int = 2000
    forests_per_episode: int = 8
    samples: int = 25
    """n_s: actions each learning player samples per forest per episode into the memory"""
    batch: int = 64
    """n_b: stored games per forest in each gradient step"""
    memory: int = 200
    """E per forest: the opponent actions kept for each training forest"""
    learning_rate: float = 1e-3
    decay: float | None = None
    """β of α/(1 + ep·β); None: 9 / episodes for `optgradfp`, as the thesis, and 0 for `exact` (Adam
    adapts its own steps; decayed, short runs learnt nothing)"""
    clip: float = 0.5
    response_samples: int = 100
    """`exact`: samples of the defender's policy its best response answers"""
    initial_deviation: float = 1.0
    """the deviation heads' starting raw value (`ForestCNN.widen`): deviations ≈ 1.1 in logit space"""
    seed: int = 0

    def rate(self, episode: int) -> float:
        default = 9.0 / self.episodes if self.trainer == "optgradfp" else 0.0
        decay = default if self.decay is None else self.decay
        return self.learning_rate / (1.0 + episode * decay)


class ForestPolicyTrainer:
    """Trains a defender `ForestCNN` over `games` (one per training forest, same m, n and constants);
    a `Stepper` for the one `run()` loop."""

    def __init__(
        self,
        games: list[ForestGame],
        config: PolicyTrainingConfig,
        should_stop: Callable[[], bool] | None = None,
    ) -> None:
        if not games:
            raise ValueError("at least one training forest is needed")
        if min(config.episodes, config.forests_per_episode, config.samples, config.batch, config.memory) < 1:
            raise ValueError("episodes, forests_per_episode, samples, batch and memory must be at least 1")
        self.games, self.config, self.should_stop = games, config, should_stop
        self.generator = torch.Generator().manual_seed(config.seed)
        self.images = torch.cat([forest_image(game.forest) for game in games])  # [F, 1, 120, 120]
        self.defender = seeded(lambda: ForestCNN(config.guards), config.seed).widen(config.initial_deviation)
        self.attacker = (
            seeded(lambda: ForestCNN(config.lumberjacks), config.seed + 1).widen(config.initial_deviation)
            if config.trainer == "optgradfp"
            else None
        )
        self.optimizer = (
            torch.optim.Adam(self.defender.parameters(), lr=config.learning_rate)
            if config.trainer == "exact"
            else None
        )
        forests = len(games)
        # per forest, ring memories of each player's past actions (the opponent's, for the other)
        self.defender_memory = torch.zeros(forests, config.memory, config.guards, 2, dtype=torch.float64)
        self.attacker_memory = torch.zeros(forests, config.memory, config.lumberjacks, 2, dtype=torch.float64)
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

    def step(self) -> dict[str, float]:
        config, rate = self.config, self.config.rate(self.episode)
        forests = torch.randperm(len(self.games), generator=self.generator)[: config.forests_per_episode]
        metrics: dict[str, float] = {"learning_rate": rate}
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


def policy_checkpoint(net: nn.Module, guards: int, meta: dict[str, Any]) -> bytes:
    """A defender CNN as checkpoint bytes: its config (m, the image size), weights stored as float16
    (the m = 8 net's 12M weights are 24 MB so), and JSON-like `meta`."""
    buffer = io.BytesIO()
    weights = {key: value.detach().cpu().half() for key, value in net.state_dict().items()}
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "kind": "forest_policy",
            "guards": guards,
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
    net = ForestCNN(int(payload["guards"]))
    net.load_state_dict({key: value.float() for key, value in payload["state_dict"].items()})
    net.eval()
    return net, payload["meta"]


@torch.no_grad()
def policy_strategy(net: ForestCNN, game: ForestGame, samples: int, seed: int) -> Tensor:
    """The policy's mixed strategy for `game`'s forest: `samples` guard placements [S, m, 2]."""
    mean, deviation = net(forest_image(game.forest))
    return logit_normal_sample(mean, deviation, samples, torch.Generator().manual_seed(seed))[0][0]
