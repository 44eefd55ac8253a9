"""DeepFP benchmarks on the forest game (issue 4; the thesis's Table 6.1–6.3 and Fig. 6.4).

Usage: python bench/deepfp.py [single|multi|memory|timing|models ...] [--seconds S] [--samples N]

- single: m = n = 1 on F1–F4, DeepFP with its default budget next to DLP; both strategies scored by
  the same exact evaluator on the same number of samples; prints ε_D against wall time too.
- multi:  m = n ∈ {2, 3, 4, 8} on F1 and F3: DeepFP against the best of 20 random ring strategies.
- memory: F1, m = n = 1, η ∈ {1, 0.1, 0.01} at a fixed game budget (Fig. 6.4a).
- timing: milliseconds per game against m = n (Fig. 6.4b) and where the time goes.
- models: F1, m = n = 1: the 'surrogate' reward against the thesis's learned game model, same wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.forest.baselines import best_ring
from engine.forest.deepfp import forest_deepfp_solver
from engine.forest.dlp import DLPConfig, DLPSolver
from engine.forest.exploitability import exploitability
from engine.forest.game import ForestGame
from engine.forest.presets import preset_forest
from engine.solvers.base import Budget, run
from engine.solvers.deepfp import DeepFPConfig

DEFAULTS: dict[str, object] = {"reward_model": "surrogate", "exact_fraction": 0.25}
"""issue 4's DeepFP: the sampled Algorithm 3 guard oracle, a quarter of the lumberjacks exact
(`--exact-fraction` overrides it). The service's defaults since issue 15 (the guard tally, every
lumberjack exact, reweighting) run through the handler in `bench/forest_certified.py`."""

THESIS = {"F1": (88.57, 95.60), "F2": (16.90, 16.38), "F3": (88.72, 72.95), "F4": (30.72, 23.97)}
"""Table 6.1: (DeepFP, DLP) exploitability, m = n = 1"""


def deepfp(
    forest: str, resources: int, games: int, seconds: float, samples: int, evaluate_every: int = 0, **config
) -> dict:
    game = ForestGame(preset_forest(forest), resources, resources)
    for key, value in DEFAULTS.items():
        config.setdefault(key, value)
    solver = forest_deepfp_solver(
        game, DeepFPConfig(max_games=games, **config), evaluate_every=evaluate_every
    )
    started = time.perf_counter()
    result = run(solver, Budget(max_iterations=games, max_seconds=seconds))
    elapsed = time.perf_counter() - started - solver.timings.evaluation
    defender, _ = solver.strategy()
    epsilon = exploitability(game, defender.thinned(samples).samples).total
    return {
        "epsilon": epsilon,
        "seconds": elapsed,
        "games": result.iterations,
        "history": [(p.games, p.elapsed_s, p.metrics.get("exploitability")) for p in solver.history],
        "timings": solver.timings.as_dict(),
        "model_error": solver.model_error,
    }


def dlp(forest: str, samples: int) -> tuple[float, float]:
    game = ForestGame(preset_forest(forest))
    started = time.perf_counter()
    solver = DLPSolver(game, DLPConfig(samples=samples))
    solver.step()
    elapsed = time.perf_counter() - started
    return exploitability(game, solver.strategy()[0].samples).total, elapsed


def ring_baseline(forest: str, resources: int, samples: int, candidates: int = 20, seed: int = 0) -> float:
    """Best ε_D over `candidates` ring strategies (`engine.forest.baselines`)."""
    game = ForestGame(preset_forest(forest), resources, resources)
    return best_ring(game, candidates, samples, seed)[0]


def single(seconds: float, samples: int, forests: tuple[str, ...] = ("F1", "F2", "F3", "F4")) -> None:
    print(f"## m = n = 1, DeepFP default budget (40,000 games or {seconds:.0f} s), ε_D on {samples} samples")
    print(
        "| forest | DLP ε_D | DLP s | DeepFP ε_D | DeepFP s | games | ratio | thesis ratio "
        "| ε_D at 10k/20k/30k/40k games (2000 samples) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for forest in forests:
        dlp_epsilon, dlp_seconds = dlp(forest, samples)
        out = deepfp(forest, 1, 40_000, seconds, samples, evaluate_every=5000)
        curve = " / ".join(f"{p[2]:.1f}" for p in out["history"][1::2]) if out["history"] else "-"
        thesis = THESIS[forest][0] / THESIS[forest][1]
        print(
            f"| {forest} | {dlp_epsilon:.2f} | {dlp_seconds:.0f} | {out['epsilon']:.2f} "
            f"| {out['seconds']:.0f} "
            f"| {out['games']} | {out['epsilon'] / dlp_epsilon:.3f} | {thesis:.2f} | {curve} |",
            flush=True,
        )


def multi(
    seconds: float,
    samples: int,
    forests: tuple[str, ...] = ("F1", "F3"),
    sizes: tuple[int, ...] = (2, 3, 4, 8),
) -> None:
    print(f"## m = n > 1: DeepFP ({seconds:.0f} s budget) against the best of 20 ring strategies")
    print("| forest | m = n | ring ε_D | DeepFP ε_D | DeepFP s | games | DeepFP / ring |")
    print("|---|---|---|---|---|---|---|")
    for forest in forests:
        for resources in sizes:
            ring = ring_baseline(forest, resources, samples)
            out = deepfp(forest, resources, 40_000, seconds, samples)
            print(
                f"| {forest} | {resources} | {ring:.2f} | {out['epsilon']:.2f} | {out['seconds']:.0f} "
                f"| {out['games']} | {out['epsilon'] / ring:.3f} |",
                flush=True,
            )


def memory(seconds: float, samples: int, games: int = 20_000) -> None:
    print(f"## memory fraction η, F1, m = n = 1, {games} games")
    print("| η | memory (games) | ε_D | s |")
    print("|---|---|---|---|")
    for fraction in (1.0, 0.1, 0.01):
        out = deepfp("F1", 1, games, seconds, samples, memory_fraction=fraction)
        print(
            f"| {fraction} | {max(1, round(fraction * games))} | {out['epsilon']:.2f} "
            f"| {out['seconds']:.0f} |",
            flush=True,
        )


def timing(games: int = 400) -> None:
    print(f"## time per game against m = n (F1, {games} games each; ms per game)")
    print(
        "| m = n | surrogate: total | oracle | networks "
        "| learned model: total | oracle | game model | BR net |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for resources in (1, 2, 4, 8, 16):
        rows = []
        for model in ("surrogate", "learned"):
            out = deepfp("F1", resources, games, 3600, 200, reward_model=model)
            t = out["timings"]
            per = 1000 / out["games"]
            total = out["seconds"] * per
            if model == "surrogate":
                rows += [total, t["oracle"] * per, t["br_networks"] * per]
            else:
                rows += [total, t["oracle"] * per, t["game_model"] * per, t["br_networks"] * per]
        print(f"| {resources} | " + " | ".join(f"{value:.2f}" for value in rows) + " |", flush=True)


def models(seconds: float, samples: int) -> None:
    print(f"## F1, m = n = 1: what the attacker network trains against, same {seconds:.0f} s budget")
    print("| reward model | ε_D | games | game-model MSE |")
    print("|---|---|---|---|")
    for model, extra in (("surrogate", {}), ("learned", {"model_pretrain_steps": 2000})):
        out = deepfp("F1", 1, 40_000, seconds, samples, reward_model=model, **extra)
        print(f"| {model} | {out['epsilon']:.2f} | {out['games']} | {out['model_error']:.1f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", default=["single", "multi", "memory", "timing", "models"])
    parser.add_argument("--seconds", type=float, default=240.0, help="DeepFP's wall-clock budget per run")
    parser.add_argument("--multi-seconds", type=float, default=60.0)
    parser.add_argument("--forests", default="F1,F3", help="forests of the multi part")
    parser.add_argument("--single-forests", default="F1,F2,F3,F4", help="forests of the single part")
    parser.add_argument("--sizes", default="2,3,4,8", help="m = n values of the multi part")
    parser.add_argument("--samples", type=int, default=5000, help="samples the exact evaluator scores")
    parser.add_argument(
        "--exact-fraction", type=float, default=DEFAULTS["exact_fraction"], help="0: the thesis's DeepFP"
    )
    args = parser.parse_args()
    DEFAULTS["exact_fraction"] = args.exact_fraction
    torch.set_num_threads(1)  # one worker process per core, as the service runs them
    for part in args.parts:
        if part == "single":
            single(args.seconds, args.samples, tuple(args.single_forests.split(",")))
        elif part == "multi":
            sizes = tuple(int(size) for size in args.sizes.split(","))
            multi(args.multi_seconds, min(args.samples, 2000), tuple(args.forests.split(",")), sizes)
        elif part == "memory":
            memory(args.seconds, args.samples)
        elif part == "timing":
            timing()
        elif part == "models":
            models(args.multi_seconds, args.samples)
        else:
            raise SystemExit(f"unknown part {part!r}")


if __name__ == "__main__":
    main()
