"""forest.solve's algorithms through the one driver on generated forests that no test, benchmark or
training uses, each beside the trivial baselines: the best of 20 rings and a uniform defender.

    python bench/forest_unseen.py [--forests polygons:901,strips:902,clusters:903]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.forest.baselines import best_ring
from engine.forest.exploitability import exploitability
from engine.forest.jobs.shared import build_forest_game
from engine.forest.jobs.solve import solve_forest
from engine.jobs import NullContext
from media.generated import generated_density
from media.presets import PRESET_TREES
from media.records import ForestData
from schemas.forests import ForestParams, ForestSolveInput

ALGORITHMS = {
    "dlp": {},
    "double_oracle": {"double_oracle": {"max_seconds": 20}},
    "deepfp": {"deepfp": {"games": 1500, "max_seconds": 25, "reweight_seconds": 5}},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--forests", default="polygons:901,strips:902,clusters:903", help="kind:seed,...")
    args = parser.parse_args()
    torch.set_num_threads(1)
    forest_id = "00000000-0000-4000-8000-000000000900"
    print("| forest | algorithm | ε_D | best ring | uniform | duality gap | s |")
    print("|---|---|---|---|---|---|---|")
    for entry in args.forests.split(","):
        kind, seed = entry.split(":")
        data = ForestData("preset", PRESET_TREES, density=generated_density(kind, int(seed)))
        game = build_forest_game(data, 1, 1, ForestParams())
        ring, _ = best_ring(game)
        generator = torch.Generator().manual_seed(0)
        radius = torch.rand(2000, generator=generator, dtype=torch.float64).sqrt()  # uniform over the disk
        angle = torch.rand(2000, generator=generator, dtype=torch.float64) * 2 * math.pi
        uniform = exploitability(game, torch.stack([radius, angle], -1)[:, None, :]).total
        for algorithm, settings in ALGORITHMS.items():
            started = time.monotonic()
            body = {"forest": forest_id, "algorithm": algorithm, **settings}
            request = ForestSolveInput.model_validate(body)
            out = solve_forest(request, NullContext({forest_id: data}))
            print(
                f"| {kind} {seed} | {algorithm} | {out.exploitability:.2f} | {ring:.2f} | {uniform:.2f} | "
                f"{out.duality_gap:.2f} | {time.monotonic() - started:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
