"""OptGradFP: policy gradients with fictitious play (Kamra, Gupta, Fang, Liu & Tambe, "Policy Learning
for Continuous Space Security Games using Neural Networks", AAAI 2018; dissertation ch. 5,
Algorithm 1), and the baselines of §5.6.1 as settings of the same solver.

Each episode both players sample n_s actions from their current policies into a replay memory
holding the last E games. A player trained by *gradient* draws n_b stored games, plays them again
with its own action re-sampled from its current policy (on-policy), and steps along
∇J = mean(r·∇log π(a)), each component clipped to [-0.5, 0.5], with learning rate α/(1 + ep·β):
a soft step towards the best response to the opponent's mix over the memory, which is fictitious
play when the memory holds every past policy's samples. A player trained by *best response* gets
instead a freshly initialised policy trained `best_response_steps` such steps against the
opponent's stored actions: the thesis's game-independent emulation of a best response.

| algorithm   | defender      | attacker      | memory E                  |
|-------------|---------------|---------------|---------------------------|
| OptGradFP   | gradient      | gradient      | long (all past samples)   |
| OptGrad     | gradient      | gradient      | E = n_s = n_b             |
| StackGradFP | gradient      | best response | long                      |
| StackGrad   | gradient      | best response | E = n_s (current samples) |
| CA          | best response | best response | E = n_s                   |
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import torch
from torch import Tensor, nn

from engine.game import Game, MixedStrategy, Player
from engine.solvers.exploitability import opponent_best_response_utility
from engine.solvers.policies import Policy, SoftmaxPolicy, seeded

Update = Literal["gradient", "best_response"]
ALGORITHMS = ("optgradfp", "optgrad", "stackgradfp", "stackgrad", "ca")
"""the policy-gradient family, best first in the thesis's Table 5.2"""


@dataclass(frozen=True)
class PolicyGradientConfig:
    episodes: int = 400
    """ep_max"""
    samples: int = 25
    """n_s: actions each player samples into the memory per episode"""
    batch: int = 250
    """n_b: stored games per gradient step"""
    memory: int | None = None
    """E: the replay memory keeps the last E games; None: every episode's (E = ep_max·n_s,
    Algorithm 1)"""
    learning_rate: float = 5e-4
    """α"""
    decay: float | None = None
    """β, the learning rate's decay α/(1 + ep·β); None: 9 / episodes, as the thesis"""
    defender_update: Update = "gradient"
    attacker_update: Update = "gradient"
    best_response_steps: int = 50
    """soft steps, at the undecayed α, that train a fresh policy into an emulated best response"""
    clip: float = 0.5
    """every gradient component clipped to [-clip, clip]"""
    obu_actions: int = 25
    """k of the opponent's best-response utility in the metrics (k random opponent actions × k
    defender samples)"""
    seed: int = 0

    @property
    def capacity(self) -> int:
        return self.episodes * self.samples if self.memory is None else self.memory

    def rate(self, episode: int) -> float:
        decay = 9.0 / self.episodes if self.decay is None else self.decay
        return self.learning_rate / (1.0 + episode * decay)


_MATRIX = PolicyGradientConfig(episodes=1000, samples=50, batch=500, learning_rate=0.1)
MATRIX_SETTINGS: dict[str, PolicyGradientConfig] = {
    "optgradfp": _MATRIX,
    "optgrad": replace(_MATRIX, batch=50, memory=50),
    "stackgradfp": replace(_MATRIX, attacker_update="best_response"),
    "stackgrad": replace(_MATRIX, memory=50, attacker_update="best_response"),
    "ca": replace(_MATRIX, memory=50, defender_update="best_response", attacker_update="best_response"),
}
"""§5.6.2's RPS settings: ep_max 1000, n_s 50, n_b 500, α 0.1, β = 9/ep_max; the memory holds every
episode (E = ep_max·n_s, Algorithm 1) except for CA and StackGrad (E = n_s) and OptGrad
(E = n_s = n_b)."""


def clipped_ascent(policy: Policy | nn.Module, objective: Tensor, clip: float, rate: float) -> None:
    """One step up `objective`'s gradient, every component clipped to [-clip, clip] (SPEC §2.1)."""
    parameters = [parameter for parameter in policy.parameters() if parameter.requires_grad]
    gradients = torch.autograd.grad(objective, parameters)
    with torch.no_grad():
        for parameter, gradient in zip(parameters, gradients, strict=True):
            parameter.add_(gradient.clamp(-clip, clip), alpha=rate)


class PolicyGradientFP:
    """Algorithm 1 and its baselines (`PolicyGradientConfig`'s updates and memory) on any game with
    batched rewards; `policies` build each player's fresh policy (a best response starts from one)."""

    def __init__(
        self,
        game: Game,
        policies: tuple[Callable[[], Policy], Callable[[], Policy]],
        config: PolicyGradientConfig,
    ) -> None:
        if min(config.episodes, config.samples, config.batch, config.capacity) < 1:
            raise ValueError("episodes, samples, batch and memory must be at least 1")
        self.game, self.config, self.build = game, config, policies
        self.generator = torch.Generator().manual_seed(config.seed)
        self.policies: list[Policy] = [seeded(policies[0], config.seed), seeded(policies[1], config.seed + 1)]
        self.memory: list[Tensor | None] = [None, None]  # per player, the stored actions [E, *action]
        self.stored = 0  # games in the memory (at most E)
        self.cursor = 0  # where the next game is written: the memory is a ring
        self.episode = 0
        self._average: list[Tensor | None] = [None, None]  # finite policies: the sum of their mixes

    @property
    def done(self) -> bool:
        """Never converged: it trains for its budget (`config.episodes`, which sets the learning-rate
        decay, as the run's iteration budget)."""
        return False

    def train(self) -> None:
        """All `config.episodes` episodes, without the run loop."""
        while self.episode < self.config.episodes:
            self.step()

    def _store(self, actions: tuple[Tensor, Tensor]) -> None:
        capacity = self.config.capacity
        for player, played in enumerate(actions):
            if self.memory[player] is None:
                self.memory[player] = played.new_zeros((capacity, *played.shape[1:]))
            memory = self.memory[player]
            assert memory is not None
            where = (self.cursor + torch.arange(played.shape[0])) % capacity
            memory[where[-capacity:]] = played[-capacity:]
        self.cursor = (self.cursor + actions[0].shape[0]) % capacity
        self.stored = min(capacity, self.stored + actions[0].shape[0])

    def _reward(self, player: Player, own: Tensor, opponent: Tensor) -> Tensor:
        pair = (own, opponent) if player is Player.DEFENDER else (opponent, own)
        return self.game.reward(*pair)[int(player)]

    def _soft_step(self, policy: Policy, player: Player, rate: float) -> float:
        """One policy-gradient step for `player` on n_b stored games -> its mean reward in them."""
        memory = self.memory[int(player.opponent)]
        assert memory is not None
        games = torch.randint(self.stored, (self.config.batch,), generator=self.generator)
        actions, log_prob = policy.sample(self.config.batch, self.generator)  # [n_b, ...], [n_b]
        reward = self._reward(player, actions, memory[games]).to(log_prob.dtype)  # [n_b]
        clipped_ascent(policy, (reward.detach() * log_prob).mean(), self.config.clip, rate)
        return float(reward.mean())

    def _best_response(self, player: Player, rate: float) -> tuple[Policy, float]:
        seed = int(torch.randint(2**31 - 1, (1,), generator=self.generator))
        policy = seeded(self.build[int(player)], seed)
        reward = math.nan
        for _ in range(self.config.best_response_steps):
            reward = self._soft_step(policy, player, rate)
        return policy, reward

    def step(self) -> dict[str, float]:
        config, rate = self.config, self.config.rate(self.episode)
        with torch.no_grad():
            played = tuple(policy.sample(config.samples, self.generator)[0] for policy in self.policies)
        defender_reward = float(self.game.reward(played[0], played[1])[0].mean())
        self._store((played[0], played[1]))
        metrics = {"reward_defender": defender_reward, "learning_rate": rate}
        for player in Player:
            update = config.defender_update if player is Player.DEFENDER else config.attacker_update
            if update == "gradient":
                reward = self._soft_step(self.policies[int(player)], player, rate)
            else:
                self.policies[int(player)], reward = self._best_response(player, config.learning_rate)
            metrics[f"batch_reward_{player.name.lower()}"] = reward
        self.episode += 1
        self._accumulate()
        metrics["obu"] = self.obu()
        return metrics

    def _accumulate(self) -> None:
        for player, policy in enumerate(self.policies):
            if isinstance(policy, SoftmaxPolicy):
                mix = policy.probabilities().detach()
                previous = self._average[player]
                self._average[player] = mix if previous is None else previous + mix

    def obu(self) -> float:
        """The opponent's best-response utility of the defender's current policy (§5.6.5.2): the best
        of k random attacker actions by its mean reward against k defender samples; the same k
        attacker actions every episode."""
        k = self.config.obu_actions
        defender = self.policies[0].mixed(k, self.generator)
        return opponent_best_response_utility(
            self.game, defender, k, torch.Generator().manual_seed(self.config.seed + 7)
        )

    def strategy(self, samples: int = 1000) -> tuple[MixedStrategy, MixedStrategy]:
        """The current policies as mixed strategies (exact for finite ones, else `samples` each)."""
        generator = torch.Generator().manual_seed(self.config.seed + 11)
        return self.policies[0].mixed(samples, generator), self.policies[1].mixed(samples, generator)

    def average_probabilities(self) -> tuple[Tensor, Tensor] | None:
        """Finite policies: each player's policy averaged over the episodes (§5.6.4 recommends it)."""
        if self._average[0] is None or self._average[1] is None or self.episode == 0:
            return None
        return self._average[0] / self.episode, self._average[1] / self.episode
