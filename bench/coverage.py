"""Areal surveillance benchmarks (SPEC §3, the thesis's Table 7.1).

Usage: python bench/coverage.py [surveillance|speed|defaults ...] [--bins B] [--sizes 1,2,4,8] [--seed S]
       [--model-iterations N] [--model-samples N] [--spec]

- surveillance: Table 7.1, the mean exact reward over the five generated forests
  (`engine.coverage.forests`) for m ∈ --sizes and the seven algorithms, each at the service's
  default budget (`service_config`; --model-iterations / --model-samples shrink the reward models'
  fit, --spec runs SPEC's budgets); the nn / gnn reward models are fitted once per forest and m
  and shared by ga and agen (the thesis trains "one per forest and per value of m").
- speed: forward + backward placements per second of the framework reward at 200 × 200 for
  m = 1 … 16 (batch 64), the cost of one gradient against central finite differences (2·3m
  forwards) at m = 8, and where the time goes.
- defaults: wall time of one solve of each algorithm at m = 8 on 200 × 200 bins with the service's
  defaults (the issue asks ≤ 5 minutes).

Everything runs on one torch thread (the service runs one worker process per core), and times are
this process's CPU seconds (`time.process_time`), which a shared machine inflates far less than
wall time; `defaults` prints both.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.coverage import kernels
from engine.coverage.field import CoverageForest, Grid
from engine.coverage.forests import FOREST_NAMES, coverage_forest, coverage_forest_family
from engine.coverage.game import SurveillanceGame, clamp_drones, sample_drones
from engine.coverage.rewards import CoverageParams, surveillance_reward
from engine.coverage.search import (
    SURVEILLANCE_ALGORITHMS,
    GeneticSearch,
    GradientAscent,
    SurveillanceConfig,
    SurveillanceSearch,
    learned_reward,
    service_config,
)
from engine.solvers.base import Budget, run

cpu = time.process_time
"""seconds of CPU this process used: with one torch thread, the time on one quiet core"""
ALGORITHMS = ("gen", "ga-diff", "ga-nn", "ga-gnn", "agen-diff", "agen-nn", "agen-gnn")
THESIS = {
    "gen": (9378.46, 16061.02, 24857.09, 33749.89),
    "ga-diff": (9364.07, 16086.24, 25109.58, 34364.64),
    "ga-nn": (9337.57, 14308.12, 19211.01, 19127.45),
    "ga-gnn": (9291.36, 14082.38, 19075.09, 19657.22),
    "agen-diff": (9374.36, 16091.18, 25122.13, 34792.45),
    "agen-nn": (9351.67, 14348.55, 19236.34, 19563.83),
    "agen-gnn": (9307.41, 14207.96, 19652.45, 20286.63),
}
"""Table 7.1 (m = 1, 2, 4, 8), means over the thesis's five (unpublished) forests"""
SPEC_BUDGETS = False
"""--spec: SPEC §3's budgets instead of the service's"""
MODEL_BUDGET: dict[str, int] = {}
"""--model-iterations / --model-samples: the reward models' budget in the Table 7.1 run"""
game_params = CoverageParams()


def config_of(algorithm: str, seed: int, table: bool = True) -> SurveillanceConfig:
    if SPEC_BUDGETS:
        return SurveillanceConfig(seed=seed)
    models = MODEL_BUDGET if table and algorithm.endswith("nn") else {}
    return service_config(algorithm, seed=seed, **models)


def solve_all(game: SurveillanceGame, seed: int) -> dict[str, tuple[float, float]]:
    """algorithm -> (best exact reward, seconds) at the service defaults; models shared by ga and agen."""
    results: dict[str, tuple[float, float]] = {}
    for source in ("diff", "nn", "gnn"):
        models = {}
        started = cpu()
        if source != "diff":  # fit once, then both searches climb the same model
            config = config_of(f"ga-{source}", seed)
            climb = learned_reward(game, source, config)  # type: ignore[arg-type]
            assert climb.trainer is not None
            while not climb.trainer.done:
                climb.trainer.step()
            models["climb"] = climb
        fit = cpu() - started
        for search in ("ga", "agen"):
            name = f"{search}-{source}"
            config = config_of(name, seed)
            started = cpu()
            solver: SurveillanceSearch
            if source == "diff":
                solver = SURVEILLANCE_ALGORITHMS[name](game, config)
            elif search == "ga":
                solver = GradientAscent(game, config, models["climb"])
            else:
                solver = GeneticSearch(game, config, models["climb"])
            reward = run(solver, Budget(solver.total_steps)).metrics["reward"]
            results[name] = (reward, cpu() - started + fit)
    started = cpu()
    solver = SURVEILLANCE_ALGORITHMS["gen"](game, config_of("gen", seed))
    results["gen"] = (
        run(solver, Budget(solver.total_steps)).metrics["reward"],
        cpu() - started,
    )
    return results


def surveillance(bins: int, sizes: tuple[int, ...], seed: int) -> None:
    family = coverage_forest_family(seed, Grid(bins))
    budgets = "SPEC" if SPEC_BUDGETS else "service"
    print(f"## Table 7.1 at the {budgets} budgets, {bins} × {bins} bins, forest family {seed}, 1 thread")
    print("budgets: " + "; ".join(f"{a}: {budget_text(a, config_of(a, seed))}" for a in ALGORITHMS))
    table: dict[tuple[str, int], list[float]] = {}
    seconds: dict[tuple[str, int], float] = {}
    for drones in sizes:
        for name, forest in family.items():
            for algorithm, (reward, spent) in solve_all(SurveillanceGame(forest, drones), seed).items():
                table.setdefault((algorithm, drones), []).append(reward)
                seconds[algorithm, drones] = seconds.get((algorithm, drones), 0.0) + spent
                print(
                    f"  m={drones} {name} {algorithm}: {reward:.1f} ({spent:.1f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    header = " | ".join(f"m = {m}" for m in sizes)
    print(f"| algorithm | {header} | thesis ({', '.join(f'm = {m}' for m in (1, 2, 4, 8))}) | s per solve |")
    print("|---|" + "---|" * len(sizes) + "---|---|")
    for algorithm in ALGORITHMS:
        cells = " | ".join(f"{statistics.mean(table[algorithm, m]):.0f}" for m in sizes)
        thesis = " / ".join(f"{value:.0f}" for value in THESIS[algorithm])
        per_solve = " / ".join(f"{seconds[algorithm, m] / len(family):.1f}" for m in sizes)
        print(f"| {algorithm} | {cells} | {thesis} | {per_solve} |", flush=True)
    print("per forest (reward, m = " + ", ".join(map(str, sizes)) + "):")
    for index, name in enumerate(FOREST_NAMES):
        rows = [f"{a} " + "/".join(f"{table[a, m][index]:.0f}" for m in sizes) for a in ALGORITHMS]
        print(f"- {name}: " + "; ".join(rows))


def budget_text(algorithm: str, config: SurveillanceConfig) -> str:
    search = algorithm.split("-")[0]
    parts = {
        "gen": f"{config.iterations} generations",
        "ga": f"{config.iterations} steps × {config.restarts} restarts",
        "agen": f"{config.iterations} generations × {config.gradient_steps} steps",
    }
    text = parts[search]
    if algorithm.endswith("nn"):
        text += f", model {config.reward_model_iterations} steps on {config.reward_model_samples} placements"
    return text


def gradient_of(drones: torch.Tensor, forest: CoverageForest) -> None:
    surveillance_reward(drones, forest, game_params).sum().backward()


def timed(work: Callable[[], object], repeats: int) -> float:
    work()  # warm up
    started = cpu()
    for _ in range(repeats):
        work()
    return (cpu() - started) / repeats


def speed(seed: int, batch: int = 64) -> None:
    forest = coverage_forest("hexagon", seed, Grid(200))
    points = forest.active[0].shape[0]
    generator = torch.Generator().manual_seed(seed)
    print(f"## framework reward speed, 200 × 200 bins (hexagon, {points} bins with trees), batch {batch}")
    print("| m | float64 placements/s (fwd+bwd) | float32 placements/s (fwd+bwd) | float64 fwd only |")
    print("|---|---|---|---|")
    for drones in (1, 2, 4, 8, 16):
        row = []
        for dtype in (torch.float64, torch.float32):
            u = sample_drones(batch, drones, generator).to(dtype).requires_grad_(True)
            row.append(batch / timed(partial(gradient_of, u, forest), 3))
        with torch.no_grad():
            forward = timed(
                partial(surveillance_reward, sample_drones(batch, drones, generator), forest, game_params), 3
            )
        print(f"| {drones} | {row[0]:,.0f} | {row[1]:,.0f} | {batch / forward:,.0f} |", flush=True)

    drones = 8
    print(f"\nm = {drones}, fwd+bwd placements/s against the batch size (float64 / float32):")
    for size in (1, 6, 16, 64):
        rates = []
        for dtype in (torch.float64, torch.float32):
            u = sample_drones(size, drones, generator).to(dtype).requires_grad_(True)
            rates.append(size / timed(partial(gradient_of, u, forest), max(3, 48 // size)))
        print(f"- batch {size}: {rates[0]:,.0f} / {rates[1]:,.0f}", flush=True)
    u = sample_drones(1, drones, generator)
    leaf = u.clone().requires_grad_(True)
    gradient = timed(partial(gradient_of, leaf, forest), 10)
    with torch.no_grad():
        one_forward = timed(lambda: surveillance_reward(u, forest, game_params), 10)
        steps = torch.eye(3 * drones, dtype=torch.float64).reshape(3 * drones, drones, 3) * 1e-3
        shifted = clamp_drones(torch.cat([u + steps, u - steps]))  # [2·3m, m, 3]
        batched = timed(lambda: surveillance_reward(shifted, forest, game_params), 5)
    forwards = 2 * 3 * drones
    print(f"\nm = 8, one placement: fwd+bwd {gradient * 1e3:.1f} ms; one forward {one_forward * 1e3:.1f} ms")
    print(
        f"central differences, {forwards} forwards: {forwards * one_forward * 1e3:.0f} ms one by one "
        f"({forwards * one_forward / gradient:.1f} × the gradient), {batched * 1e3:.0f} ms as one batch "
        f"({batched / gradient:.1f} ×)"
    )
    profile(forest, generator, batch)


def profile(forest: CoverageForest, generator: torch.Generator, batch: int, drones: int = 8) -> None:
    """Where the time of one fwd+bwd goes: the reward's parts timed alone, and the top torch ops."""
    u = sample_drones(batch, drones, generator)
    points, mass = forest.active
    params = game_params
    with torch.no_grad():
        miss = kernels._miss_at(u, points, params)
        parts = {
            "forward: miss factors 1 - P_H·1[q ∈ S_i] (distances)": lambda: kernels._miss_at(
                u, points, params
            ),
            "forward: product over drones and mass sum": lambda: (1 - miss.prod(dim=1)) @ mass,
            "backward: exclusive products Π_{j≠i}": lambda: kernels._exclusive_products(miss, dim=1),
            "backward: interior term, from the kept miss factors": lambda: kernels._interior_term(
                u, miss, mass, params
            ),
            "backward: boundary term on each circle": lambda: kernels._boundary_terms(u, forest, params),
        }
        print(f"\nm = {drones}, batch {batch}, float64, the full-forest kernel: ms per call")
        for label, work in parts.items():
            print(f"- {label}: {timed(work, 3) * 1e3:.0f}")
        # the distance per component (as `kernels._miss_at` computes it) against the broadcast form
        centres = u[..., :2]
        px, py = points[:, 0].contiguous(), points[:, 1].contiguous()
        forms = {
            "(q - p)² summed over a last axis of 2": lambda: (
                (points[None, None] - centres[..., None, :]).square().sum(-1)
            ),
            "(qx - px)² + (qy - py)², per component (as now)": lambda: (
                (px - centres[..., 0, None]).square() + (py - centres[..., 1, None]).square()
            ),
        }
        for label, work in forms.items():
            shape = f"[{batch}, {drones}, {points.shape[0]}]"
            print(f"- squared distances {shape}, {label}: {timed(work, 3) * 1e3:.0f}")
    leaf = u.clone().requires_grad_(True)
    with torch.profiler.profile() as profiler:
        for _ in range(2):
            surveillance_reward(leaf, forest, params).sum().backward()
    events = profiler.key_averages()
    total = sum(event.self_cpu_time_total for event in events)
    print(
        "\ntop torch ops, share of the self CPU time of two fwd+bwd (the profiler's own overhead included):"
    )
    for event in sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:8]:
        print(
            f"- {event.key}: {100 * event.self_cpu_time_total / total:.0f} % ({event.count // 2} calls each)"
        )


def defaults(seed: int, drones: int = 8, forest_name: str = "hexagon") -> None:
    forest = coverage_forest(forest_name, seed, Grid(200))
    game = SurveillanceGame(forest, drones)
    print(f"## one solve at the service defaults, m = {drones}, 200 × 200 bins ({forest_name}), 1 thread")
    print("| algorithm | budget | reward | CPU s | wall s |")
    print("|---|---|---|---|---|")
    for algorithm in ALGORITHMS:
        config = config_of(algorithm, seed, table=False)
        started, wall = cpu(), time.perf_counter()
        solver = SURVEILLANCE_ALGORITHMS[algorithm](game, config)
        reward = run(solver, Budget(solver.total_steps)).metrics["reward"]
        spent, wall = cpu() - started, time.perf_counter() - wall
        print(
            f"| {algorithm} | {budget_text(algorithm, config)} | {reward:.0f} | {spent:.0f} | {wall:.0f} |",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("parts", nargs="*", default=["surveillance", "speed", "defaults"])
    parser.add_argument("--bins", type=int, default=100, help="bins per side of the Table 7.1 run")
    parser.add_argument("--sizes", default="1,2,4,8", help="values of m of the Table 7.1 run")
    parser.add_argument("--seed", type=int, default=0, help="forest family and solver seed")
    parser.add_argument("--spec", action="store_true", help="SPEC's budgets (hours) instead of the service's")
    parser.add_argument("--model-iterations", type=int, help="reward-model steps in the Table 7.1 run")
    parser.add_argument("--model-samples", type=int, help="reward-model placements in the Table 7.1 run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    global SPEC_BUDGETS
    SPEC_BUDGETS = args.spec
    if args.model_iterations:
        MODEL_BUDGET["reward_model_iterations"] = args.model_iterations
    if args.model_samples:
        MODEL_BUDGET["reward_model_samples"] = args.model_samples
    for part in args.parts:
        if part == "surveillance":
            surveillance(args.bins, tuple(int(m) for m in args.sizes.split(",")), args.seed)
        elif part == "speed":
            speed(args.seed)
        elif part == "defaults":
            defaults(args.seed)
        else:
            parser.error(f"unknown part {part!r}")


if __name__ == "__main__":
    main()
