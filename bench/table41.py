"""Tables 4.1 and 4.2: every model of the thesis on its datasets, seeds, mean ± sd beside the thesis.

Usage: python bench/table41.py run CELL [CELL ...] [--seeds 0,1,2] [--out FILE] [--checkpoints DIR]
       python bench/table41.py table [--out FILE] [--metric rmse|rmse_future|ade|fde]

A CELL is `dataset:row[:option=value,...]` with a row of `ROWS` (`fqa_ngsim:gat_dce`,
`collisions:gn:epoch_fraction=0.25`); options are `TrainingParams` fields. Each training goes
through the `trajectory.train` handler (SPEC §4's protocol: at least 50 epochs, patience 10, burn-in)
on one torch thread and appends one JSON line to FILE (default bench/results/table41.jsonl, checked
in); a cell and seed already in FILE is skipped, so an interrupted grid resumes. `table` prints the
Markdown tables from FILE: one row per model, one column per dataset, the test metric (the thesis's
all-steps RMSE by default) mean ± sd over seeds (n), the thesis's number beside it (its RMSE) and the
wall time per training.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from engine.jobs import NullContext  # noqa: E402
from engine.trajectories.jobs import evaluate_trajectory, train_trajectory  # noqa: E402
from schemas.trajectories import TrajectoryEvaluateInput, TrajectoryTrainInput  # noqa: E402
from workers.folders import use_settings_folders  # noqa: E402

DATASETS = ["fqa_ethucy", "collisions", "fqa_ngsim", "charges", "nba"]
"""Table 4.1's columns (ETH-UCY is the thesis's split, fqa_ethucy; NBA is the 158-window sample)"""

ROWS: dict[str, tuple[str, dict[str, Any]]] = {
    "vlstm": ("vlstm", {}),
    "slstm": ("slstm", {}),
    "nri": ("nri", {}),
    "gn": ("gn", {}),
    "gsage": ("gsage", {}),
    "gat": ("gat", {}),
    "fqa": ("fqa", {}),
    "inert": ("cvm", {}),
    "noIntr": ("fqa", {"interactions": False}),
    "noDec": ("fqa", {"use_decisions": False}),
    "fqa_dce": ("fqa", {"edge_distance": 0.5}),
    "fqa_hk": ("fqa", {"human_knowledge": True}),
    "gn_dce": ("gn", {"edge_distance": 0.5}),
    "gsage_dce": ("gsage", {"edge_distance": 0.5}),
    "gat_dce": ("gat", {"edge_distance": 0.5}),
}
"""row -> (model kind, model options): Table 4.1 then Table 4.2 (inert is constant velocity)"""

THESIS: dict[str, list[float]] = {  # SPEC §4 "Reported", in DATASETS' order
    "vlstm": [0.576, 0.245, 5.972, 0.533, 6.377],
    "slstm": [0.690, 0.211, 6.453, 0.485, 6.246],
    "nri": [0.778, 0.254, 7.491, 0.557, 5.919],
    "gn": [0.577, 0.234, 5.901, 0.508, 5.568],
    "gsage": [0.590, 0.238, 5.582, 0.522, 5.657],
    "gat": [0.575, 0.237, 6.100, 0.524, 6.166],
    "fqa": [0.540, 0.176, 5.071, 0.409, 5.449],
    "inert": [0.576, 0.519, 6.159, 0.778, 13.60],
    "noIntr": [0.549, 0.236, 5.756, 0.523, 6.038],
    "noDec": [0.539, 0.234, 5.616, 0.505, 5.518],
    "fqa_dce": [0.532, 0.175, 5.814, 0.416, 5.733],
    "fqa_hk": [0.541, 0.177, 4.801, 0.396, 5.457],
    "gn_dce": [0.572, 0.227, 5.714, 0.451, 5.553],
    "gsage_dce": [0.579, 0.231, 5.901, 0.456, 5.898],
    "gat_dce": [0.571, 0.232, 5.936, 0.460, 5.938],
}
DEFAULT_OUT = ROOT / "bench" / "results" / "table41.jsonl"


def parse(cell: str) -> tuple[str, str, dict[str, Any]]:
    dataset, row, *rest = cell.split(":")
    if dataset not in DATASETS or row not in ROWS:
        raise SystemExit(f"unknown cell {cell!r}: datasets {DATASETS}, rows {sorted(ROWS)}")
    training = {}
    for item in ",".join(rest).split(",") if rest else []:
        key, value = item.split("=")
        training[key] = json.loads(value)
    return dataset, row, training


def done(out: Path) -> set[tuple[str, int]]:
    if not out.exists():
        return set()
    return {(entry["cell"], entry["seed"]) for entry in map(json.loads, out.read_text().splitlines())}


def run_cell(cell: str, seed: int, checkpoints: Path | None) -> dict[str, Any]:
    dataset, row, training = parse(cell)
    kind, options = ROWS[row]
    started = time.perf_counter()
    if kind == "cvm":
        out = evaluate_trajectory(
            TrajectoryEvaluateInput(model="cvm", dataset=dataset, splits=["val", "test"], seed=seed),
            NullContext(),
        )
        metrics, epochs, best_epoch = out.metrics, 0, 0
    else:
        params = TrajectoryTrainInput.model_validate(
            {
                "dataset": dataset,
                "model": kind,
                "model_options": options,
                "training": training,
                "seed": seed,
                "name": f"{row}-{dataset.replace('_', '-')}-s{seed}",
            }
        )
        context = NullContext()
        trained = train_trajectory(params, context)
        metrics, epochs, best_epoch = trained.metrics, trained.epochs, trained.best_epoch
        if checkpoints is not None:
            checkpoints.mkdir(parents=True, exist_ok=True)
            (checkpoints / f"{trained.model}.pt").write_bytes(context.models[trained.model][0])
    return {
        "cell": cell,
        "dataset": dataset,
        "row": row,
        "training": training,
        "seed": seed,
        "metrics": {split: value.model_dump() for split, value in metrics.items()},
        "epochs": epochs,
        "best_epoch": best_epoch,
        "wall_seconds": round(time.perf_counter() - started, 1),
    }


def table(out: Path, metric: str = "rmse") -> str:
    entries = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    by_cell: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for entry in entries:
        by_cell.setdefault((entry["row"], entry["dataset"]), []).append(entry)
    lines = [
        "| model | " + " | ".join(DATASETS) + " |",
        "|---|" + "---|" * len(DATASETS),
    ]
    for row in ROWS:
        cells = []
        for index, dataset in enumerate(DATASETS):
            runs = by_cell.get((row, dataset), [])
            thesis = THESIS[row][index]
            if not runs:
                cells.append(f"— ({thesis})")
                continue
            values = [run["metrics"]["test"][metric] for run in runs]
            mean = statistics.fmean(values)
            spread = f" ± {statistics.stdev(values):.3f}" if len(values) > 1 else ""
            wall = statistics.fmean(run["wall_seconds"] for run in runs)
            fraction = runs[0]["training"].get("epoch_fraction")
            note = ", ¼" if fraction == 0.25 else f", {fraction}" if fraction else ""
            cells.append(f"{mean:.3f}{spread} (n={len(values)}{note}; {wall:.0f} s) ({thesis})")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["run", "table"])
    parser.add_argument("cells", nargs="*", metavar="CELL")
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--checkpoints", type=Path, default=None, help="also write each model's .pt here")
    parser.add_argument(
        "--metric",
        default="rmse",
        choices=["rmse", "rmse_future", "ade", "fde"],
        help="table: the test metric",
    )
    args = parser.parse_args()
    if args.command == "table":
        print(table(args.out, args.metric))
        return
    use_settings_folders()
    torch.set_num_threads(1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    seeds = [int(seed) for seed in args.seeds.split(",")]
    for cell in args.cells:
        parse(cell)  # every cell checked before the first training
    for seed in seeds:
        for cell in args.cells:
            if (cell, seed) in done(args.out):
                continue
            entry = run_cell(cell, seed, args.checkpoints)
            with args.out.open("a") as handle:
                handle.write(json.dumps(entry) + "\n")
            test = entry["metrics"].get("test") or {}
            print(
                f"{cell} seed {seed}: test RMSE {test.get('rmse')}, {entry['epochs']} epochs, "
                f"{entry['wall_seconds']} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
