"""Deep Fictitious Play (DeepFP): Kamra, dissertation ch. 6, Algorithm 2; Kamra et al., AAMAS 2019.

Fictitious play in continuous action spaces. Each player's belief is a memory of the actions it
played. Every game, each player best-responds to the other's belief, either through a generative
best-response network (z ~ N(0, I) -> action, trained through a differentiable game model) or
through a best-response oracle; the pair is played and stored; the game model takes one Adam
step on the memory (MSE), and each best-response network one step that maximises its predicted
reward against opponent actions drawn from the memory. The final mixed strategies are the
memories. One `step()` is one game, so budgets, progress and cancellation come from `run()`.

The game model can be the game's own reward (`reward_model="exact"`) when that is differentiable
in the networks' actions, as in the simple games of §6.3.1.

Beyond the thesis, a network player can be assisted by an exact best-response oracle
(`exact_oracles`, `exact_fraction`): each resource (row) of its action comes from the oracle with
probability `exact_fraction`, because a gradient best response can sit in one basin for good
(docs/forest.md says where that happened and what it cost). At `exact_fraction` 1 the network is
neither asked nor trained: that is fictitious play with the oracle's best responses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol

import torch
from torch import Tensor

from engine.game import ExactBestResponseGame, Game, MixedStrategy, Player
from engine.solvers.deepfp_nets import ActionCodec, BestResponseNet, GameModelNet


@dataclass
class DeepFPConfig:
    """Hyperparameters of DeepFP; defaults are the forest game's (SPEC §2.2, §6.3.2, Appendix A.1)."""

    max_games: int = 40_000
    """games to play (the memory is sized from it)"""
    memory_fraction: float = 1.0
    """η: the memory keeps only the most recent η·max_games games (Fig. 6.4a)"""
    noise_dim: int = 64
    """dimension of the best-response networks' input noise z"""
    br_hidden: tuple[int, ...] = (128, 64, 64)
    """hidden ReLU layers of a best-response network"""
    br_learning_rate: float = 1e-3
    """Adam learning rate of the best-response networks (the thesis gives none for the forest)"""
    br_weight_decay: float = 1e-2
    """L2 coefficient of the best-response networks"""
    br_batch: int = 64
    """m_A: opponent actions drawn from memory per best-response step"""
    model_embedding: tuple[int, ...] = (60, 60, 120)
    """the game model's DeepSets embedding, per action row"""
    model_hidden: tuple[int, ...] = (1024, 512, 128)
    """the game model's hidden ReLU layers after the concatenated embeddings"""
    model_learning_rate: float = 1e-3
    """Adam learning rate of the game model"""
    model_weight_decay: float = 3e-4
    """L2 coefficient of the game model"""
    model_batch: int = 128
    """m_G: games drawn from memory per game-model step"""
    reward_model: Literal["learned", "exact", "surrogate"] = "learned"
    """what the best-response networks train against: 'learned', the game-model network (§6.2.3);
    'exact', the game's own reward (it must be differentiable); 'surrogate', the game's
    differentiable stand-in for its reward (`game.surrogate_reward`, e.g. the forest's soft ambush)"""
    model_pretrain_steps: int = 0
    """game-model steps on uniformly random games before play starts (§6.2.2: the model "can be
    pre-trained"), so it knows the reward landscape beyond where the players have been"""
    exact_fraction: float = 0.0
    """for a network player that also has an exact oracle: the probability that each row (resource)
    of its action is the oracle's best response instead of the network's (0: the thesis's DeepFP)"""
    reward_scale: float = 1.0
    """the game model predicts reward / reward_scale (targets near 1 train best)"""
    seed: int = 0
    """seeds network initialisation, noise, memory draws and oracles"""

    def __post_init__(self) -> None:
        if self.max_games < 1:
            raise ValueError("max_games must be at least 1")
        if not 0 < self.memory_fraction <= 1:
            raise ValueError("memory_fraction must be in (0, 1]")
        if not 0 <= self.exact_fraction <= 1:
            raise ValueError("exact_fraction must be in [0, 1]")

    @property
    def memory_size(self) -> int:
        return max(1, math.ceil(self.memory_fraction * self.max_games))

    @classmethod
    def simple_game(cls, **overrides: object) -> DeepFPConfig:
        """The simple games' settings (Appendix A.1): a sigmoid layer on 2-D noise, lr 0.05, exact rewards."""
        settings: dict[str, object] = {
            "noise_dim": 2,
            "br_hidden": (),
            "br_learning_rate": 0.05,
            "br_weight_decay": 0.0,
            "reward_model": "exact",
        }
        settings.update(overrides)
        return cls(**settings)  # type: ignore[arg-type]


class BestResponseOracle(Protocol):
    """A best response computed, not learned: the player's action against the opponent's belief.

    An oracle may also define `observe(action [*S_opp], weight)`: the solver then calls it with +1
    for every opponent action stored in the memory and -1 for every one the memory drops, so the
    oracle can keep running statistics of the belief instead of rescanning it each game.
    """

    def respond(self, opponent_actions: Tensor, generator: torch.Generator) -> Tensor:
        """opponent_actions [N, *S_opp] (the belief, N >= 1) -> one action [*S_own]."""
        ...


class BeliefMemory:
    """The most recent `capacity` games: both actions and both rewards, as a ring buffer."""

    def __init__(self, capacity: int, action_shapes: tuple[tuple[int, ...], tuple[int, ...]]) -> None:
        self.capacity, self.size, self._next = capacity, 0, 0
        self.actions = [torch.zeros(capacity, *shape) for shape in action_shapes]  # [E, *S_p] each
        self.rewards = torch.zeros(capacity, 2)  # [E, 2]

    def store(self, u_defender: Tensor, u_attacker: Tensor, rewards: Tensor) -> tuple[Tensor, Tensor] | None:
        """Store one game; returns the (defender, attacker) actions it overwrote, if the memory was full."""
        evicted = None
        if self.size == self.capacity:
            evicted = (self.actions[0][self._next].clone(), self.actions[1][self._next].clone())
        self.actions[0][self._next] = u_defender
        self.actions[1][self._next] = u_attacker
        self.rewards[self._next] = rewards
        self._next = (self._next + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return evicted

    def draw(self, count: int, generator: torch.Generator) -> Tensor:
        """[count] random indices of stored games."""
        return torch.randint(self.size, (count,), generator=generator)

    def belief(self, player: Player) -> Tensor:
        """[size, *S_p] the stored actions of `player`, oldest first."""
        stored = self.actions[int(player)]
        if self.size < self.capacity:
            return stored[: self.size]
        return torch.cat((stored[self._next :], stored[: self._next]))


Evaluator = Callable[[MixedStrategy, MixedStrategy], dict[str, float]]
"""(defender belief, attacker belief) -> metrics such as {'exploitability': ...}"""


@dataclass
class DeepFPTimings:
    """Seconds spent per part of the algorithm (Fig. 6.4b's time per game, broken down).

    `oracle` also holds the oracles' belief bookkeeping (`observe`), which runs after play, so it
    is not a part of `best_responses`.
    """

    best_responses: float = 0.0
    oracle: float = 0.0
    play: float = 0.0
    game_model: float = 0.0
    br_networks: float = 0.0
    evaluation: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class EvaluationPoint:
    games: int
    elapsed_s: float
    metrics: dict[str, float] = field(default_factory=dict)


class DeepFPSolver:
    """DeepFP over any `Game`: per player a best-response network (from `codecs`) or an oracle."""

    def __init__(
        self,
        game: Game,
        codecs: tuple[ActionCodec, ActionCodec],
        config: DeepFPConfig | None = None,
        oracles: Mapping[Player, BestResponseOracle] | None = None,
        evaluator: Evaluator | None = None,
        evaluate_every: int = 0,
        exact_oracles: Mapping[Player, BestResponseOracle] | None = None,
    ) -> None:
        """`oracles`: players that play an oracle instead of a network; `exact_oracles`: network
        players whose rows come from this oracle with probability `config.exact_fraction`."""
        self.game, self.config = game, config or DeepFPConfig()
        self.oracles = dict(oracles or {})
        self.exact_oracles = {
            player: oracle for player, oracle in (exact_oracles or {}).items() if player not in self.oracles
        }
        if len(self.oracles) < 2 and self.config.reward_model == "exact" and not game.info.differentiable:
            raise ValueError(f"the {game.info.name} game's reward is not differentiable: use a learned model")
        if self.config.reward_model == "surrogate" and not hasattr(game, "surrogate_reward"):
            raise ValueError(f"the {game.info.name} game has no surrogate reward")
        self.evaluator, self.evaluate_every = evaluator, evaluate_every
        self.generator = torch.Generator().manual_seed(self.config.seed)
        torch.manual_seed(self.config.seed)  # network initialisation
        self.memory = BeliefMemory(self.config.memory_size, game.info.action_shapes)
        self.networks: dict[Player, BestResponseNet] = {}
        self.optimizers: dict[Player, torch.optim.Optimizer] = {}
        for player in Player:
            if player in self.oracles:
                continue
            net = BestResponseNet(codecs[int(player)], self.config.noise_dim, self.config.br_hidden)
            self.networks[player] = net
            self.optimizers[player] = torch.optim.Adam(
                net.parameters(), lr=self.config.br_learning_rate, weight_decay=self.config.br_weight_decay
            )
        self.model: GameModelNet | None = None
        if self.networks and self.config.reward_model == "learned":
            self.model = GameModelNet(
                codecs, self.config.model_embedding, self.config.model_hidden, self.config.reward_scale
            )
            self.model_optimizer = torch.optim.Adam(
                self.model.parameters(),
                lr=self.config.model_learning_rate,
                weight_decay=self.config.model_weight_decay,
            )
        self.games = 0
        self.model_error = math.nan
        """running mean (EMA, 1/100) of the game model's squared error per reward on its training batches"""
        self.timings = DeepFPTimings()
        self.history: list[EvaluationPoint] = []
        self._started = time.monotonic()

    done = False

    # --- one game -------------------------------------------------------------------------------

    def step(self) -> dict[str, float]:
        if self.games == 0 and self.model is not None and self.config.model_pretrain_steps:
            started = time.perf_counter()
            self._pretrain_model()
            self.timings.game_model += time.perf_counter() - started
        started = time.perf_counter()
        actions = [self._best_response(player) for player in Player]
        played = time.perf_counter()
        self.timings.best_responses += played - started
        with torch.no_grad():
            r_defender, r_attacker = self.game.reward(
                actions[0].unsqueeze(0).double(), actions[1].unsqueeze(0).double()
            )
        evicted = self.memory.store(
            actions[0], actions[1], torch.stack((r_defender[0], r_attacker[0])).float()
        )
        self.games += 1
        self.timings.play += time.perf_counter() - played
        self._observe(actions, evicted)  # timed as oracle work
        trained = time.perf_counter()
        if self.model is not None and not all(self._oracle_only(player) for player in self.networks):
            self._train_model()
        model_done = time.perf_counter()
        self.timings.game_model += model_done - trained
        for player in self.networks:
            if not self._oracle_only(player):
                self._train_best_response(player)
        self.timings.br_networks += time.perf_counter() - model_done
        metrics = {"games": float(self.games)}
        if self.model is not None:
            metrics["model_error"] = self.model_error
        if self.evaluator is not None and self.evaluate_every and self.games % self.evaluate_every == 0:
            self.evaluate()
        if self.history:
            metrics.update(self.history[-1].metrics)
        return metrics

    def _best_response(self, player: Player) -> Tensor:
        if player in self.oracles:
            started = time.perf_counter()
            opponent = self.memory.belief(player.opponent)
            if opponent.shape[0] == 0:  # the first game: no belief yet, so play uniformly at random
                action = self.game.sample_actions(player, 1, self.generator)[0].float()
            else:
                action = self.oracles[player].respond(opponent, self.generator).float()
            self.timings.oracle += time.perf_counter() - started
            return action
        oracle = self.exact_oracles.get(player)
        if oracle is not None and self._oracle_only(player) and self.memory.size > 0:
            started = time.perf_counter()  # every row would be the oracle's: the network is not asked
            action = oracle.respond(self.memory.belief(player.opponent), self.generator).float()
            self.timings.oracle += time.perf_counter() - started
            return action
        with torch.no_grad():
            action = self.networks[player].sample(1, self.generator)[0]  # [*S_p]
        if oracle is None or self.config.exact_fraction == 0 or self.memory.size == 0:
            return action
        rows = action.shape[0] if action.dim() else 1  # a scalar action is one row
        swap = torch.rand(rows, generator=self.generator) < self.config.exact_fraction  # [rows]
        if swap.any():
            started = time.perf_counter()
            exact = oracle.respond(self.memory.belief(player.opponent), self.generator).to(action.dtype)
            mask = swap.view(-1, *[1] * (action.dim() - 1)) if action.dim() else swap[0]
            action = torch.where(mask, exact, action)
            self.timings.oracle += time.perf_counter() - started
        return action

    def _oracle_only(self, player: Player) -> bool:
        """Whether `player`'s network never plays (exact_fraction 1), so training it is wasted."""
        return player in self.exact_oracles and self.config.exact_fraction == 1

    def _observe(self, actions: list[Tensor], evicted: tuple[Tensor, Tensor] | None) -> None:
        """Tell the oracles that keep belief statistics what the memory gained and lost."""
        for player, oracle in (*self.oracles.items(), *self.exact_oracles.items()):
            observe = getattr(oracle, "observe", None)
            if observe is None:
                continue
            started = time.perf_counter()
            opponent = int(player.opponent)
            # in the stored dtype, so that the -1 of its eviction cancels it exactly
            observe(actions[opponent].to(self.memory.actions[opponent].dtype), 1.0)
            if evicted is not None:
                observe(evicted[opponent], -1.0)
            self.timings.oracle += time.perf_counter() - started

    def _predicted_rewards(self, u_defender: Tensor, u_attacker: Tensor) -> Tensor:
        """[B, 2] rewards the best-response networks train against: the game model or the true game."""
        if self.model is not None:
            return self.model(u_defender, u_attacker)
        if self.config.reward_model == "surrogate":
            r_defender, r_attacker = self.game.surrogate_reward(u_defender, u_attacker)  # type: ignore[attr-defined]
        else:
            r_defender, r_attacker = self.game.reward(u_defender, u_attacker)
        return torch.stack((r_defender, r_attacker), dim=-1)

    def _pretrain_model(self) -> None:
        for _ in range(self.config.model_pretrain_steps):
            batch = self.config.model_batch
            u_defender = self.game.sample_actions(Player.DEFENDER, batch, self.generator)
            u_attacker = self.game.sample_actions(Player.ATTACKER, batch, self.generator)
            with torch.no_grad():
                rewards = torch.stack(self.game.reward(u_defender, u_attacker), dim=-1).float()
            self._model_step(u_defender.float(), u_attacker.float(), rewards)

    def _train_model(self) -> None:
        index = self.memory.draw(self.config.model_batch, self.generator)
        self._model_step(
            self.memory.actions[0][index], self.memory.actions[1][index], self.memory.rewards[index]
        )

    def _model_step(self, u_defender: Tensor, u_attacker: Tensor, rewards: Tensor) -> None:
        assert self.model is not None
        predicted = self.model(u_defender, u_attacker)  # [B, 2]
        # L_MSE of §6.2.3, in reward_scale units so the step size does not depend on the forest's size
        loss = ((predicted - rewards) / self.config.reward_scale).pow(2).sum(-1).mean() / 2
        self.model_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.model_optimizer.step()
        error = (
            float(loss.detach()) * self.config.reward_scale**2
        )  # mean squared error per reward, in reward units
        self.model_error = error if math.isnan(self.model_error) else 0.99 * self.model_error + 0.01 * error

    def _train_best_response(self, player: Player) -> None:
        net = self.networks[player]
        index = self.memory.draw(self.config.br_batch, self.generator)
        opponent = self.memory.actions[int(player.opponent)][index]  # [B, *S_opp]
        own = net.sample(self.config.br_batch, self.generator)  # [B, *S_own]
        pair = (own, opponent) if player is Player.DEFENDER else (opponent, own)
        if self.model is not None:
            self.model.requires_grad_(False)  # the critic is held fixed in the actor's step
        loss = -self._predicted_rewards(*pair)[:, int(player)].mean()
        self.optimizers[player].zero_grad(set_to_none=True)
        loss.backward()
        self.optimizers[player].step()
        if self.model is not None:
            self.model.requires_grad_(True)

    # --- results --------------------------------------------------------------------------------

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        """The beliefs: every stored action of each player, equally likely (float64)."""
        if self.memory.size == 0:
            raise ValueError("no game has been played yet")
        return (
            MixedStrategy(self.memory.belief(Player.DEFENDER).double()),
            MixedStrategy(self.memory.belief(Player.ATTACKER).double()),
        )

    def evaluate(self) -> dict[str, float]:
        """Run the evaluator on the current beliefs and record the point (its time is kept apart)."""
        if self.evaluator is None:
            return {}
        started = time.perf_counter()
        metrics = self.evaluator(*self.strategy())
        self.timings.evaluation += time.perf_counter() - started
        self.history.append(EvaluationPoint(self.games, time.monotonic() - self._started, metrics))
        return metrics


class ExactOracle:
    """The game's exact best response to the whole opponent belief (SPEC §1 for the simple games)."""

    def __init__(self, game: ExactBestResponseGame, player: Player) -> None:
        self.game, self.player = game, player

    def respond(self, opponent_actions: Tensor, generator: torch.Generator) -> Tensor:
        return self.game.best_response(self.player, MixedStrategy(opponent_actions.double())).action
