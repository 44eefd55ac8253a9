"""Certified forest solves: DLP, DeepFP and the double oracle on F1–F5 and the generated family.

Usage: python bench/forest_certified.py [--forests F1,G3,...] [--algorithms dlp,deepfp,double_oracle]
       [--guards 1] [--lumberjacks 1] [--rings] [--deepfp JSON] [--double-oracle JSON]
       [--json-out FILE]

Every solve runs through the `forest.solve` handler (what a user gets), and every row reports the
handler's own numbers on the returned samples: ε_D (the attacker's exact best response), ε_A (the
defender's: exact for one guard, the greedy oracle's otherwise), the duality gap ε_D + ε_A, and wall
seconds. `--rings` adds the best ring strategy (`forest_baselines.best_ring`), which issue 15's m = n > 1
line compares DeepFP with.
One JSON object per solve on stdout as it finishes; a markdown table at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.forest.baselines import best_ring
from engine.forest.jobs.shared import build_forest_game
from engine.forest.jobs.solve import solve_forest
from engine.forest.presets import GENERATED, PRESETS
from engine.jobs.context import NullContext
from media.generated import named_density
from media.presets import PRESET_TREES, preset_density
from media.records import ForestData
from schemas.forests import ForestParams, ForestSolveInput


def forest_data(name: str) -> ForestData:
    density = preset_density(name) if name in PRESETS else named_density(name)
    return ForestData("preset", PRESET_TREES, density=density)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--forests", default=",".join([*PRESETS, *GENERATED]))
    parser.add_argument("--algorithms", default="dlp,deepfp,double_oracle")
    parser.add_argument("--guards", type=int, default=1)
    parser.add_argument("--lumberjacks", type=int, default=1)
    parser.add_argument("--rings", action="store_true")
    parser.add_argument("--deepfp", default="{}", help="DeepFP settings, JSON (defaults otherwise)")
    parser.add_argument("--double-oracle", default="{}", help="the double oracle's settings, JSON")
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    names, algorithms = args.forests.split(","), args.algorithms.split(",")
    forest_ids = {name: f"00000000-0000-4000-8000-{index:012d}" for index, name in enumerate(names)}
    context = NullContext({forest_ids[name]: forest_data(name) for name in names})
    rows: list[dict[str, object]] = []
    for name in names:
        for algorithm in algorithms:
            # each algorithm's input takes its own settings only
            settings = {"deepfp": json.loads(args.deepfp), "double_oracle": json.loads(args.double_oracle)}
            request = ForestSolveInput(
                forest=forest_ids[name],
                algorithm=algorithm,
                guards=args.guards,
                lumberjacks=args.lumberjacks,
                **({algorithm: settings[algorithm]} if algorithm in settings else {}),
            )
            started = time.monotonic()
            output = solve_forest(request, context)
            row = {
                "forest": name,
                "algorithm": algorithm,
                "eps_d": round(output.exploitability, 3),
                "eps_a": None
                if output.attacker_exploitability is None
                else round(output.attacker_exploitability, 3),
                "gap": None if output.duality_gap is None else round(output.duality_gap, 3),
                "certified": output.gap_certified,
                "value": round(output.value, 3),
                "iterations": output.iterations if output.iterations is not None else output.games,
                "stop_reason": output.stop_reason,
                "wall_s": round(time.monotonic() - started, 1),
            }
            if algorithm == "deepfp":
                belief = output.belief_exploitability
                row["eps_d_belief"] = None if belief is None else round(belief, 3)  # before reweighting
                row["curve"] = [
                    [int(point["games"]), round(point["exploitability"], 2)] for point in output.convergence
                ]
            if output.support is not None:
                row["mix_gap"] = round(output.support.duality_gap, 3)
                row["support"] = [len(output.support.guards), len(output.support.stops)]
            rows.append(row)
            print(json.dumps(row), flush=True)
        if args.rings:
            game = build_forest_game(forest_data(name), args.guards, args.lumberjacks, ForestParams())
            epsilon, radii = best_ring(game)
            row = {
                "forest": name,
                "algorithm": "best_ring",
                "eps_d": round(epsilon, 3),
                "radii": radii.tolist(),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    if args.json_out:
        args.json_out.write_text(json.dumps(rows, indent=1))
    shape = f"(m, n) = ({args.guards}, {args.lumberjacks})"
    print(f"\n| forest | algorithm | ε_D | ε_A | gap | gap / abs(value) | wall s | {shape} |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        relative = (
            f"{row['gap'] / abs(row['value']):.2%}"  # type: ignore[operator]
            if row.get("gap") is not None and row.get("value")
            else ""
        )
        print(
            f"| {row['forest']} | {row['algorithm']} | {row['eps_d']} | {row.get('eps_a', '')} | "
            f"{row.get('gap', '')} | {relative} | {row.get('wall_s', '')} | |"
        )


if __name__ == "__main__":
    main()
