"""Issue 14's drift table: standing agents predicted 12 steps ahead by shipped (or given) models.

Usage: python bench/locality.py [--ungated] [NAME_OR_CHECKPOINT ...]   (default: fqa-eth-ucy)

Every agent stands still for 8 observed steps, so any predicted motion is drift. Scenes are in
metres, converted to each model's units: two agents 2 / 20 / 40 / 80 m apart, and 1 / 3 / 10 / 30 /
100 agents placed uniformly over 50 × 50 m (seeded). In-process through `predict_scenes`, the
predictor's code path. Prints one markdown row per scene, a column per model. `--ungated` serves
the models without `still_distance`, to see what the network itself does with standing agents (the
gate holds every one of them still).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from engine.trajectories.checkpoints import load_checkpoint  # noqa: E402
from engine.trajectories.predict import predict_scenes  # noqa: E402

METRES_PER_UNIT = {"m": 1.0, "ft": 0.3048}
HORIZON = 12


def scenes_m() -> list[tuple[str, np.ndarray]]:
    """(label, [N, 8, 2] standing agents in metres)."""
    rng = np.random.default_rng(1)
    standing = lambda points: np.repeat(points[:, None], 8, axis=1)  # noqa: E731
    rows = []
    for gap in (2, 20, 40, 80):
        rows.append((f"two agents {gap} m apart", standing(np.array([[0.0, 0.0], [gap, 0.0]]))))
    for count in (1, 3, 10, 30, 100):
        label = f"{count} agents over 50 × 50 m" if count > 1 else "one agent alone"
        rows.append((label, standing(rng.uniform(-25, 25, (count, 2)))))
    return rows


def drifts(source: str, scenes: list[np.ndarray], ungated: bool) -> list[np.ndarray]:
    """Each agent's largest distance (m) from where it stood, over the 12 predicted steps."""
    path = Path(source) if source.endswith(".pt") else ROOT / "models" / f"{source}.pt"
    model, meta = load_checkpoint(path)
    if ungated and hasattr(model.config, "still_distance"):
        model.config.still_distance = None
    metres = METRES_PER_UNIT[meta.get("unit", "m")]
    futures = predict_scenes(model, meta, [scene / metres for scene in scenes], HORIZON)
    return [
        np.linalg.norm(future * metres - scene[:, -1:], axis=-1).max(axis=1)
        for scene, future in zip(scenes, futures, strict=True)
    ]


def main() -> None:
    torch.set_num_threads(1)
    ungated = "--ungated" in sys.argv[1:]
    sources = [argument for argument in sys.argv[1:] if argument != "--ungated"] or ["fqa-eth-ucy"]
    labelled = scenes_m()
    columns = [drifts(source, [scene for _, scene in labelled], ungated) for source in sources]
    print("| scene (standing 8 steps), drift after 12 steps | " + " | ".join(sources) + " |")
    print("|---" * (len(sources) + 1) + "|")
    for index, (label, _) in enumerate(labelled):
        cells = []
        for column in columns:
            drift = column[index]
            if len(drift) <= 2:
                cells.append(", ".join(f"{value:.2f} m" for value in drift))
            else:
                cells.append(f"mean {drift.mean():.2f} m, max {drift.max():.2f} m")
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
