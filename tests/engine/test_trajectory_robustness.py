"""Every shipped trajectory model on generated scenes it was not trained on (issue 14): locality, a
crowd of stationary agents, a 200-agent crowd, and equivariance to moving the whole scene.

Scenes are metres (converted to each model's units): walkers at 0.8–1.6 m/s, 0.4 s steps, 8 observed
steps, 12 predicted. A model in the thesis's scene frame (where an agent stands in the scene is an
input) fails these by metres; every shipped model reads each agent in its own frame (BENCHMARKS.md).
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from engine.trajectories.checkpoints import load_checkpoint
from engine.trajectories.data import data_root, load_dataset
from engine.trajectories.models import build_model
from engine.trajectories.predict import predict_scenes
from engine.trajectories.train import evaluate

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = {entry["name"]: entry for entry in json.loads((ROOT / "models" / "manifest.json").read_text())}
METRES_PER_UNIT = {"m": 1.0, "ft": 0.3048}
HORIZON = 12


SHIPPED = sorted(MANIFEST)


@cache
def shipped(name: str) -> tuple[object, dict]:
    return load_checkpoint(ROOT / "models" / f"{name}.pt")


def predict(name: str, scenes_m: list[np.ndarray]) -> list[np.ndarray]:
    """Scenes [N, 8, 2] in metres -> predictions [N, 12, 2] in metres."""
    model, meta = shipped(name)
    metres = METRES_PER_UNIT[meta.get("unit", "m")]
    futures = predict_scenes(model, meta, [scene / metres for scene in scenes_m], HORIZON)  # type: ignore[arg-type]
    return [future * metres for future in futures]


def walkers(
    rng: np.random.Generator, count: int, side_m: float, steps: int = 8, dt: float = 0.4
) -> np.ndarray:
    """[count, steps, 2] straight walks ending uniformly in a side × side square around 0."""
    end = rng.uniform(-side_m / 2, side_m / 2, (count, 2))
    angle = rng.uniform(0, 2 * np.pi, count)
    step = np.stack([np.cos(angle), np.sin(angle)], axis=-1) * (rng.uniform(0.8, 1.6, count) * dt)[:, None]
    return end[:, None] + step[:, None] * (np.arange(steps) - steps + 1)[None, :, None]


def standing(points_m: np.ndarray, steps: int = 8) -> np.ndarray:
    return np.repeat(points_m[:, None], steps, axis=1)


@pytest.mark.parametrize("name", SHIPPED)
def test_an_agent_50_m_away_or_more_changes_no_other_prediction_by_over_1_cm(name: str) -> None:
    rng = np.random.default_rng(0)
    for _ in range(10):
        scene = walkers(rng, int(rng.integers(2, 9)), 20.0)  # within 15 m of the centre
        angle = rng.uniform(0, 2 * np.pi)
        far = walkers(rng, 1, 0.0) + np.array([np.cos(angle), np.sin(angle)]) * rng.uniform(65, 200)
        alone, joined = predict(name, [scene, np.concatenate([scene, far])])
        assert float(np.abs(joined[:-1] - alone).max()) <= 0.01
        late = scene.copy()
        late[0, :4] = np.nan  # an agent that walks in halfway through the observed steps
        alone, joined = predict(name, [late, np.concatenate([late, far])])
        assert float(np.abs(joined[:-1] - alone).max()) <= 0.01


@pytest.mark.parametrize("name", SHIPPED)
def test_stationary_agents_stay_within_30_cm_however_many(name: str) -> None:
    rng = np.random.default_rng(1)
    scenes = [standing(np.array([[0.0, 0.0], [gap, 0.0]])) for gap in (2.0, 20.0, 40.0, 80.0)]
    scenes += [standing(rng.uniform(-25, 25, (count, 2))) for count in (1, 3, 10, 30)]  # 50 × 50 m
    for scene, future in zip(scenes, predict(name, scenes), strict=True):
        drift = np.linalg.norm(future - scene[:, -1:], axis=-1)  # [N, 12]
        assert float(drift.max()) <= 0.3, f"{len(scene)} agents: drift {drift.max():.2f} m"


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_200_agents_stay_finite_and_within_the_training_data_speed(name: str) -> None:
    """Crowds of 200 on 30 × 30 m (~0.2 agents per m²) and on a 100 × 100 m plaza."""
    rng = np.random.default_rng(2)
    crowds = [walkers(rng, 200, side) for side in (30.0, 100.0)]
    metres = METRES_PER_UNIT[MANIFEST[name]["unit"]]
    for crowd, future in zip(crowds, predict(name, crowds), strict=True):
        assert np.isfinite(future).all()
        path = np.concatenate([crowd[:, -1:], future], axis=1)  # [200, 13, 2]
        longest_m = float(np.linalg.norm(np.diff(path, axis=1), axis=-1).max())
        assert longest_m <= MANIFEST[name]["max_step"] * metres


@pytest.mark.parametrize("name", SHIPPED)
def test_moving_the_scene_moves_the_predictions(name: str) -> None:
    """Translation (up to 100 m) exactly, rotation within the model's learned tolerance: 10% of its
    validation ADE (or future RMSE where it has no ADE)."""
    rng = np.random.default_rng(3)
    val = MANIFEST[name]["metrics"]["val"]  # the thesis-protocol models have no ADE: their future RMSE
    tolerance = 0.1 * val.get("ade", val["rmse_future"]) * METRES_PER_UNIT[MANIFEST[name]["unit"]]
    for _ in range(5):
        scene = walkers(rng, int(rng.integers(2, 9)), 15.0)
        shift = rng.uniform(-100, 100, 2)
        angle = rng.uniform(0, 2 * np.pi)
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        base, shifted, turned = predict(name, [scene, scene + shift, scene @ rotation.T])
        assert float(np.abs(shifted - (base + shift)).max()) <= 0.01
        assert float(np.linalg.norm(turned - base @ rotation.T, axis=-1).mean()) <= tolerance


# --- out of distribution: wide-area campus scenes no model trains on ------------------------------

TRAJNET_DEV = data_root() / "trajnet_dev"
needs_trajnet_dev = pytest.mark.skipif(
    not TRAJNET_DEV.is_dir(), reason=f"{TRAJNET_DEV} is not here (its licence keeps it out of the repository)"
)


@needs_trajnet_dev
def test_trajnet_dev_windows_as_its_readme_and_constant_velocity_scores_its_numbers() -> None:
    test = load_dataset("trajnet_dev", "test")
    assert (len(test), test.agents) == (595, 1711)
    metrics = evaluate(build_model("cvm"), test)
    assert metrics["ade"] == pytest.approx(0.764, abs=6e-4)
    assert metrics["fde"] == pytest.approx(1.567, abs=6e-4)
    with pytest.raises(ValueError, match="evaluation only"):
        load_dataset("trajnet_dev", "train")


PEDESTRIAN = [name for name in SHIPPED if MANIFEST[name]["unit"] == "m"]


@needs_trajnet_dev
@pytest.mark.parametrize("name", PEDESTRIAN)
def test_every_pedestrian_model_is_at_least_as_good_as_constant_velocity_on_trajnet_dev(name: str) -> None:
    test = load_dataset("trajnet_dev", "test")
    cvm = evaluate(build_model("cvm"), test)
    ours = evaluate(shipped(name)[0], test)  # type: ignore[arg-type]
    assert ours["ade"] <= cvm["ade"] and ours["fde"] <= cvm["fde"]
    if name == "fqa-eth-ucy":  # the general model should beat it
        assert ours["ade"] < 0.99 * cvm["ade"] and ours["fde"] < 0.99 * cvm["fde"]
