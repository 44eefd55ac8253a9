"""Table 4.3's parts (engine/trajectories/decisions.py): the pair histories and their collision
labels, the AUROC, and the classifiers on a signal with a known answer."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import torch

from engine.trajectories.decisions import (
    RecurrentClassifier,
    WindowClassifier,
    auroc,
    pair_histories,
    train_probe,
)
from engine.trajectories.models import build_model
from engine.trajectories.scenes import split_indices
from engine.trajectories.simulate import synthetic_arrays
from engine.trajectories.simulation import Simulation


@cache
def small_set() -> Simulation:
    return synthetic_arrays("collisions", seed=3, scenes=120, cache_dir=None)


def test_auroc_is_the_share_of_positive_negative_pairs_ranked_right_with_ties_half() -> None:
    generator = np.random.default_rng(0)
    scores = generator.integers(0, 5, 60).astype(float)  # many ties
    labels = generator.random(60) < 0.3
    positives, negatives = scores[labels], scores[~labels]
    brute = np.mean([(p > n) + 0.5 * (p == n) for p in positives for n in negatives])
    assert auroc(scores, labels) == pytest.approx(brute)
    assert auroc(np.arange(4.0), np.array([0, 0, 1, 1], bool)) == 1.0
    assert np.isnan(auroc(np.ones(3), np.zeros(3, bool)))


def test_each_label_is_a_collision_of_that_pair_in_the_next_interval_where_the_pair_is_close() -> None:
    simulation = small_set()
    indices = list(range(len(simulation.exists)))
    distances = pair_histories(None, simulation, indices)
    torch.manual_seed(0)
    decisions = pair_histories(build_model("fqa"), simulation, indices)
    assert decisions.features.shape[:2] == distances.features.shape[:2] and decisions.features.shape[-1] == 8
    assert torch.equal(decisions.labels, distances.labels) and torch.equal(decisions.valid, distances.valid)
    assert ((decisions.features >= 0) & (decisions.features <= 1))[decisions.valid].all()
    labels, valid = distances.labels, distances.valid
    hits = len(simulation.pair_hits)
    assert labels.sum() == 2 * hits  # each collision once per ordered pair, both ways
    assert (labels & ~valid).sum() == 0
    # a colliding pair is far closer at that step than pairs are on average (ball radius 0.05,
    # landmarks up to 0.2: touching within 0.25 plus one step of travel)
    at_hits = distances.features[..., 0][labels]
    assert at_hits.median() < 0.4 < distances.features[..., 0][valid].median()


def test_the_classifiers_learn_a_signal_with_a_known_answer_and_not_one_without() -> None:
    """The distance at a step predicts the collision after it (AUROC near 1); test features dealt to
    the wrong pairs give chance (0.5)."""
    simulation = small_set()
    parts = split_indices(len(simulation.exists), 3)
    splits = {name: pair_histories(None, simulation, parts[name]) for name in ("train", "val", "test")}
    torch.manual_seed(1)
    window = train_probe(WindowClassifier(1, 2), splits["train"], splits["val"], splits["test"], epochs=4)
    recurrent = train_probe(RecurrentClassifier(1), splits["train"], splits["val"], splits["test"], epochs=4)
    assert window.auroc > 0.9 and recurrent.auroc > 0.85
    assert window.accuracy >= window.base_rate_accuracy - 0.005
    assert window.balanced_accuracy > 0.85  # near the pairs that touch, at validation's threshold
    test = splits["test"]  # its features dealt to other pairs: no signal left, whatever was learnt
    order = torch.randperm(len(test.features), generator=torch.Generator().manual_seed(2))
    dealt = type(test)(test.features[order], test.valid, test.labels)
    chance = train_probe(WindowClassifier(1, 2), splits["train"], splits["val"], dealt, epochs=2)
    assert abs(chance.auroc - 0.5) < 0.1
