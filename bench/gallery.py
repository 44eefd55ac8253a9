"""docs/gallery/: one test scene per dataset with every model's prediction, drawn by the API's own
comparison renderer (media/render.py, what `POST /v1/predictions/compare` answers).

Usage: python bench/gallery.py [--checkpoints DIR] [--out docs/gallery] [--png]

Models per dataset: constant velocity, the shipped FQA where one was trained on that split, and
every checkpoint `ROW-DATASET-s0.pt` in DIR that `bench/table41.py run ... --checkpoints DIR` wrote
(at most six in a picture: CVM, FQA, then the baselines in Table 4.1's order). The scene: the test
window with the most agents seen at every observed step and at most of the future ones (at most 8,
so the picture stays readable).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.table41 import DATASETS, ROWS  # noqa: E402
from engine.trajectories.checkpoints import load_checkpoint  # noqa: E402
from engine.trajectories.jobs import dataset_splits  # noqa: E402
from engine.trajectories.models import build_model  # noqa: E402
from engine.trajectories.predict import predict_scenes  # noqa: E402
from media.render import MAX_COMPARED, comparison_svg, render_comparison  # noqa: E402
from workers.folders import use_settings_folders  # noqa: E402

SHIPPED = {"fqa_ethucy": "fqa-fqa-ethucy", "fqa_ngsim": "fqa-ngsim"}
MAX_AGENTS = 8


def models_for(dataset: str, checkpoints: Path | None) -> dict[str, tuple]:
    """label -> (model, meta), CVM first."""
    chosen: dict[str, tuple] = {"cvm": (build_model("cvm"), {"scale": 1.0})}
    if dataset in SHIPPED:
        chosen[f"{SHIPPED[dataset]} (shipped)"] = load_checkpoint(ROOT / "models" / f"{SHIPPED[dataset]}.pt")
    for row in ("fqa", *[row for row in ROWS if row != "fqa"]):
        path = None if checkpoints is None else checkpoints / f"{row}-{dataset.replace('_', '-')}-s0.pt"
        if path is not None and path.exists() and len(chosen) < MAX_COMPARED:
            chosen[row] = load_checkpoint(path)
    return chosen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "gallery")
    parser.add_argument("--png", action="store_true", help="also write each picture as PNG")
    args = parser.parse_args()
    use_settings_folders()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    for dataset in DATASETS:
        test = dataset_splits(dataset, None, 0, ("test",))["test"]
        observed_steps = test.observed_steps
        # agents seen at every observed step and most of the future (the thesis's windows have gaps)
        shown = [
            (scene.mask[:, :observed_steps].all(axis=1)) & (scene.mask[:, observed_steps:].mean(axis=1) > 0.5)
            for scene in test.scenes
        ]
        counts = [int(agents.sum()) for agents in shown]
        index = int(np.argmax([count if count <= MAX_AGENTS else MAX_AGENTS - count for count in counts]))
        scene = test.scenes[index]
        keep = np.flatnonzero(shown[index])[:MAX_AGENTS]
        positions = scene.positions[keep].astype(np.float64) * test.scale  # [N, W, 2] data units
        positions[~scene.mask[keep]] = np.nan
        observed, future = positions[:, :observed_steps], positions[:, observed_steps:]
        horizon = future.shape[1]
        truth = [[None if np.isnan(point).any() else point for point in path] for path in future.tolist()]
        predictions = {}
        for label, (model, meta) in models_for(dataset, args.checkpoints).items():
            predictions[label] = predict_scenes(model.eval(), meta, [observed], horizon)[0].tolist()
        title = f"{dataset}: test window {index}, {len(keep)} agents, {horizon} steps predicted"
        picture = comparison_svg(observed.tolist(), truth, predictions, title, test.unit)
        (args.out / f"{dataset}.svg").write_bytes(picture)
        if args.png:
            png = render_comparison(observed.tolist(), truth, predictions, title, test.unit)
            (args.out / f"{dataset}.png").write_bytes(png)
        print(f"{dataset}: {', '.join(predictions)} -> {args.out / f'{dataset}.svg'}", flush=True)


if __name__ == "__main__":
    main()
