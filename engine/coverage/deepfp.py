"""DeepFP for adversarial coverage (dissertation §7.2.6, Algorithm 5, Appendix B.1.2; SPEC §3).

Over 400 lines: the solver, its two best-response kinds and its learned reward model, which share
the memory and the inner loop.

Fictitious play between m drones and n lumberjacks: each player's belief is the memory of the
actions it played. One iteration (`step()`) stores both current best responses in the memory, then
improves each player's best response by `inner_steps` Adam steps (lr 0.001, batch 16 opponent
actions drawn from the memory) on a differentiable reward:

- `reward_model="diff"`: the framework itself (`engine.coverage`): lens areas in closed form for the
  captures, the coverage gradient theorem for the chop values and the surveillance term;
- `reward_model="nn"`: Table B.1's adversarial MLP, trained on the played games as DeepFP's game
  model (pre-trained on uniformly random games first, §6.2.2).

The defender learns on r_D + μ·r_D,1p (μ = 0.001, `CoverageParams.intrinsic_weight`): r_D has no
gradient for a drone that overlaps no lumberjack (§7.2.6 "dealing with zero gradients"). The intrinsic
term always comes from the framework and is never in reported rewards.

Best responses (`best_response`):
- `"brnet"`: DeepFP's stochastic best-response network (Table B.2): noise 32 → FC 256 ReLU → drone
  positions through tanh and heights through a sigmoid head (the attacker: n × 2 through tanh);
- `"pop"`: §7.2.6's population of K deterministic best responses per player, each trained by
  (projected) Adam ascent against the opponent's memory; the player plays the member that exploits
  the opponent's belief most, keeps the top ⌈K/2⌉ and re-initialises the rest uniformly at random
  every iteration, so neither player can trap the other in one basin (Fig. 7.3).

Why not `DeepFPSolver` with `reward_model="exact"`: that loop is one game and one gradient step per
player per iteration, with stochastic networks only; §7.2.6 needs 100 inner steps per iteration,
populations, the intrinsic term and rewards batched over populations × opponent samples. The memory
(`BeliefMemory`) and the networks (`BestResponseNet`, `mlp`) are DeepFP's.

Speed: a lumberjack's chop value is computed once per stored action, and the intrinsic term is
integrated on a coarsened forest (`intrinsic_bins`).

Over 400 lines on purpose: Algorithm 5 with its two best-response oracles (pop and brnet) and
the learned reward model they climb, which share their state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from torch import Tensor, nn

from engine.coverage.exploitability import StopCheck, exploitability, square_grid, thin
from engine.coverage.game import AdversarialCoverageGame
from engine.coverage.rewards import attacker_rewards, chop_values, surveillance_reward
from engine.game import MixedStrategy, Player
from engine.solvers.base import Solver
from engine.solvers.deepfp import BeliefMemory
from engine.solvers.deepfp_nets import BestResponseNet, mlp

BestResponseKind = Literal["brnet", "pop"]
RewardModel = Literal["diff", "nn"]
POPULATIONS = (1, 2, 4, 6)
"""the population sizes of Table 7.3 (any K >= 1 is accepted)"""


@dataclass
class CoverageDeepFPConfig:
    """DeepFP for coverage. Defaults are the thesis's (Appendix B.1.2, Table B.2, K = 4); they take
    hours on a CPU: `service()` gives the budget the service runs by default."""

    iterations: int = 1000
    """outer fictitious-play iterations (one stored game per player each)"""
    inner_steps: int = 100
    """Adam steps on each best response per iteration"""
    learning_rate: float = 1e-3
    """Adam learning rate of the best responses (networks and population members alike)"""
    batch: int = 16
    """opponent actions drawn from the memory per inner step"""
    best_response: BestResponseKind = "pop"
    """'pop' (§7.2.6's population, the thesis's best variant) or 'brnet' (DeepFP's network)"""
    population: int = 4
    """K: population members per player for 'pop' (Table 7.3: 1, 2, 4, 6)"""
    reward_model: RewardModel = "diff"
    """'diff': the discretisation framework (coverage gradient theorem); 'nn': a learned MLP"""
    intrinsic_weight: float | None = None
    """μ of the defender's learning reward r_D + μ·r_D,1p; None: the game's `params.intrinsic_weight`"""
    intrinsic_bins: int | None = 50
    """bins per side of the (coarsened) forest the intrinsic term r_D,1p is integrated on; None: the
    forest's own grid. A guide for drones that overlap no lumberjack, never reported: at 50 × 50 it is
    ~10× cheaper than at 200 × 200 and within ~5% of it (mean over random placements)"""
    memory_size: int | None = None
    """games each belief keeps (the most recent); None: all `iterations`"""
    noise_dim: int = 32
    """brnet input noise (Table B.2)"""
    hidden: int = 256
    """brnet hidden units (Table B.2)"""
    rank_samples: int = 256
    """opponent actions (drawn from the memory) a population is ranked against each iteration"""
    model_learning_rate: float = 0.01
    """'nn': Adam learning rate of the reward model (Appendix B.1.1)"""
    model_batch: int = 64
    """'nn': games per reward-model step (Appendix B.1.1)"""
    model_pretrain_steps: int = 2000
    """'nn': steps on uniformly random games before play (the thesis trains 100,000 offline)"""
    model_steps: int = 10
    """'nn': steps per iteration on games drawn from the memory (labels: their true rewards)"""
    evaluate_every: int = 100
    """every this many iterations, the grid exploitability of the defender's belief (0: never)"""
    eval_samples: int = 200
    """defender belief samples that evaluation uses (evenly thinned)"""
    eval_bins: int = 50
    """bins per side of the evaluation's coarse grid (then refined)"""
    seed: int = 0
    """seeds initialisation, noise, memory draws and re-initialisations"""

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.inner_steps < 0 or self.batch < 1:
            raise ValueError("iterations and batch must be at least 1, inner_steps at least 0")
        if self.best_response not in ("brnet", "pop"):
            raise ValueError(f"unknown best response {self.best_response!r}")
        if self.reward_model not in ("diff", "nn"):
            raise ValueError(f"unknown reward model {self.reward_model!r}")
        if self.population < 1:
            raise ValueError("the population needs at least one member")
        if self.intrinsic_bins is not None and self.intrinsic_bins < 2:
            raise ValueError("intrinsic_bins must be at least 2")
        if self.memory_size is not None and self.memory_size < 1:
            raise ValueError("memory_size must be at least 1")

    @property
    def capacity(self) -> int:
        return self.memory_size or self.iterations

    @classmethod
    def service(cls, **overrides: Any) -> CoverageDeepFPConfig:
        """The service's default budget: 300 iterations × 30 inner steps at lr 0.003 (pop4, diff), 11× fewer
        steps than the thesis's, so a larger step; evaluated every 50 iterations. BENCHMARKS.md has its
        time and quality for m = n = 2 on a 200 × 200 forest."""
        settings: dict[str, Any] = {
            "iterations": 300,
            "inner_steps": 30,
            "learning_rate": 3e-3,
            "evaluate_every": 50,
        }
        settings.update(overrides)
        return cls(**settings)


# --- best responses ------------------------------------------------------------------------------


class DroneCodec:
    """m drones from a network's raw output: positions through tanh, heights through a sigmoid (Table B.2)."""

    feature_size = 3

    def __init__(self, drones: int) -> None:
        self.drones, self.raw_size = drones, 3 * drones

    def decode(self, raw: Tensor) -> Tensor:
        m = self.drones
        positions = torch.tanh(raw[:, : 2 * m]).reshape(-1, m, 2)
        heights = torch.sigmoid(raw[:, 2 * m :]).reshape(-1, m, 1)
        return torch.cat((positions, heights), dim=-1)  # [B, m, 3]

    def features(self, actions: Tensor) -> Tensor:
        return actions  # [B, m, 3]


class LumberjackCodec:
    """n lumberjacks from a network's raw output through tanh (Table B.2)."""

    feature_size = 2

    def __init__(self, lumberjacks: int) -> None:
        self.lumberjacks, self.raw_size = lumberjacks, 2 * lumberjacks

    def decode(self, raw: Tensor) -> Tensor:
        return torch.tanh(raw).reshape(-1, self.lumberjacks, 2)  # [B, n, 2]

    def features(self, actions: Tensor) -> Tensor:
        return actions  # [B, n, 2]


class Population:
    """K deterministic actions [K, *S] ascended by Adam, each with its own moments and step count, and
    projected back into the action box after every step (§7.2.6's popK)."""

    def __init__(self, actions: Tensor, low: Tensor, high: Tensor, learning_rate: float) -> None:
        self.actions = actions.clone()  # [K, *S]
        self.low, self.high, self.learning_rate = low, high, learning_rate  # low, high broadcast to [*S]
        self.first = torch.zeros_like(self.actions)
        self.second = torch.zeros_like(self.actions)
        self.steps = torch.zeros(actions.shape[0], dtype=actions.dtype)  # [K]

    def ascend(self, gradient: Tensor, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        """One Adam step up `gradient` [K, *S] (the gradient of what each member maximises)."""
        beta1, beta2 = betas
        self.steps += 1
        self.first.mul_(beta1).add_(gradient, alpha=1 - beta1)
        self.second.mul_(beta2).addcmul_(gradient, gradient, value=1 - beta2)
        shape = (-1, *[1] * (self.actions.dim() - 1))
        first = self.first / (1 - beta1 ** self.steps.view(shape))
        second = self.second / (1 - beta2 ** self.steps.view(shape))
        stepped = self.actions + self.learning_rate * first / (second.sqrt() + eps)
        self.actions = torch.maximum(torch.minimum(stepped, self.high), self.low)

    def replace(self, members: Tensor, actions: Tensor) -> None:
        """Re-initialise `members` [k] (indices) at `actions` [k, *S], with fresh Adam state."""
        self.actions[members] = actions
        self.first[members] = 0
        self.second[members] = 0
        self.steps[members] = 0


class AdversarialRewardNet(nn.Module):
    """Table B.1's adversarial nn reward model: u_D (m·3) → FC 128 ReLU and u_A (n·2) → FC 128 ReLU,
    concatenated → FC 512 ReLU → per reward FC 128 ReLU → FC 1; predicts (r̂_D, r̂_A) / scale.

    The extracted table is garbled; this is our reading of its two input towers, shared trunk and
    two heads."""

    def __init__(self, drones: int, lumberjacks: int, scale: float) -> None:
        super().__init__()
        self.defender = mlp([3 * drones, 128], final_activation=True)
        self.attacker = mlp([2 * lumberjacks, 128], final_activation=True)
        self.trunk = mlp([256, 512], final_activation=True)
        self.heads = nn.ModuleList(mlp([512, 128, 1], final_activation=False) for _ in range(2))
        self.scale = scale

    def forward(self, u_defender: Tensor, u_attacker: Tensor) -> Tensor:
        """[B, m, 3], [B, n, 2] -> [B, 2] (r̂_D, r̂_A)."""
        hidden = torch.cat(
            (self.defender(u_defender.flatten(1).float()), self.attacker(u_attacker.flatten(1).float())), -1
        )
        trunk = self.trunk(hidden)
        return torch.cat([head(trunk) for head in self.heads], dim=-1).to(u_defender.dtype) * self.scale


# --- the solver ----------------------------------------------------------------------------------


@dataclass
class CoverageDeepFPTimings:
    """Seconds per part of an iteration."""

    play: float = 0.0
    defender: float = 0.0
    attacker: float = 0.0
    model: float = 0.0
    evaluation: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class CoverageEvaluation:
    iteration: int
    elapsed_s: float
    metrics: dict[str, float] = field(default_factory=dict)


class CoverageDeepFP:
    """DeepFP (§7.2.6) on `AdversarialCoverageGame`: a `Solver`; one `step()` is one FP iteration."""

    done = False

    def __init__(
        self, game: AdversarialCoverageGame, config: CoverageDeepFPConfig, should_stop: StopCheck = None
    ) -> None:
        self.game, self.config, self.should_stop = game, config, should_stop
        self.params = game.params
        self.mu = game.params.intrinsic_weight if config.intrinsic_weight is None else config.intrinsic_weight
        bins = config.intrinsic_bins
        self.intrinsic_forest = game.forest if bins is None else game.forest.coarsened(bins)
        self.generator = torch.Generator().manual_seed(config.seed)
        shapes = game.info.action_shapes
        self.memory = BeliefMemory(config.capacity, shapes)
        self._chop = torch.zeros(config.capacity, game.lumberjacks, dtype=torch.float64)
        """[E, n] the stored lumberjacks' chop values, aligned with the memory's ring buffer"""
        self._stores = 0
        self.iteration = 0
        self.timings = CoverageDeepFPTimings()
        self.history: list[CoverageEvaluation] = []
        self._started = time.monotonic()
        self._values = {Player.DEFENDER: math.nan, Player.ATTACKER: math.nan}
        self.networks: dict[Player, BestResponseNet] = {}
        self.optimizers: dict[Player, torch.optim.Optimizer] = {}
        self.populations: dict[Player, Population] = {}
        self.played = {Player.DEFENDER: 0, Player.ATTACKER: 0}
        self.model: AdversarialRewardNet | None = None
        self.model_error = math.nan
        # networks initialised from the seed without moving torch's global generator
        with torch.random.fork_rng():
            torch.manual_seed(config.seed)
            for player in Player:
                if config.best_response == "brnet":
                    codec: DroneCodec | LumberjackCodec = (
                        DroneCodec(game.drones)
                        if player is Player.DEFENDER
                        else LumberjackCodec(game.lumberjacks)
                    )
                    net = BestResponseNet(codec, config.noise_dim, (config.hidden,))
                    self.networks[player] = net
                    self.optimizers[player] = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
                else:
                    low, high = self._box(player)
                    initial = game.sample_actions(player, config.population, self.generator)  # [K, *S]
                    self.populations[player] = Population(initial, low, high, config.learning_rate)
            if config.reward_model == "nn":
                self.model = AdversarialRewardNet(game.drones, game.lumberjacks, self._reward_scale())
                self.model_optimizer = torch.optim.Adam(
                    self.model.parameters(), lr=config.model_learning_rate
                )

    # --- rewards ---------------------------------------------------------------------------------

    def _box(self, player: Player) -> tuple[Tensor, Tensor]:
        if player is Player.DEFENDER:
            return (
                torch.tensor([-1.0, -1.0, 0.0], dtype=torch.float64),
                torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64),
            )
        return torch.tensor(-1.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64)

    def _reward_scale(self) -> float:
        """n × the largest chop value on a coarse grid: the nn model predicts rewards in these units."""
        values = chop_values(square_grid(50), self.game.forest, self.params)
        return max(float(values.max()), 1e-6) * self.game.lumberjacks

    def _true_rewards(self, u_defender: Tensor, u_attacker: Tensor, values: Tensor | None = None) -> Tensor:
        """The framework's (r_D, r_A) [..., 2] for broadcasting [..., m, 3], [..., n, 2]; `values`
        [..., n], the lumberjacks' chop values, when they are known."""
        if values is None:
            values = chop_values(u_attacker, self.game.forest, self.params)  # [..., n]
        r_attacker = attacker_rewards(u_defender, u_attacker, values, self.params)
        return torch.stack((-r_attacker, r_attacker), dim=-1)

    def _rewards(self, u_defender: Tensor, u_attacker: Tensor, values: Tensor | None = None) -> Tensor:
        """(r̂_D, r̂_A) [..., 2] from the reward model, for broadcasting action batches."""
        if self.model is None:
            return self._true_rewards(u_defender, u_attacker, values)
        batch = torch.broadcast_shapes(u_defender.shape[:-2], u_attacker.shape[:-2])
        flat_d = u_defender.expand(*batch, *u_defender.shape[-2:]).reshape(-1, *u_defender.shape[-2:])
        flat_a = u_attacker.expand(*batch, *u_attacker.shape[-2:]).reshape(-1, *u_attacker.shape[-2:])
        return self.model(flat_d, flat_a).reshape(*batch, 2)

    def _objective(self, player: Player, own: Tensor, index: Tensor, batched: bool) -> Tensor:
        """What `player` maximises against the opponent's stored games `index` [N]: r_A for the
        attacker, r_D + μ r_D,1p for the defender. `own` is [N, *S] played game by game, or, when
        `batched`, [K, *S] members each against all N: -> [N] or [K, N]."""
        opponent = self.memory.actions[int(player.opponent)][index].double()  # [N, *S_opp]
        values = self._chop[index] if player is Player.DEFENDER else None  # [N, n]: stored lumberjacks
        if batched:
            own, opponent = own[:, None], opponent[None]
            values = None if values is None else values[None]
        if player is Player.DEFENDER:
            reward = self._rewards(own, opponent, values)[..., 0]
        else:
            reward = self._rewards(opponent, own)[..., 1]
        if player is Player.DEFENDER and self.mu:
            reward = reward + self.mu * surveillance_reward(own, self.intrinsic_forest, self.params)
        return reward

    def _draw(self, count: int) -> Tensor:
        """[count] random stored games (either player's belief: the games hold both actions)."""
        return self.memory.draw(count, self.generator)

    # --- one iteration -----------------------------------------------------------------------------

    def step(self) -> dict[str, float]:
        started = time.perf_counter()
        u_defender, u_attacker = self._play(Player.DEFENDER), self._play(Player.ATTACKER)
        with torch.no_grad():
            r_defender, r_attacker = self.game.reward(u_defender[None], u_attacker[None])
        stored = u_attacker.float()
        self._chop[self._stores % self.config.capacity] = chop_values(
            stored.double(), self.game.forest, self.params
        )
        self._stores += 1
        self.memory.store(u_defender.float(), stored, torch.stack((r_defender[0], r_attacker[0])))
        self.iteration += 1
        self.timings.play += time.perf_counter() - started
        if self.model is not None:
            started = time.perf_counter()
            self._train_model()
            self.timings.model += time.perf_counter() - started
        for player in Player:
            started = time.perf_counter()
            if self.networks:
                self._improve_network(player)
            else:
                self._improve_population(player)
            elapsed = time.perf_counter() - started
            if player is Player.DEFENDER:
                self.timings.defender += elapsed
            else:
                self.timings.attacker += elapsed
        metrics = {
            "iteration": float(self.iteration),
            "reward_defender": float(r_defender[0]),
            "reward_attacker": float(r_attacker[0]),
            "defender_br_value": self._values[Player.DEFENDER],
            "attacker_br_value": self._values[Player.ATTACKER],
        }
        if self.model is not None:
            metrics["model_error"] = self.model_error
        every = self.config.evaluate_every
        if every and (self.iteration % every == 0 or self.iteration == self.config.iterations):
            self.evaluate()
        if self.history:
            metrics.update(self.history[-1].metrics)
        return metrics

    def _play(self, player: Player) -> Tensor:
        """The action `player` plays this iteration [*S] (float64)."""
        if self.networks:
            with torch.no_grad():
                return self.networks[player].sample(1, self.generator)[0].double()
        return self.populations[player].actions[self.played[player]].clone()

    def _improve_network(self, player: Player) -> None:
        net, optimizer = self.networks[player], self.optimizers[player]
        value = math.nan
        for _ in range(self.config.inner_steps):
            index = self._draw(self.config.batch)  # [B] stored games
            own = net.sample(self.config.batch, self.generator).double()  # [B, *S]
            objective = self._objective(player, own, index, batched=False).mean()
            optimizer.zero_grad(set_to_none=True)
            (-objective).backward()
            optimizer.step()
            value = float(objective.detach())
        if self.config.inner_steps == 0:
            with torch.no_grad():
                own = net.sample(self.config.batch, self.generator).double()
                value = float(
                    self._objective(player, own, self._draw(self.config.batch), batched=False).mean()
                )
        self._values[player] = value

    def _improve_population(self, player: Player) -> None:
        population = self.populations[player]
        for _ in range(self.config.inner_steps):
            index = self._draw(self.config.batch)  # [B] stored games, the same for every member
            own = population.actions.clone().requires_grad_(True)  # [K, *S]
            objective = self._objective(player, own, index, batched=True).mean(-1)  # [K]
            (gradient,) = torch.autograd.grad(objective.sum(), own)
            population.ascend(gradient)
        # rank against the belief, play the best, re-initialise the bottom half
        with torch.no_grad():
            values = self._objective(player, population.actions, self._ranking_sample(), batched=True)
            values = values.mean(-1)  # [K]
        order = torch.argsort(values, descending=True)
        self.played[player] = int(order[0])
        self._values[player] = float(values[order[0]])
        keep = math.ceil(population.actions.shape[0] / 2)
        if population.actions.shape[0] > keep:
            fresh = order[keep:]
            population.replace(fresh, self.game.sample_actions(player, len(fresh), self.generator))

    def _ranking_sample(self) -> Tensor:
        """[N] every stored game, or `rank_samples` random ones when the memory holds more."""
        if self.memory.size <= self.config.rank_samples:
            return torch.arange(self.memory.size)
        return self._draw(self.config.rank_samples)

    # --- the learned reward model ---------------------------------------------------------------------

    def _model_step(self, u_defender: Tensor, u_attacker: Tensor, rewards: Tensor) -> None:
        assert self.model is not None
        predicted = self.model(u_defender, u_attacker)  # [B, 2]
        loss = ((predicted - rewards) / self.model.scale).square().sum(-1).mean() / 2
        self.model_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.model_optimizer.step()
        error = float((predicted.detach() - rewards).square().mean())
        self.model_error = error if math.isnan(self.model_error) else 0.95 * self.model_error + 0.05 * error

    def _train_model(self) -> None:
        """Pre-train on uniformly random games before the first iteration, then `model_steps` steps on
        games drawn from the memory (the played pairs, labelled by their true rewards)."""
        batch = self.config.model_batch
        if self.iteration == 1:
            for _ in range(self.config.model_pretrain_steps):
                u_defender = self.game.sample_actions(Player.DEFENDER, batch, self.generator)
                u_attacker = self.game.sample_actions(Player.ATTACKER, batch, self.generator)
                with torch.no_grad():
                    rewards = self._true_rewards(u_defender, u_attacker)
                self._model_step(u_defender, u_attacker, rewards)
        for _ in range(self.config.model_steps):
            index = self.memory.draw(batch, self.generator)
            self._model_step(
                self.memory.actions[0][index].double(),
                self.memory.actions[1][index].double(),
                self.memory.rewards[index].double(),
            )

    # --- results ----------------------------------------------------------------------------------

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        """The beliefs: (defender memory [S, m, 3], attacker memory [S, n, 2]), equally likely, float64."""
        if self.memory.size == 0:
            raise ValueError("no iteration has run yet")
        return (
            MixedStrategy(self.memory.belief(Player.DEFENDER).double()),
            MixedStrategy(self.memory.belief(Player.ATTACKER).double()),
        )

    def evaluate(self) -> dict[str, float]:
        """The grid exploitability of the defender's belief (thinned to `eval_samples`), kept apart in
        the timings and recorded in `history`."""
        started = time.perf_counter()
        defender, _ = self.strategy()
        response = exploitability(
            self.game,
            thin(defender.samples, self.config.eval_samples),
            "grid",
            should_stop=self.should_stop,
            bins=self.config.eval_bins,
        )
        metrics = {"exploitability": response.total}
        self.timings.evaluation += time.perf_counter() - started
        self.history.append(CoverageEvaluation(self.iteration, time.monotonic() - self._started, metrics))
        return metrics


def coverage_deepfp_solver(
    game: AdversarialCoverageGame, config: CoverageDeepFPConfig | None = None, should_stop: StopCheck = None
) -> Solver:
    """DeepFP (§7.2.6) for `game`; drive it with `engine.solvers.base.run` for `config.iterations`."""
    return CoverageDeepFP(game, config or CoverageDeepFPConfig(), should_stop)
