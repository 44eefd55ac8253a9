"""The shipped checkpoints (trained by the project's own pipeline, `bench/ship_models.py`) against the
test splits: each scores what `models/manifest.json` records, the thesis-split models reach Table
4.1's FQA numbers and beat constant velocity, and the ETH and HOTEL fold models score as published
in BENCHMARKS.md (no better than constant velocity on HOTEL: the honest number, not a target)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from engine.trajectories.checkpoints import load_checkpoint
from engine.trajectories.data import load_dataset
from engine.trajectories.models import build_model
from engine.trajectories.train import causal_rmse, evaluate

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "trajectories"
MANIFEST = {entry["name"]: entry for entry in json.loads((ROOT / "models" / "manifest.json").read_text())}


def shipped_test_metrics(name: str, dataset: str, fold: str | None = None) -> tuple[dict, dict, dict]:
    """(the shipped model's test metrics, constant velocity's, the manifest's record)."""
    test = load_dataset(dataset, "test", fold, data_root=FIXTURES)
    model, _ = load_checkpoint(ROOT / "models" / f"{name}.pt")
    return evaluate(model, test), evaluate(build_model("cvm"), test), MANIFEST[name]["metrics"]["test"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "dataset", "thesis_fqa", "thesis_best_baseline", "thesis_inertia"),
    [("fqa-fqa-ethucy", "fqa_ethucy", 0.540, 0.575, 0.576), ("fqa-ngsim", "fqa_ngsim", 5.071, 5.582, 6.159)],
)
def test_the_shipped_thesis_models_come_within_2_5_percent_of_table_4_1_and_beat_its_baselines(
    name: str, dataset: str, thesis_fqa: float, thesis_best_baseline: float, thesis_inertia: float
):
    """Table 4.1's FQA within 2.5%, and better than its best baseline (GAT on ETH-UCY, GSAGE on
    NGsim). Not at or under it on ETH-UCY: the thesis's split is five scenes split in time, where a
    scene-frame model can learn each scene's walkways, and the local (heading frame, 5 m) model that
    is safe on other scenes gives up 2% there (BENCHMARKS.md, "The heading frame")."""
    fqa, inertia, recorded = shipped_test_metrics(name, dataset)
    assert fqa["rmse"] == pytest.approx(recorded["rmse"], rel=1e-4)
    # causal: the agent and heading frames' all-steps RMSE sees the last observed step early
    model, _ = load_checkpoint(ROOT / "models" / f"{name}.pt")
    causal = causal_rmse(model, load_dataset(dataset, "test", data_root=FIXTURES))
    assert causal <= 1.025 * thesis_fqa
    assert causal < thesis_best_baseline
    assert inertia["rmse"] == pytest.approx(thesis_inertia, abs=0.012)  # Table 4.2's inert row
    assert causal < 0.96 * inertia["rmse"]  # the thesis: 6% under; ours 4% (ETH-UCY), 21% (NGsim)


@pytest.mark.parametrize("fold", ["eth", "hotel"])
def test_the_shipped_fold_models_score_what_benchmarks_records(fold: str):
    fqa, inertia, recorded = shipped_test_metrics(f"fqa-eth-ucy-{fold}", "eth_ucy", fold)
    assert fqa["ade"] == pytest.approx(recorded["ade"], rel=1e-4)
    assert fqa["fde"] == pytest.approx(recorded["fde"], rel=1e-4)
    assert fqa["agents"] == inertia["agents"]  # the same agents, so the ratio in BENCHMARKS.md holds
