"""The shipped forest policies (`models/policies.json`, written by bench/train_policies.py): each
loads as its manifest says and reproduces the held-out scores recorded there; the held-out forests
and the test forests G1–G10 were never trained on."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from engine.jobs.policy import forest_game, generated_forests
from engine.solvers.forest_exploitability import exploitability
from engine.solvers.forest_policy import load_policy, policy_strategy
from schemas.forests import ForestParams
from schemas.policies import GENERATED_TEST_SEEDS

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = json.loads((ROOT / "models" / "policies.json").read_text())


def test_the_m1_and_m8_policies_are_shipped_within_the_repositorys_file_limit() -> None:
    """m = n = 8 fits since its net pools before the dense layer (`ForestCNN.pool`): 2.7 MB where
    the thesis's net is 24 MB, over the repository's 5 MB per file."""
    shipped = {(entry["guards"], entry["lumberjacks"]) for entry in MANIFEST}
    assert {(1, 1), (8, 8)} <= shipped
    for entry in MANIFEST:
        assert (ROOT / "models" / f"{entry['name']}.pt").stat().st_size < 5_000_000, entry["name"]


@pytest.mark.parametrize("entry", MANIFEST, ids=[entry["name"] for entry in MANIFEST])
def test_a_shipped_policy_reproduces_its_recorded_held_out_scores(entry: dict) -> None:
    net, meta = load_policy((ROOT / "models" / f"{entry['name']}.pt").read_bytes())
    assert (meta["guards"], meta["lumberjacks"], meta["game"]) == (
        entry["guards"],
        entry["lumberjacks"],
        entry["game"],
    )
    params = ForestParams(**entry["game"])
    recorded = {
        key.split(":", 1)[1]: value
        for key, value in entry["metrics"].items()
        if key.startswith("validation:")
    }
    assert len(recorded) >= 10
    seeds = [int(label.split(":")[1]) for label in recorded]
    assert min(seeds) > GENERATED_TEST_SEEDS  # never the test forests' seeds
    kinds = list(dict.fromkeys(label.split(":")[0] for label in recorded))
    held_out = dict(generated_forests(kinds, min(seeds), len(recorded)))
    assert set(held_out) == set(recorded)
    for label in list(recorded)[:3]:  # three of them: the exact search at m = 8 takes seconds each
        game = forest_game(held_out[label], entry["guards"], entry["lumberjacks"], params)
        epsilon = exploitability(game, policy_strategy(net, game, params.samples, params.seed)).total
        assert epsilon == pytest.approx(recorded[label]["exploitability"], rel=1e-3), label
