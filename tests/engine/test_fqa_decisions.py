"""FQA's fuzzy decisions, returned from the rollout on request (issue 39, Table 4.3): the same
numbers the attention uses, for the pairs whose messages count, at no cost to `forward`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from engine.trajectories.batch import collate
from engine.trajectories.data import Scene
from engine.trajectories.models import FQA, build_model
from engine.trajectories.models.base import _unit
from tests.engine.test_trajectories import random_scene


def explicit_decisions(model: FQA, hidden: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
    """[n, n, 8] sigmoid(k_srᵀ q_sr + b) from the [pairs, 136] edge features built explicitly."""
    config, n = model.config, position.shape[0]
    s, r = (index.reshape(-1) for index in torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij"))
    p_sr, h_sr = position[s] - position[r], hidden[s] - hidden[r]
    features = torch.cat(
        [position[s], position[r], p_sr, _unit(p_sr), hidden[s], hidden[r], h_sr, _unit(h_sr)], -1
    )
    keys = model.keys(features).view(-1, config.decisions, config.key_dim)
    queries = model.queries(features).view(-1, config.decisions, config.key_dim)
    return torch.sigmoid((keys * queries).sum(-1) + model.decision_bias).view(n, n, -1)


def two_scenes() -> tuple[list[Scene], int]:
    generator = np.random.default_rng(3)
    return [random_scene(generator, 5, steps=12), random_scene(generator, 3, steps=12)], 8


def test_the_rollouts_decisions_are_the_attentions_and_forward_is_unchanged() -> None:
    torch.manual_seed(0)
    model = build_model("fqa")
    assert isinstance(model, FQA)
    scenes, teacher = two_scenes()
    batch = collate(scenes)
    with torch.no_grad():
        alone = model(batch, teacher)
        predicted, decisions, valid = model.rollout_decisions(batch, teacher)
        again = model(batch, teacher)
    assert torch.equal(predicted, alone) and torch.equal(again, alone)
    assert model._recorded is None  # nothing is kept after the call
    steps = batch.steps - 1
    assert decisions.shape == (2, steps, 5, 5, 8) and valid.shape == (2, steps, 5, 5)
    assert ((decisions > 0) & (decisions < 1)).all()
    # valid: no self-pairs, none with the second scene's padding slots, none with the late entrant
    # (slot 0) before it appears
    assert not valid.diagonal(dim1=2, dim2=3).any()
    assert not valid[1, :, 3:].any() and not valid[1, :, :, 3:].any()
    assert not valid[0, :3, 0].any() and not valid[0, :3, :, 0].any() and valid[0, 5, 0, 1]
    # step 0 of the first scene from the formulas: hidden states after the first LSTM step
    position = batch.positions[:5, 0]
    zeros = position.new_zeros(5, model.config.hidden)
    with torch.no_grad():
        hidden, _ = model.cell(position, (zeros, zeros))
        expected = explicit_decisions(model, hidden, position)
    present = batch.mask[:5, 0]
    pairs = present[:, None] & present[None, :] & ~torch.eye(5, dtype=torch.bool)
    assert torch.equal(valid[0, 0], pairs)
    assert torch.allclose(decisions[0, 0][pairs], expected[pairs], atol=1e-5)


def test_human_knowledge_adds_its_decision_and_rotations_average_the_copies() -> None:
    torch.manual_seed(1)
    scenes, teacher = two_scenes()
    batch = collate(scenes)
    for options, width in (({"human_knowledge": True}, 9), ({"rotations": 3, "center": True}, 8)):
        model = build_model("fqa", options)
        assert isinstance(model, FQA)
        with torch.no_grad():
            predicted, decisions, valid = model.rollout_decisions(batch, teacher)
            assert torch.allclose(predicted, model(batch, teacher))
        assert decisions.shape == (2, batch.steps - 1, 5, 5, width) and valid.shape[:2] == (
            2,
            batch.steps - 1,
        )


def test_lone_agents_have_no_pairs_and_variants_without_decisions_say_so() -> None:
    lone = collate([random_scene(np.random.default_rng(5), 1, steps=6)])
    model = build_model("fqa")
    assert isinstance(model, FQA)
    _, decisions, valid = model.rollout_decisions(lone, 3)
    assert decisions.shape == (1, 5, 1, 1, 8) and not valid.any()
    for options in ({"use_decisions": False}, {"interactions": False}, {"inert": True}):
        variant = build_model("fqa", options)
        assert isinstance(variant, FQA)
        with pytest.raises(ValueError, match="makes no decisions"):
            variant.rollout_decisions(lone, 3)
