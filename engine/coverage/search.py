"""Placement search for areal surveillance (dissertation §7.2.5, Algorithm 4; SPEC §3): m drones
maximise r_D,1p.

- gen: the genetic algorithm of Algorithm 4. Each iteration sorts the population of K by fitness
  (the exact reward), keeps the top K/3, pairs them with a shuffled copy of themselves and swaps
  each resource (drone) between the two with probability 0.5, two children per pair; the 2K/3
  children replace the bottom 2K/3, and only they are mutated, by U[-0.1, 0.1] per coordinate,
  then clamped into [-1, 1]² × [0, 1]. The fittest placement ever evaluated is the answer.
- ga: projected gradient ascent from `restarts` random placements at once (Adam, `learning_rate`:
  the thesis names no optimiser for ga; Adam is what it uses everywhere else, and its steps do
  not depend on the reward's scale, which grows with the forest's tree count).
- agen: gen with Algorithm 4's line 11, `gradient_steps` ascent steps on every member (elites
  included) after mutation, each iteration.

The gradients come from `diff` (the framework: the coverage gradient theorem, exact up to the
discretisation), or from an `nn` / `gnn` reward model (`engine.coverage.models`), trained first inside
the solver's own steps. Whatever climbs, rewards reported and compared are the framework's:
`reward` is the best exact reward of any placement evaluated so far ("maximum reward achieved",
Table 7.1), so it never decreases, and `strategy()` returns that placement.

Searches run in `search_dtype` (float32 by default, twice as fast as float64 on CPU); a
placement that may beat the best is re-evaluated in float64 before it is kept, so `reward` is
the float64 framework reward of the placement returned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal, Protocol

import torch
from torch import Tensor

from engine.coverage.game import SurveillanceGame, clamp_drones, sample_drones
from engine.coverage.models import LearnedReward, RewardModelKind, RewardModelTrainer, reward_model
from engine.game import MixedStrategy
from engine.solvers.base import Solver


@dataclass(frozen=True)
class SurveillanceConfig:
    """Hyperparameters of the surveillance searches; the defaults are SPEC §3's (thesis scale: hours
    on CPU at m = 8; `service_config` gives budgets that fit minutes)."""

    iterations: int = 1000
    """gen / agen: generations (Algorithm 4's max_itr); ga: ascent steps"""
    population: int = 6
    """K, a multiple of 3: the top K/3 survive, the 2K/3 children replace the rest"""
    crossover_probability: float = 0.5
    """each drone of a pair of elites swaps with this probability"""
    mutation_scale: float = 0.1
    """children move by U[-scale, scale] per coordinate"""
    gradient_steps: int = 100
    """agen: ascent steps per member per generation"""
    learning_rate: float = 0.01
    """Adam step of ga and of agen's inner loop"""
    restarts: int = 6
    """ga: independent ascents from random placements, climbed together in one batch (the thesis
    gives no number; K = 6 lets ga evaluate as many placements per iteration as gen)"""
    reward_model_iterations: int = 100_000
    """nn / gnn: Adam steps fitting the reward model (Appendix B.1.1)"""
    reward_model_samples: int = 20_000
    """nn / gnn: random placements labelled by the framework reward to fit it on"""
    reward_model_batch: int = 64
    """nn / gnn: minibatch of the fit"""
    reward_model_learning_rate: float = 0.01
    """nn / gnn: Adam learning rate of the fit"""
    search_dtype: Literal["float32", "float64"] = "float32"
    """precision of fitness evaluations and gradient steps (kept placements are re-scored in float64)"""
    screen: int = 0
    """start from the best of this many uniform placements instead of the first ones drawn (0: as
    Algorithm 4). Local moves never reach a far tree cluster, so without a screen a search can end
    below the best of as many random placements (BENCHMARKS.md, "a forest the searches never saw")"""
    seed: int = 0
    """seeds initial placements, crossover, mutation and the reward models' data and weights"""

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError("iterations must be at least 1")
        if self.population < 3 or self.population % 3:
            raise ValueError("population must be a positive multiple of 3")
        if self.restarts < 1 or self.gradient_steps < 0:
            raise ValueError("restarts must be at least 1 and gradient_steps at least 0")
        if self.screen < 0:
            raise ValueError("screen must be at least 0")
        if not 0 <= self.crossover_probability <= 1:
            raise ValueError("crossover_probability must be in [0, 1]")

    @property
    def dtype(self) -> torch.dtype:
        return torch.float32 if self.search_dtype == "float32" else torch.float64


class Climbable(Protocol):
    """A differentiable reward that gradient steps climb: [B, m, 3] -> [B]."""

    exact: bool
    """True when its values are the framework reward itself"""

    def __call__(self, drones: Tensor) -> Tensor: ...


class FrameworkReward:
    """diff: the framework's reward, differentiable by the coverage gradient theorem."""

    exact = True

    def __init__(self, game: SurveillanceGame) -> None:
        self.game = game

    def __call__(self, drones: Tensor) -> Tensor:
        return self.game.coverage(drones)


class Incumbent:
    """The best placement evaluated so far and its float64 framework reward."""

    def __init__(self, game: SurveillanceGame) -> None:
        self.game = game
        self.placement: Tensor | None = None  # [1, m, 3] float64
        self.reward = -math.inf

    def offer(self, candidates: Tensor, rewards: Tensor) -> None:
        """candidates [B, m, 3] with their framework rewards [B] in any precision."""
        best = int(torch.argmax(rewards))
        slack = 1e-5 * max(abs(self.reward), 1.0)  # float32 rounding of the sums of masses
        if float(rewards[best]) <= self.reward - slack:
            return
        placement = candidates[best : best + 1].detach().to(torch.float64)
        with torch.no_grad():
            reward = float(self.game.coverage(placement)[0])
        if reward > self.reward:
            self.placement, self.reward = placement, reward


def crossover(elites: Tensor, probability: float, generator: torch.Generator) -> Tensor:
    """Algorithm 4, lines 6–8: elites [E, m, 3] and a shuffled copy swap each drone with `probability`,
    two children per pair -> [2E, m, 3]."""
    shuffled = elites[torch.randperm(len(elites), generator=generator)]
    swap = (torch.rand(elites.shape[:2], generator=generator) < probability)[..., None]  # [E, m, 1]
    return torch.cat([torch.where(swap, shuffled, elites), torch.where(swap, elites, shuffled)])


def mutate(children: Tensor, scale: float, generator: torch.Generator) -> Tensor:
    """Algorithm 4, line 10: U[-scale, scale] per coordinate, clamped into bounds."""
    noise = torch.rand(children.shape, generator=generator, dtype=children.dtype) * (2 * scale) - scale
    return clamp_drones(children + noise)


def ascend(drones: Tensor, reward: Climbable, steps: int, learning_rate: float) -> Tensor:
    """`steps` projected Adam ascent steps on each placement of drones [B, m, 3] (independent: Adam is
    per coordinate and each reward depends on its own row)."""
    point = drones.detach().clone().requires_grad_(True)
    optimizer = torch.optim.Adam([point], lr=learning_rate, maximize=True)
    for _ in range(steps):
        optimizer.zero_grad()
        reward(point).sum().backward()
        optimizer.step()
        with torch.no_grad():
            point.copy_(clamp_drones(point))
    return point.detach()


class SurveillanceSearch:
    """What every surveillance search shares: the reward-model phase, the incumbent, the metrics.
    A `Solver`: one `step()` is one iteration (or one chunk of the reward model's fit)."""

    def __init__(self, game: SurveillanceGame, config: SurveillanceConfig, climb: Climbable | None) -> None:
        self.game, self.config, self.climb = game, config, climb
        self.generator = torch.Generator().manual_seed(config.seed)
        self.incumbent = Incumbent(game)
        self.iteration = 0
        self.trainer = climb.trainer if isinstance(climb, LearnedReward) else None
        training = 0 if self.trainer is None or self.trainer.done else self.trainer.total_steps
        self.total_steps = training + config.iterations
        """`step()` calls from start to `done`: the reward model's fit (if untrained), then the
        iterations; `run(solver, Budget(solver.total_steps))` reports progress over both"""

    @property
    def done(self) -> bool:
        return self.iteration >= self.config.iterations

    def initial_placements(self, count: int) -> Tensor:
        """[count, m, 3] starting placements: uniform, or the best `count` of `config.screen` uniform ones."""
        drawn = sample_drones(max(count, self.config.screen), self.game.drones, self.generator)
        if drawn.shape[0] > count:
            drawn = drawn[self.exact_rewards(drawn).topk(count).indices]
        return drawn.to(self.config.dtype)

    def exact_rewards(self, drones: Tensor) -> Tensor:
        """[B, m, 3] -> [B] the framework reward in the search precision."""
        with torch.no_grad():
            return self.game.coverage(drones)

    def step(self) -> dict[str, float]:
        if self.trainer is not None and not self.trainer.done:
            return {"reward": self.incumbent.reward, "iteration": 0.0, **self.trainer.step()}
        metrics = self._iterate()
        self.iteration += 1
        return {"reward": self.incumbent.reward, "iteration": float(self.iteration), **metrics}

    def _iterate(self) -> dict[str, float]:
        raise NotImplementedError

    def strategy(self) -> tuple[MixedStrategy, MixedStrategy]:
        assert self.incumbent.placement is not None  # set by the constructors' first evaluation
        return MixedStrategy(self.incumbent.placement), MixedStrategy(torch.zeros(1, 0, dtype=torch.float64))


class GeneticSearch(SurveillanceSearch):
    """gen (climb=None) and agen (climb given): Algorithm 4."""

    def __init__(
        self, game: SurveillanceGame, config: SurveillanceConfig, climb: Climbable | None = None
    ) -> None:
        super().__init__(game, config, climb)
        self.population = self.initial_placements(config.population)
        self.fitness = self.exact_rewards(self.population)  # [K]
        self.incumbent.offer(self.population, self.fitness)

    @property
    def elites(self) -> int:
        return self.config.population // 3

    def _iterate(self) -> dict[str, float]:
        order = torch.argsort(self.fitness, descending=True)
        elites = self.population[order[: self.elites]]  # [K/3, m, 3]
        children = crossover(elites, self.config.crossover_probability, self.generator)  # [2K/3, m, 3]
        children = mutate(children, self.config.mutation_scale, self.generator)
        self.population = torch.cat([elites, children])
        if self.climb is None:  # gen: the elites' fitness is known
            self.fitness = torch.cat([self.fitness[order[: self.elites]], self.exact_rewards(children)])
        else:  # agen: every member climbs, then all are scored
            self.population = ascend(
                self.population, self.climb, self.config.gradient_steps, self.config.learning_rate
            )
            self.fitness = self.exact_rewards(self.population)
        self.incumbent.offer(self.population, self.fitness)
        return {"population_best": float(self.fitness.max()), "population_mean": float(self.fitness.mean())}


class GradientAscent(SurveillanceSearch):
    """ga: `restarts` projected Adam ascents, one step of all of them per iteration."""

    def __init__(self, game: SurveillanceGame, config: SurveillanceConfig, climb: Climbable) -> None:
        super().__init__(game, config, climb)
        start = self.initial_placements(config.restarts)
        self.point = start.requires_grad_(True)  # [R, m, 3]
        self.optimizer = torch.optim.Adam([self.point], lr=config.learning_rate, maximize=True)
        self.incumbent.offer(start, self.exact_rewards(start))
        self.ascent = climb

    def _iterate(self) -> dict[str, float]:
        self.optimizer.zero_grad()
        climbed = self.ascent(self.point)  # [R]
        if self.ascent.exact:  # diff: the pre-step rewards come with the gradient
            self.incumbent.offer(self.point.detach(), climbed.detach())
        climbed.sum().backward()
        self.optimizer.step()
        with torch.no_grad():
            self.point.copy_(clamp_drones(self.point))
        current = self.point.detach()
        if not self.ascent.exact or self.iteration + 1 == self.config.iterations:
            scored = self.exact_rewards(current)
            self.incumbent.offer(current, scored)
        else:
            scored = climbed.detach()
        return {"population_best": float(scored.max()), "climbed_mean": float(climbed.detach().mean())}


def learned_reward(
    game: SurveillanceGame, kind: RewardModelKind, config: SurveillanceConfig
) -> LearnedReward:
    """An untrained nn / gnn reward model for `game`, fitted inside the first steps of its solver."""
    with torch.random.fork_rng(devices=[]):  # seeded weights, the global generator left as it was
        torch.manual_seed(config.seed)
        model = reward_model(kind, game.drones)
    generator = torch.Generator().manual_seed(config.seed + 1)
    trainer = RewardModelTrainer(
        game,
        model,
        iterations=config.reward_model_iterations,
        samples=config.reward_model_samples,
        batch=config.reward_model_batch,
        learning_rate=config.reward_model_learning_rate,
        generator=generator,
        dtype=config.dtype,
    )
    return LearnedReward(trainer)


def _climb(source: str) -> Callable[[SurveillanceGame, SurveillanceConfig], Climbable]:
    if source == "diff":
        return lambda game, config: FrameworkReward(game)
    kind: RewardModelKind = "nn" if source == "nn" else "gnn"
    return lambda game, config: learned_reward(game, kind, config)


SurveillanceFactory = Callable[[SurveillanceGame, SurveillanceConfig], SurveillanceSearch]


def _factory(search: str, source: str | None) -> SurveillanceFactory:
    def build(game: SurveillanceGame, config: SurveillanceConfig) -> SurveillanceSearch:
        climb = None if source is None else _climb(source)(game, config)
        if search == "ga":
            assert climb is not None
            return GradientAscent(game, config, climb)
        return GeneticSearch(game, config, climb)

    return build


SURVEILLANCE_ALGORITHMS: dict[str, SurveillanceFactory] = {
    "gen": _factory("gen", None),
    "ga-diff": _factory("ga", "diff"),
    "agen-diff": _factory("agen", "diff"),
    "ga-nn": _factory("ga", "nn"),
    "ga-gnn": _factory("ga", "gnn"),
    "agen-nn": _factory("agen", "nn"),
    "agen-gnn": _factory("agen", "gnn"),
}
"""Table 7.1's seven algorithms by name: (game, config) -> a `Solver` for `run()`"""


def _is_solver(search: SurveillanceSearch) -> Solver:
    return search  # mypy checks that a search is a `Solver`


_SERVICE_MODELS = {"reward_model_iterations": 5000, "reward_model_samples": 4096}
_SERVICE_AGEN = {"iterations": 40, "gradient_steps": 25}
_SERVICE_SCREEN = {"screen": 4096}
SERVICE_OVERRIDES: dict[str, dict[str, int]] = {
    "gen": _SERVICE_SCREEN,
    "ga-diff": _SERVICE_SCREEN,
    "agen-diff": {**_SERVICE_AGEN, **_SERVICE_SCREEN},
    "ga-nn": {**_SERVICE_MODELS, **_SERVICE_SCREEN},
    "ga-gnn": {**_SERVICE_MODELS, **_SERVICE_SCREEN},
    "agen-nn": {**_SERVICE_AGEN, **_SERVICE_MODELS, **_SERVICE_SCREEN},
    "agen-gnn": {**_SERVICE_AGEN, **_SERVICE_MODELS, **_SERVICE_SCREEN},
}
"""the service's default budgets where SPEC's would take far too long on CPU: gen and ga-diff keep
SPEC's 1000 iterations; agen runs 40 generations of 25 ascent steps (SPEC: 1000 of 100); the
reward models fit 5000 steps on 4096 placements (SPEC: 100,000 steps); every search starts from
the best of 4096 uniform placements (one batched reward call). Each solve then takes
about two minutes or less at m = 8 on 200 × 200 bins on one CPU thread (BENCHMARKS.md, "Areal
surveillance"), against the issue's five."""


def service_config(algorithm: str, **overrides: object) -> SurveillanceConfig:
    """The service's default configuration of `algorithm`, with the caller's overrides on top."""
    if algorithm not in SURVEILLANCE_ALGORITHMS:
        raise KeyError(f"unknown surveillance algorithm {algorithm!r}")
    return replace(SurveillanceConfig(), **{**SERVICE_OVERRIDES[algorithm], **overrides})  # type: ignore[arg-type]
