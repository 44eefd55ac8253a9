"""Train the shipped forest policies through the `policy.train` handler and write `models/`.

Usage: python bench/train_policies.py NAME [NAME ...] [--threads N] [--out DIR] [--training JSON]
                                      [--base-from CHECKPOINT]
       python bench/train_policies.py NAME [NAME ...] --rescore [--out DIR]

Each name is one of `SHIPPED` below; the checkpoint goes to `<out>/<name>.pt` (default `models/`)
and its metadata into `<out>/policies.json` (merged with the entries already there). The training
curve and the held-out validation (the policy's exact ε_D beside the best ring strategy's) print as
each finishes, for BENCHMARKS.md. The held-out forests follow the training seeds; the test forests
G1–G10 (seeds 1–4) are never trained on. `--rescore` scores a policy already in `<out>` on its
held-out forests again (as stored) and rewrites its manifest metrics.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from engine.forest.amortised import load_policy  # noqa: E402
from engine.forest.jobs.train import held_out_scores, train_policy, validation_metrics  # noqa: E402
from engine.jobs import NullContext  # noqa: E402
from schemas.policies import FRESH_NET_SETTINGS, PolicyTrainInput  # noqa: E402

BASES: dict[str, dict[str, Any]] = {
    "forest-policy-m1": {
        "guards": 1,
        "lumberjacks": 1,
        "forests": {"generated": 500, "validation": 10},
        "training": {"trainer": "descent", "episodes": 2000, "pool": 3, "max_seconds": 2400},
    },
    "forest-policy-m8": {
        "guards": 8,
        "lumberjacks": 8,
        "params": {"ambush_penalty": 10.0},
        "forests": {"generated": 500, "validation": 10},
        "training": {
            "trainer": "descent",
            "episodes": 2500,
            "batch": 32,
            "learning_rate": 1e-3,
            "pool": 3,
            "max_seconds": 2400,
        },
    },
}
"""each policy's first stage: descent on the forests as drawn"""

SECOND_STAGE_EPISODES = {"forest-policy-m1": 2895, "forest-policy-m8": 3000}
"""episodes on the eight views from the base; m = 1's 2895 is where the shipped run's 2400 s
budget stopped it (beside another training), so that the recipe reproduces it on any machine"""

SHIPPED: dict[str, dict[str, Any]] = {
    name: {
        **base,
        "training": {**base["training"], "episodes": SECOND_STAGE_EPISODES[name], "symmetries": 8},
        "base": base,
    }
    for name, base in BASES.items()
}
"""m = n = 1 at the service's default constants (r_pen 4); m = n = 8 at chapter 5's r_pen = 10. Both
are the pooled net trained by exploitability descent over 500 generated forests (BENCHMARKS
"Amortised policies" compares the trainers and settings on the held-out forests). A recipe with a
`base` goes on from the policy its `base` trains (`init_model`): each first learns the forests as
drawn, then the mixture of each forest's eight symmetric views that `forest.solve` serves."""


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("names", nargs="+", choices=sorted(SHIPPED))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "models")
    parser.add_argument(
        "--training",
        type=json.loads,
        default={},
        help="overrides of the training block (of both stages of a two-stage recipe, but for a fresh "
        "net's settings, FRESH_NET_SETTINGS, which go to its base only)",
    )
    parser.add_argument("--rescore", action="store_true", help="score the policies in --out again")
    parser.add_argument(
        "--base-from",
        type=Path,
        help="a checkpoint of the recipe's base, trained before (its first stage), instead of training it",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    manifest_path = args.out / "policies.json"
    for name in args.names:
        recipe = {key: value for key, value in SHIPPED[name].items() if key != "base"}
        two_stage = "base" in SHIPPED[name]
        # a second stage starts from its base's net: a fresh net's settings are the base's to take
        overrides = {
            key: value
            for key, value in args.training.items()
            if not (two_stage and key in FRESH_NET_SETTINGS)
        }
        request = PolicyTrainInput.model_validate(
            {
                **recipe,
                "name": name,
                "training": {**recipe["training"], **overrides},
                **({"init_model": f"{name}-base"} if two_stage else {}),
            }
        )
        if args.rescore:
            rescore(name, request, manifest_path)
            continue
        context = NullContext()
        started = time.perf_counter()
        if two_stage:
            if args.base_from:
                context.register_model(f"{name}-base", args.base_from.read_bytes(), {})
            else:
                base_recipe = SHIPPED[name]["base"]
                base = PolicyTrainInput.model_validate(
                    {
                        **base_recipe,
                        "name": f"{name}-base",
                        "training": {**base_recipe["training"], **args.training},
                    }
                )
                base_output = train_policy(base, context)
                print(
                    f"{name}-base: {base_output.episodes} episodes in {base_output.train_seconds:.0f} s; "
                    f"held out {base_output.validation_exploitability:.1f}"
                )
        output = train_policy(request, context)
        checkpoint, info = context.models[name]
        (args.out / f"{name}.pt").write_bytes(checkpoint)
        entries = json.loads(manifest_path.read_text()) if manifest_path.exists() else []
        info = {**info, "job_id": None, "created_at": datetime.now(UTC).isoformat(timespec="seconds")}
        info["description"] = f"Shipped forest policy, m = n = {request.guards} (bench/train_policies.py)."
        entries = [entry for entry in entries if entry["name"] != name] + [info]
        manifest_path.write_text(json.dumps(entries, indent=2) + "\n")
        print(
            f"{name}: {output.episodes} episodes in {output.train_seconds:.0f} s ({output.stop_reason}); "
            f"wall {time.perf_counter() - started:.0f} s"
        )
        for point in output.convergence[:: max(1, len(output.convergence) // 12)]:
            print("  ", {key: float(f"{value:.4g}") for key, value in point.items()})
        for row in output.validation:
            print(
                f"   {row.forest}: policy {row.exploitability:.1f}, best ring {row.ring_exploitability:.1f}"
            )
        print(
            f"   mean: policy {output.validation_exploitability:.1f}, ring {output.ring_exploitability:.1f}"
        )


def rescore(name: str, request: PolicyTrainInput, manifest_path: Path) -> None:
    net = load_policy((manifest_path.parent / f"{name}.pt").read_bytes())[0]
    entries = json.loads(manifest_path.read_text())
    metrics = next(entry["metrics"] for entry in entries if entry["name"] == name)
    rings = {  # the ring's scores do not depend on the policy
        key.split(":", 1)[1]: value["ring_exploitability"]
        for key, value in metrics.items()
        if key.startswith("validation:")
    }
    rows = held_out_scores(net, request, NullContext(), rings)
    for entry in entries:
        if entry["name"] == name:
            entry["metrics"] = validation_metrics(rows)
    manifest_path.write_text(json.dumps(entries, indent=2) + "\n")
    for row in rows:
        print(f"   {row.forest}: policy {row.exploitability:.1f}, best ring {row.ring_exploitability:.1f}")


if __name__ == "__main__":
    main()
