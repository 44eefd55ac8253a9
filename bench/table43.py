"""Table 4.3: collisions predicted from FQA's fuzzy decisions alone, against the distance alone.

Usage: python bench/table43.py CHECKPOINT [--train-scenes N] [--epochs E] [--seed S] [--out FILE]

CHECKPOINT is an FQA trained on Collisions (seed 0's set), e.g. from
`python bench/table41.py run collisions:fqa:epoch_fraction=0.25 --checkpoints DIR`. The decision
histories of every ordered pair (engine/trajectories/decisions.py) come from the set's train split
(its first N scenes: the classifiers are small and the pairs many), validation and test splits; each
classifier (τ = 1, 2, 3 and recurrent) is trained on them and on the distances, picked on validation
AUROC and scored on test. Prints a Markdown table and writes FILE (default
bench/results/table43.json).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from engine.trajectories.checkpoints import load_checkpoint  # noqa: E402
from engine.trajectories.decisions import (  # noqa: E402
    HORIZONS,
    RecurrentClassifier,
    WindowClassifier,
    pair_histories,
    train_probe,
)
from engine.trajectories.models import FQA  # noqa: E402
from engine.trajectories.scenes import split_indices  # noqa: E402
from engine.trajectories.simulate import synthetic_arrays  # noqa: E402
from workers.folders import use_settings_folders  # noqa: E402

THESIS = {"1": (95.55, 0.854), "2": (95.48, 0.866), "3": (95.35, 0.870), "recurrent": (95.75, 0.907)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--train-scenes", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "table43.json")
    args = parser.parse_args()
    use_settings_folders()
    torch.set_num_threads(1)
    model, _ = load_checkpoint(args.checkpoint)
    if not isinstance(model, FQA):
        raise SystemExit(f"{args.checkpoint} is a {model.kind} model, not FQA")
    simulation = synthetic_arrays("collisions", seed=0)
    parts = split_indices(len(simulation.exists), 0)
    parts["train"] = parts["train"][: args.train_scenes]
    started = time.perf_counter()
    histories = {
        source: {
            split: pair_histories(model if source == "decisions" else None, simulation, parts[split])
            for split in ("train", "val", "test")
        }
        for source in ("decisions", "distance")
    }
    print(
        f"histories in {time.perf_counter() - started:.0f} s; test positive rate "
        f"{histories['decisions']['test'].positive_rate:.4f}",
        flush=True,
    )
    results = []
    for source, splits in histories.items():
        features = splits["train"].features.shape[-1]
        for horizon in [*map(str, HORIZONS), "recurrent"]:
            torch.manual_seed(args.seed)
            classifier = (
                RecurrentClassifier(features)
                if horizon == "recurrent"
                else WindowClassifier(features, int(horizon))
            )
            began = time.perf_counter()
            result = train_probe(
                classifier, splits["train"], splits["val"], splits["test"], args.epochs, seed=args.seed
            )
            row = {
                "source": source,
                "horizon": str(horizon),
                **result.__dict__,
                "seconds": round(time.perf_counter() - began, 1),
            }
            results.append(row)
            print(json.dumps(row), flush=True)
    print(
        "| input | τ | accuracy | AUROC | always 'no' | balanced accuracy | thesis accuracy / AUROC "
        "| best epoch | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for row in results:
        accuracy, area = THESIS[row["horizon"]]
        print(
            f"| {row['source']} | {row['horizon']} | {100 * row['accuracy']:.2f}% | {row['auroc']:.3f} | "
            f"{100 * row['base_rate_accuracy']:.2f}% | {100 * row['balanced_accuracy']:.2f}% "
            f"| {accuracy}% / {area} | {row['best_epoch']} "
            f"| {row['seconds']} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {"checkpoint": str(args.checkpoint), "train_scenes": args.train_scenes, "results": results},
            indent=1,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
