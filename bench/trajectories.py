"""Trajectory models × datasets through the `trajectory.train` handler, next to Table 4.1.

Usage: python bench/trajectories.py RUN [RUN ...] [--model-options JSON]   where RUN is
`dataset:model[:option=value,...]`, e.g. `fqa_ethucy:vlstm`, `charges:fqa:epoch_fraction=0.5`, or
`cvm` rows with `dataset:cvm`. Training options (`TrainingParams` fields) follow the model;
`--model-options` gives the model's config fields to every trained run as one JSON object (JSON has
colons, which the RUN syntax splits on), e.g. `--model-options '{"frame": "agent"}'`. Each run prints
one Markdown row.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from engine.jobs import NullContext
from engine.trajectories.jobs import evaluate_trajectory, train_trajectory
from schemas.trajectories import TrajectoryEvaluateInput, TrajectoryTrainInput
from workers.folders import use_settings_folders

THESIS = {  # Table 4.1 / 4.2 RMSE: ETH-UCY, Collisions, NGsim, Charges
    "fqa": {"fqa_ethucy": 0.540, "collisions": 0.176, "fqa_ngsim": 5.071, "charges": 0.409},
    "vlstm": {"fqa_ethucy": 0.576, "collisions": 0.245, "fqa_ngsim": 5.972, "charges": 0.533},
    "cvm": {"fqa_ethucy": 0.576, "collisions": 0.519, "fqa_ngsim": 6.159, "charges": 0.778},
}


def parse(run: str) -> tuple[str, str, dict]:
    dataset, model, *rest = run.split(":")
    options = {}
    for item in ",".join(rest).split(",") if rest else []:
        key, value = item.split("=")
        options[key] = json.loads(value)
    return dataset, model, options


def main() -> None:
    use_settings_folders()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", metavar="RUN", help="dataset:model[:option=value,...]")
    parser.add_argument("--model-options", type=json.loads, default={}, help="model config fields, JSON")
    args = parser.parse_args()
    if not isinstance(args.model_options, dict):
        parser.error("--model-options must be a JSON object")
    torch.set_num_threads(1)
    print("| dataset | model | test RMSE | future RMSE | ADE | FDE | thesis | val RMSE | epochs | train s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        dataset, model, options = parse(run)
        started = time.perf_counter()
        if model == "cvm":
            out = evaluate_trajectory(
                TrajectoryEvaluateInput(model="cvm", dataset=dataset, splits=["val", "test"]), NullContext()
            )
            metrics, epochs, seconds = out.metrics, 0, 0.0
        else:
            model_options = {**args.model_options, **options.pop("model_options", {})}
            params = TrajectoryTrainInput.model_validate(
                {"dataset": dataset, "model": model, "model_options": model_options, "training": options}
            )
            out = train_trajectory(params, NullContext())
            metrics, epochs, seconds = out.metrics, out.epochs, out.train_seconds
        test, val = metrics.get("test"), metrics["val"]

        def show(value: float | None) -> str:
            return "-" if value is None else f"{value:.3f}"

        print(
            f"| {dataset} | {model}{' ' + json.dumps(options) if options else ''}"
            f"{' ' + json.dumps(args.model_options) if args.model_options and model != 'cvm' else ''} "
            f"| {show(test.rmse if test else None)} "
            f"| {show(test.rmse_future if test else None)} | {show(test.ade if test else None)} "
            f"| {show(test.fde if test else None)} | {THESIS.get(model, {}).get(dataset, '-')} "
            f"| {show(val.rmse)} | {epochs} | {seconds:.0f} |",
            flush=True,
        )
        del started


if __name__ == "__main__":
    main()
