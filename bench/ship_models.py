"""Train the shipped trajectory models through the `trajectory.train` handler and write `models/`.

Usage: python bench/ship_models.py NAME [NAME ...] [--threads N] [--out DIR] [--seed S]
       [--training JSON] [--model-options JSON] [--trajnet]
       python bench/ship_models.py NAME [NAME ...] --adopt DIR
       python bench/ship_models.py NAME [NAME ...] --serve-only [--served JSON] [--out DIR]

Each name is one of `SHIPPED` below; the checkpoint goes to `<out>/<name>.pt` (default `models/`)
and its metadata into `<out>/manifest.json` (merged with the entries already there). Timings and
metrics print as the models finish, for BENCHMARKS.md. `--training` / `--model-options` override
fields of the recipe (to try one into a scratch `--out`), `--trajnet` also scores the result on the
evaluation-only trajnet_dev scenes, and `--adopt DIR` copies finished models from such a scratch
directory into `--out` (so a tried recipe need not be trained twice).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from engine.jobs import NullContext  # noqa: E402
from engine.trajectories.checkpoints import checkpoint_bytes, load_checkpoint  # noqa: E402
from engine.trajectories.data import load_dataset  # noqa: E402
from engine.trajectories.device import resolve_device, use_device  # noqa: E402
from engine.trajectories.jobs import split_metrics, train_trajectory  # noqa: E402
from engine.trajectories.train import causal_rmse, evaluate  # noqa: E402
from schemas.trajectories import TrajectoryTrainInput  # noqa: E402
from workers.folders import use_settings_folders  # noqa: E402

ETH_UCY_TRAINING = {"min_epochs": 14, "max_epochs": 20, "patience": 5, "epoch_fraction": 0.25}
"""ETH-UCY: stride-1 windows overlap 19 of 20 frames, so a quarter of them per epoch; budgeted epochs"""
FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
ETH_UCY_SCALE = 3.317921
"""metres per normalised unit of the eth_ucy dataset (its training split's spread; manifest `scale`)"""
PEDESTRIAN_LOCALITY = {"frame": "heading", "edge_distance": round(5.0 / ETH_UCY_SCALE, 4)}
"""each pedestrian in its own frame turned to its heading (equivariant to any rotation in one
rollout), and edges only to others within 5 m (issue 14: far-apart agents drifted metres under the
scene frame; BENCHMARKS.md, "Locality" and "The heading frame")"""

VEHICLE_LOCALITY = {"frame": "heading", "edge_distance": 3.845}
"""each vehicle in its frame turned to its heading (the road's direction stays a prior, unlike under
rotation averaging), edges only to others within 30 m (3.845 units × 25.59 ft; BENCHMARKS.md, "The
heading frame")"""

PEDESTRIAN_TRAINING = {
    **ETH_UCY_TRAINING,
    "min_epochs": 20,
    "max_epochs": 40,
    "patience": 8,
    "loss": "displacement",
    "loss_steps": "future",
    "burn_in": False,
    "flip": True,
    "speed_scale": [0.8, 1.25],
}
"""the ETH-UCY models' recipe (issue 14's fold line; every attempt in BENCHMARKS.md, "ETH-UCY folds"
and "The heading frame"): the mean Euclidean error of the predicted steps only (what ADE scores),
the best epoch on validation ADE, random mirror images and speeds; 20–40 epochs (in the heading
frame the best epoch was the last of 20)"""
PEDESTRIAN_OPTIONS = {**PEDESTRIAN_LOCALITY, "zero_init": True}
"""and training starts at constant velocity: the Δv head at zero"""
FOLD_SEEDS = {"eth": 1, "hotel": 2, "univ": 2, "zara1": 3, "zara2": 3}
"""the seed of each fold with the best validation ADE: of seeds 0, 1, 2 in the agent frame
(BENCHMARKS.md, "ETH-UCY folds"); in the heading frame of that seed, seed 3 and (eth, zara1,
zara2) seed 1 (BENCHMARKS.md, "The heading frame")"""

SHIPPED: dict[str, dict] = {
    "fqa-eth-ucy": {
        "dataset": "eth_ucy",
        "training": PEDESTRIAN_TRAINING,
        "model_options": PEDESTRIAN_OPTIONS,
    },
    **{
        f"fqa-eth-ucy-{fold}": {
            "dataset": "eth_ucy",
            "fold": fold,
            "seed": FOLD_SEEDS[fold],
            "training": PEDESTRIAN_TRAINING,
            "model_options": PEDESTRIAN_OPTIONS,
        }
        for fold in FOLDS
    },
    # seeds 0–4 trained with SPEC's recipe in the scene frame; seed 1 had the best validation RMSE
    # (BENCHMARKS.md); the thesis's recipe, in the heading frame with local edges
    "fqa-ngsim": {"dataset": "fqa_ngsim", "seed": 1, "model_options": VEHICLE_LOCALITY},
    "fqa-fqa-ethucy": {
        "dataset": "fqa_ethucy",
        "training": {"epoch_fraction": 0.5, "max_seconds": 3300},
        "model_options": PEDESTRIAN_LOCALITY,
    },
}
FINE_TUNE: dict[str, dict] = {
    # a second stage from the first stage's weights: it stopped at 50 epochs still improving slowly
    "fqa-fqa-ethucy": {
        "dataset": "fqa_ethucy",
        "init_model": "fqa-fqa-ethucy",
        "training": {
            "epoch_fraction": 0.25,
            "max_epochs": 20,
            "min_epochs": 0,
            "patience": 6,
            "learning_rate": 2e-4,
            "burn_in": False,
        },
    },
}
STILL_PEDESTRIAN = {"rotations": 1, "still_distance": round(0.1 / ETH_UCY_SCALE, 5)}
SERVED: dict[str, dict] = {
    "fqa-ngsim": {"still_distance": round(0.1 / 0.3048 / 25.59353587067071, 5)},
    "fqa-fqa-ethucy": STILL_PEDESTRIAN,
    "fqa-eth-ucy": STILL_PEDESTRIAN,
    **{f"fqa-eth-ucy-{fold}": STILL_PEDESTRIAN for fold in FOLDS},
}
"""config changed after training, for serving, and the splits rescored with it: an agent that moved
under 0.1 m in the observed steps has no heading, so its Δv is zero (`still_distance`; for NGsim
0.1 m had the best validation RMSE of 0.1 / 0.25 / 0.5 / 1 / 2 m, and it lowered the validation ADE
of every fold; BENCHMARKS.md, "The heading frame"). One rollout: the heading frame needs no
rotation averaging (`rotations: 4` served the agent frame's models, BENCHMARKS.md, "Locality")."""
DESCRIPTIONS = {
    "fqa-eth-ucy": "FQA on the training splits of all eight ETH-UCY scenes (metres), for general use.",
    "fqa-ngsim": "FQA on the thesis's NGsim split (normalised units × 25.59 = feet).",
    "fqa-fqa-ethucy": "FQA on the thesis's ETH-UCY split (chapter 4 protocol, metres).",
}


class PrintingContext(NullContext):
    """Library context that prints each epoch's progress line (to follow long runs)."""

    def progress(self, fraction: float, message: str, metrics: dict[str, float]) -> None:
        print(f"  {fraction:5.1%} {message}", file=sys.stderr, flush=True)


def main() -> None:
    use_settings_folders()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="+", choices=sorted(SHIPPED))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--fine-tune", action="store_true", help="run the second stage (FINE_TUNE) only")
    parser.add_argument("--out", type=Path, default=ROOT / "models")
    parser.add_argument("--serve-only", action="store_true", help="apply SERVED to the checkpoints in --out")
    parser.add_argument("--served", type=json.loads, help="with --serve-only: these config fields, JSON")
    parser.add_argument("--seed", type=int, help="override the recipe's seed")
    parser.add_argument("--training", type=json.loads, default={}, help="training fields to override, JSON")
    parser.add_argument("--model-options", type=json.loads, default={}, help="model fields to override, JSON")
    parser.add_argument("--trajnet", action="store_true", help="score the result on trajnet_dev too")
    parser.add_argument("--adopt", type=Path, help="copy these names' finished models from this directory")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    use_device(resolve_device(os.environ.get("INTERPLAY_TORCH_DEVICE", "auto")))  # as a worker would
    args.out.mkdir(exist_ok=True)
    for name in args.names:
        if args.serve_only:
            serve(name, args.out, SERVED[name] if args.served is None else args.served)
            continue
        if args.adopt is not None:
            adopt(name, args.adopt, args.out)
            continue
        recipe = dict(FINE_TUNE[name] if args.fine_tune else SHIPPED[name])
        recipe["training"] = {**recipe.get("training", {}), **args.training}
        if args.model_options:
            recipe["model_options"] = {**recipe.get("model_options", {}), **args.model_options}
        if args.seed is not None:
            recipe["seed"] = args.seed
        params = TrajectoryTrainInput.model_validate({"name": name, "model": "fqa", **recipe})
        context = PrintingContext()
        started = time.perf_counter()
        output = train_trajectory(params, context)
        checkpoint, info = context.models[name]
        (args.out / f"{name}.pt").write_bytes(checkpoint)
        fold = params.fold
        info["description"] = DESCRIPTIONS.get(
            name, f"FQA for the ETH-UCY {fold} fold: trained and validated on every other scene (metres)."
        )
        info["created_at"] = datetime.now(UTC).isoformat()
        info["job_id"] = None
        write_manifest(args.out, info)
        metrics = {k: v.model_dump(exclude_none=True) for k, v in output.metrics.items()}
        if name in SERVED:  # rescored as served, like the causal RMSE and trajnet_dev below
            serve(name, args.out, SERVED[name])
            served = json.loads((args.out / "manifest.json").read_text())
            metrics = next(entry for entry in served if entry["name"] == name)["metrics"]
        result = {
            "name": name,
            "seed": params.seed,
            "training": args.training,
            "model_options": args.model_options,
            "wall_s": round(time.perf_counter() - started),
            "epochs": output.epochs,
            "best_epoch": output.best_epoch,
            "metrics": metrics,
        }
        model, _ = load_checkpoint(args.out / f"{name}.pt")
        if "test" in output.metrics:  # comparable across frames (the thesis RMSE is not)
            test = load_dataset(params.dataset, "test", fold)
            result["test_causal_rmse"] = round(causal_rmse(model, test), 4)
        if args.trajnet:
            dataset = load_dataset("trajnet_dev", "test", None)
            scored = evaluate(model, dataset.rescaled(info["scale"]))
            result["trajnet_dev"] = {"ade": round(scored["ade"], 4), "fde": round(scored["fde"], 4)}
        print(json.dumps(result), flush=True)


def adopt(name: str, source: Path, out: Path) -> None:
    """Copy `name`'s checkpoint and manifest entry from a scratch `source` directory into `out`."""
    entry = next(e for e in json.loads((source / "manifest.json").read_text()) if e["name"] == name)
    (out / f"{name}.pt").write_bytes((source / f"{name}.pt").read_bytes())
    write_manifest(out, entry)
    print(json.dumps({"name": name, "adopted_from": str(source), "metrics": entry["metrics"]}), flush=True)


def write_manifest(out: Path, info: dict) -> None:
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else []
    manifest = [entry for entry in manifest if entry["name"] != info["name"]] + [info]
    manifest_path.write_text(json.dumps(sorted(manifest, key=lambda e: e["name"]), indent=1) + "\n")


def serve(name: str, out: Path, changes: dict) -> None:
    """Apply config `changes` to the trained checkpoint, rescore its splits, and rewrite both files."""
    model, meta = load_checkpoint(out / f"{name}.pt")
    for field, value in changes.items():
        setattr(model.config, field, value)
    info = next(entry for entry in json.loads((out / "manifest.json").read_text()) if entry["name"] == name)
    for split in info["metrics"]:
        dataset = load_dataset(info["dataset"], split, info["fold"])
        scored = split_metrics(evaluate(model, dataset), dataset)
        info["metrics"][split] = scored.model_dump(exclude_none=True)
    info["config"] = model.describe()["config"]
    (out / f"{name}.pt").write_bytes(checkpoint_bytes(model, meta))
    write_manifest(out, info)
    print(json.dumps({"name": name, "served": changes, "metrics": info["metrics"]}), flush=True)


if __name__ == "__main__":
    main()
