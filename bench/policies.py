"""Table 5.4: a shipped forest policy on forests it never saw, beside OptGradFP run on each forest
separately and the best ring strategy, all on the same exact evaluator.

Usage: python bench/policies.py [--model forest-policy-m8] [--forests G1,...,G10] [--penalty 10]
       [--optgradfp FILE] [--rings FILE] [--symmetries 8,1] [--refine 50,200] [--json-out FILE]

`--optgradfp` reads the per-forest OptGradFP rows `bench/optgradfp.py --algorithms optgradfp
--json-out FILE` wrote for the same forests. The policy answers through the `forest.solve` handler
(`algorithm: "policy"`), once per `--symmetries` count (the first is the one refined; the
forest.solve default is 8); `model ms` is the fastest of five passes of the network over that many
views of the forest and the sampling of 1000 placements, on one thread. The best ring is
`best_ring`'s (20 candidates on 2000 samples), or read from `--rings`. `--refine` answers again
with each `refine.steps` (per-forest descent from the policy's answer; the seconds include the
exact evaluation). The G forests are seeds 1–4
of the generator's kinds; the shipped policies trained on seeds from 1000 up.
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
from engine.forest.amortised import load_policy, policy_strategy
from engine.forest.baselines import best_ring
from engine.forest.jobs.shared import build_forest_game
from engine.forest.jobs.solve import solve_forest
from engine.jobs.context import NullContext
from media.generated import GENERATED
from schemas.forests import POLICY_SYMMETRIES, ForestParams, ForestSolveInput, PolicyRefineParams


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default="forest-policy-m8")
    parser.add_argument("--forests", default=",".join(GENERATED))
    parser.add_argument("--penalty", type=float, default=10.0, help="r_pen (the policy's)")
    parser.add_argument("--optgradfp", type=Path, help="bench/optgradfp.py's --json-out for these forests")
    parser.add_argument(
        "--rings", type=Path, help="JSON {forest: best ring ε_D} measured before (2000 samples)"
    )
    parser.add_argument(
        "--refine", default="", help="comma-separated refine.steps to run beside the instant answer"
    )
    parser.add_argument(
        "--symmetries", default=str(POLICY_SYMMETRIES), help="comma-separated views to answer with"
    )
    parser.add_argument("--json-out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    names = args.forests.split(",")
    forest_ids = {name: f"00000000-0000-4000-8000-{index:012d}" for index, name in enumerate(names)}
    context = NullContext({forest_ids[name]: forest_data(name) for name in names})
    checkpoint = context.model_checkpoint(args.model)
    assert checkpoint is not None, f"no model {args.model!r}"
    net, meta = load_policy(checkpoint)
    resources = int(meta["guards"])
    per_forest = {}
    if args.optgradfp:
        per_forest = {row["forest"]: row for row in json.loads(args.optgradfp.read_text())}
    params = ForestParams(ambush_penalty=args.penalty)
    known_rings = json.loads(args.rings.read_text()) if args.rings else {}
    refine_steps = [int(steps) for steps in args.refine.split(",") if steps]
    view_counts = [int(count) for count in args.symmetries.split(",")]
    rows = []
    for name in names:
        request = ForestSolveInput(
            forest=forest_ids[name],
            algorithm="policy",
            model=args.model,
            guards=resources,
            lumberjacks=int(meta["lumberjacks"]),
            params=params,
            symmetries=view_counts[0],
        )
        policy = request.root  # the policy algorithm's own model, copied with other views or steps
        answers = {
            count: solve_forest(ForestSolveInput(policy.model_copy(update={"symmetries": count})), context)
            for count in view_counts
        }
        output = answers[view_counts[0]]
        refined = {}
        for steps in refine_steps:
            started = time.perf_counter()
            answer = solve_forest(
                ForestSolveInput(policy.model_copy(update={"refine": PolicyRefineParams(steps=steps)})),
                context,
            )
            refined[f"refined_{steps}_eps_d"] = round(answer.exploitability, 2)
            refined[f"refined_{steps}_s"] = round(time.perf_counter() - started, 1)
        game = build_forest_game(
            context.forest(forest_ids[name]), resources, int(meta["lumberjacks"]), params
        )
        model_ms = {}
        for count in view_counts:
            passes = []
            for _ in range(5):
                started = time.perf_counter()
                policy_strategy(net, game, 1000, 0, count)
                passes.append(1000 * (time.perf_counter() - started))
            model_ms[count] = min(passes)
        ring_started = time.perf_counter()
        ring = known_rings[name] if name in known_rings else best_ring(game)[0]
        row = {
            "forest": name,
            "policy_eps_d": round(output.exploitability, 2),
            "policy_obu": round(output.opponent_best_response_utility or float("nan"), 2),
            "model_ms": round(model_ms[view_counts[0]], 2),
            **{f"views_{count}_eps_d": round(answers[count].exploitability, 2) for count in view_counts},
            **{f"views_{count}_ms": round(model_ms[count], 2) for count in view_counts},
            "ring_eps_d": round(ring, 2),
            "ring_s": round(time.perf_counter() - ring_started, 1),
            "optgradfp_eps_d": per_forest.get(name, {}).get("eps_d"),
            "optgradfp_obu": per_forest.get(name, {}).get("obu"),
            "optgradfp_s": per_forest.get(name, {}).get("wall_s"),
            **refined,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json_out:
        args.json_out.write_text(json.dumps(rows, indent=1))
    print(
        f"\n| forest | {args.model} ε_D | OBU | model ms "
        "| OptGradFP per forest ε_D | OBU | s | best ring ε_D |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['forest']} | {row['policy_eps_d']} | {row['policy_obu']} | {row['model_ms']} | "
            f"{row['optgradfp_eps_d']} | {row['optgradfp_obu']} | {row['optgradfp_s']} | "
            f"{row['ring_eps_d']} |"
        )
    for count in view_counts:
        mean = sum(row[f"views_{count}_eps_d"] for row in rows) / len(rows)
        wins = sum(row[f"views_{count}_eps_d"] < row["ring_eps_d"] for row in rows)
        ratio = sum(row[f"views_{count}_eps_d"] / row["ring_eps_d"] for row in rows) / len(rows)
        slowest = max(row[f"views_{count}_ms"] for row in rows)
        print(
            f"symmetries {count}: mean ε_D {mean:.1f} ({ratio:.3f} of the ring on average), below the "
            f"ring on {wins} of {len(rows)}; model ms at most {slowest:.1f}"
        )
    for steps in refine_steps:
        refined_mean = sum(row[f"refined_{steps}_eps_d"] for row in rows) / len(rows)
        wins = sum(row[f"refined_{steps}_eps_d"] < row["ring_eps_d"] for row in rows)
        print(f"refine.steps {steps}: mean ε_D {refined_mean:.1f}, below the ring on {wins} of {len(rows)}")
        print(
            "  ", [(row["forest"], row[f"refined_{steps}_eps_d"], row[f"refined_{steps}_s"]) for row in rows]
        )


if __name__ == "__main__":
    main()
