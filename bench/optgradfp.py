"""Tables 5.2–5.3: OptGradFP and its baselines on one forest state, m = n = 8, r_pen = 10.

Usage: python bench/optgradfp.py [--forests F1,F2,F3,F4] [--algorithms optgradfp,optgrad,...]
       [--episodes 400] [--policy cnn|free] [--seeds 0] [--learning-rate A] [--json-out FILE]

Every solve runs through the `forest.solve` handler (what a user gets) with the algorithm's Table 5.1
settings, and reports the handler's own numbers: OBU (k = 25, the thesis's metric), the exact ε_D,
episodes and wall seconds. One JSON object per solve on stdout as it finishes; a markdown table at
the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.forest_certified import forest_data
from engine.forest.jobs.solve import solve_forest
from engine.jobs.context import NullContext
from schemas.forests import POLICY_GRADIENT_ALGORITHMS, ForestSolveInput


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--forests", default="F1,F2,F3,F4")
    parser.add_argument("--algorithms", default=",".join(POLICY_GRADIENT_ALGORITHMS))
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--policy", default="cnn", choices=["cnn", "free"])
    parser.add_argument("--resources", type=int, default=8, help="m = n")
    parser.add_argument("--penalty", type=float, default=10.0, help="r_pen")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--learning-rate", type=float, help="α for every algorithm (default: Table 5.1's)")
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    names = args.forests.split(",")
    forest_ids = {name: f"00000000-0000-4000-8000-{index:012d}" for index, name in enumerate(names)}
    context = NullContext({forest_ids[name]: forest_data(name) for name in names})
    rows: list[dict[str, object]] = []
    for name in names:
        for algorithm in args.algorithms.split(","):
            for seed in [int(seed) for seed in args.seeds.split(",")]:
                request = ForestSolveInput(
                    forest=forest_ids[name],
                    algorithm=algorithm,
                    guards=args.resources,
                    lumberjacks=args.resources,
                    params={"ambush_penalty": args.penalty, "seed": seed},
                    policy_gradient={
                        "episodes": args.episodes,
                        "policy": args.policy,
                        "max_seconds": 1800,
                        "learning_rate": args.learning_rate,
                    },
                )
                started = time.monotonic()
                output = solve_forest(request, context)
                row = {
                    "forest": name,
                    "algorithm": algorithm,
                    "seed": seed,
                    "obu": round(output.opponent_best_response_utility or float("nan"), 2),
                    "eps_d": round(output.exploitability, 2),
                    "episodes": output.iterations,
                    "stop_reason": output.stop_reason,
                    "wall_s": round(time.monotonic() - started, 1),
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    if args.json_out:
        args.json_out.write_text(json.dumps(rows, indent=1))
    shape = f"({args.policy}, m = n = {args.resources})"
    print(f"\n| forest | algorithm | seed | OBU | ε_D | episodes | wall s | {shape} |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['forest']} | {row['algorithm']} | {row['seed']} | {row['obu']} | {row['eps_d']} | "
            f"{row['episodes']} | {row['wall_s']} | |"
        )


if __name__ == "__main__":
    main()
