"""DeepFP on adversarial coverage (SPEC §3, dissertation §7.3.2: Tables 7.2 and 7.3).

Usage: python bench/coverage_adversarial.py [table72|table73|service ...] [--iterations I] [--inner S]
       [--forests l_clusters,two_patches] [--sizes 1,2,4] [--seeds 0]

- table72: m = n ∈ --sizes, diff+brnet, diff+pop4, nn+brnet (and a uniformly random defender).
- table73: m = n = 2, brnet, pop1, pop2, pop4, pop6.
- service: m = n = 2 at the service's default budget (`CoverageDeepFPConfig.service()`), timed.

Every strategy is the defender's whole memory; ε_D is scored by `coverage_exploitability` on it
(≤ 500 samples): the grid (100 × 100 centres, refined) and, beside it, the thesis's number (best of
30 gradient-ascent restarts on the framework's reward). The forests are `engine.coverage.forests`'
(family seed 0, 200 × 200 bins, 50,000 trees); the thesis's forests are unpublished, so only the
order of the variants compares, not the values. Runs use one torch thread (one worker per core).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.coverage.deepfp import CoverageDeepFP, CoverageDeepFPConfig, coverage_deepfp_solver
from engine.coverage.exploitability import exploitability
from engine.coverage.field import CoverageForest
from engine.coverage.forests import coverage_forest
from engine.coverage.game import AdversarialCoverageGame
from engine.game import Player
from engine.solvers.base import Budget, run

THESIS_72 = {
    "diff+brnet": (209.78, 399.95, 559.36),
    "nn+brnet": (203.92, 323.00, 787.53),
    "diff+pop4": (116.41, 141.09, 141.54),
}
"""Table 7.2: ε_D for m = n = 1, 2, 4 (means over the thesis's forests)"""
THESIS_73 = {"brnet": 399.95, "pop1": 348.95, "pop2": 189.81, "pop4": 141.09, "pop6": 127.92}
"""Table 7.3: ε_D for m = n = 2"""
VARIANTS: dict[str, dict[str, Any]] = {
    "diff+brnet": {"best_response": "brnet"},
    "diff+pop4": {"best_response": "pop", "population": 4},
    "nn+brnet": {"best_response": "brnet", "reward_model": "nn"},
    "brnet": {"best_response": "brnet"},
    "pop1": {"best_response": "pop", "population": 1},
    "pop2": {"best_response": "pop", "population": 2},
    "pop4": {"best_response": "pop", "population": 4},
    "pop6": {"best_response": "pop", "population": 6},
}


def score(game: AdversarialCoverageGame, defender: torch.Tensor) -> tuple[float, float, float]:
    """(grid ε_D, gradient-restart ε_D, seconds) of defender samples [S, m, 3]."""
    started = time.perf_counter()
    response = exploitability(game, defender, method="both")
    assert response.grid_total is not None and response.gradient_total is not None
    return response.grid_total, response.gradient_total, time.perf_counter() - started


def solve(forest: CoverageForest, m: int, config: CoverageDeepFPConfig) -> dict[str, float]:
    game = AdversarialCoverageGame(forest, m, m)
    solver = coverage_deepfp_solver(game, config)
    assert isinstance(solver, CoverageDeepFP)
    started = time.perf_counter()
    run(solver, Budget(max_iterations=config.iterations))
    seconds = time.perf_counter() - started - solver.timings.evaluation
    grid, gradient, scoring = score(game, solver.strategy()[0].samples)
    return {"grid": grid, "gradient": gradient, "seconds": seconds, "scoring": scoring}


def random_defender(forest: CoverageForest, m: int, samples: int = 500) -> dict[str, float]:
    game = AdversarialCoverageGame(forest, m, m)
    uniform = game.sample_actions(Player.DEFENDER, samples, torch.Generator().manual_seed(0))
    grid, gradient, scoring = score(game, uniform)
    return {"grid": grid, "gradient": gradient, "seconds": 0.0, "scoring": scoring}


def mean_row(results: list[dict[str, float]]) -> str:
    grid = statistics.mean(r["grid"] for r in results)
    gradient = statistics.mean(r["gradient"] for r in results)
    seconds = statistics.mean(r["seconds"] for r in results)
    return f"{grid:.1f} / {gradient:.1f} ({seconds:.0f} s)"


def table(
    title: str,
    variants: list[str],
    sizes: tuple[int, ...],
    forests: dict[str, CoverageForest],
    seeds: tuple[int, ...],
    budget: dict[str, Any],
    thesis: dict[str, tuple[float, ...]],
) -> None:
    print(f"## {title}: ε_D grid / gradient-restarts (s of play), mean over {len(forests)} forest(s)")
    print(
        f"budget: {budget['iterations']} iterations × {budget['inner_steps']} inner steps, "
        f"lr {budget['learning_rate']}, seeds {seeds}"
    )
    print("| variant | " + " | ".join(f"m = n = {m}" for m in sizes) + " | thesis |")
    print("|---|" + "---|" * (len(sizes) + 1))
    rows = ["random", *variants]
    for variant in rows:
        cells = []
        for m in sizes:
            results = []
            for forest in forests.values():
                if variant == "random":
                    results.append(random_defender(forest, m))
                    continue
                for seed in seeds:
                    config = CoverageDeepFPConfig(**budget, **VARIANTS[variant], seed=seed, evaluate_every=0)
                    out = solve(forest, m, config)
                    print(f"  {variant} m={m} seed={seed}: {out}", file=sys.stderr, flush=True)
                    results.append(out)
            cells.append(mean_row(results))
        reference = " / ".join(f"{value:.1f}" for value in thesis.get(variant, ()))
        print(f"| {variant} | " + " | ".join(cells) + f" | {reference or '-'} |", flush=True)


def service(forests: dict[str, CoverageForest]) -> None:
    config = CoverageDeepFPConfig.service()
    print(
        f"## service default, m = n = 2: {config.iterations} iterations × {config.inner_steps} inner steps, "
        f"pop{config.population}, {config.reward_model}"
    )
    print("| forest | s of play | s evaluating (every 50) | ε_D grid | ε_D gradient | random ε_D grid |")
    print("|---|---|---|---|---|---|")
    for name, forest in forests.items():
        game = AdversarialCoverageGame(forest, 2, 2)
        solver = coverage_deepfp_solver(game, config)
        assert isinstance(solver, CoverageDeepFP)
        started = time.perf_counter()
        result = run(solver, Budget(max_iterations=config.iterations))
        elapsed = time.perf_counter() - started
        grid, gradient, _ = score(game, solver.strategy()[0].samples)
        curve = " → ".join(f"{point.metrics['exploitability']:.0f}" for point in solver.history)
        print(
            f"| {name} | {elapsed - solver.timings.evaluation:.0f} | {solver.timings.evaluation:.0f} "
            f"| {grid:.1f} | {gradient:.1f} | {random_defender(forest, 2)['grid']:.1f} |",
            flush=True,
        )
        print(f"  {name}: {result.iterations} iterations; ε_D (200 samples) {curve}; {solver.timings}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", default=["table72", "table73", "service"])
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--inner", type=int, default=30)
    parser.add_argument("--lr", type=float, default=3e-3, help="the thesis's 0.001 is for 1000 × 100 steps")
    parser.add_argument("--forests", default="l_clusters")
    parser.add_argument("--sizes", default="1,2,4")
    parser.add_argument("--seeds", default="0")
    args = parser.parse_args()
    torch.set_num_threads(1)
    forests = {name: coverage_forest(name) for name in args.forests.split(",")}
    seeds = tuple(int(seed) for seed in args.seeds.split(","))
    budget: dict[str, Any] = {
        "iterations": args.iterations,
        "inner_steps": args.inner,
        "learning_rate": args.lr,
    }
    for part in args.parts:
        if part == "table72":
            sizes = tuple(int(size) for size in args.sizes.split(","))
            variants = ["diff+brnet", "diff+pop4", "nn+brnet"]
            table("Table 7.2", variants, sizes, forests, seeds, budget, THESIS_72)
        elif part == "table73":
            variants = ["brnet", "pop1", "pop2", "pop4", "pop6"]
            table(
                "Table 7.3", variants, (2,), forests, seeds, budget, {k: (v,) for k, v in THESIS_73.items()}
            )
        elif part == "service":
            service(forests)
        else:
            raise SystemExit(f"unknown part {part!r}")


if __name__ == "__main__":
    main()
