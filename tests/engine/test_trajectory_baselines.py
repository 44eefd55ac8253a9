"""The thesis's interaction baselines (§4.3.1: Social LSTM, NRI, Graph Networks, GraphSAGE, GAT and
their dce variants) as trajectory.train model kinds: each trains, overfits a tiny set, round-trips
its checkpoint, batches scenes of any size exactly, and the parts with a closed form match it.

They read positions in the scene frame, as the thesis's models do: the shipped models' locality and
equivariance tests (test_trajectory_robustness.py) are failed by metres by any scene-frame model
(BENCHMARKS.md, "Locality"), so they are not run on these. What a scene-frame model can promise is
tested instead: dce edges, Social LSTM's grid, padding and lone agents."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from engine.trajectories.batch import collate
from engine.trajectories.checkpoints import checkpoint_bytes, load_checkpoint
from engine.trajectories.data import Scene, TrajectoryDataset
from engine.trajectories.metrics import counted_steps
from engine.trajectories.models import GAT, GSAGE, MODELS, NRI, SLSTM, build_model
from engine.trajectories.train import TrainConfig, Trainer
from schemas.trajectories import MODEL_OPTIONS, TrajectoryTrainInput

BASELINES = ["slstm", "nri", "gn", "gsage", "gat"]
LOCAL = {"gn": {"edge_distance": 0.5}, "gsage": {"edge_distance": 0.5}, "gat": {"edge_distance": 0.5}}
"""the dce variants: edges only within 0.5 (Social LSTM is local by its grid, NRI is not local)"""


def walkers(generator: np.random.Generator, agents: int, steps: int = 20, spread: float = 0.4) -> Scene:
    """Accelerating walkers (so constant velocity is not exact)."""
    start = generator.normal(scale=spread, size=(agents, 1, 2))
    velocity = generator.normal(scale=0.03, size=(agents, 1, 2))
    acceleration = generator.normal(scale=0.003, size=(agents, 1, 2))
    time = np.arange(steps)[None, :, None]
    positions = (start + velocity * time + acceleration * time**2).astype(np.float32)
    mask = np.ones((agents, steps), bool)
    mask[0, :3] = False  # the first agent enters late
    positions[~mask] = 0
    return Scene(positions, mask)


@pytest.mark.parametrize("kind", [*BASELINES, "fqa", "vlstm", "cvm"])
def test_every_kinds_options_are_its_configs_fields_with_the_same_defaults(kind: str) -> None:
    config_type = MODELS[kind][1]
    options = MODEL_OPTIONS[kind]()
    assert {field.name for field in fields(config_type)} == set(type(options).model_fields)
    assert {
        field.name: getattr(config_type(), field.name) for field in fields(config_type)
    } == options.model_dump()


@pytest.mark.parametrize("kind", BASELINES)
def test_a_train_job_takes_the_kind_and_its_dce_option_and_refuses_anothers(kind: str) -> None:
    TrajectoryTrainInput.model_validate({"model": kind, "model_options": LOCAL.get(kind, {})})
    with pytest.raises(ValueError, match=r"Extra inputs|extra"):
        TrajectoryTrainInput.model_validate({"model": kind, "model_options": {"human_knowledge": True}})


@pytest.mark.parametrize("kind", BASELINES)
def test_each_baseline_trains_an_epoch_overfits_a_tiny_set_and_round_trips_its_checkpoint(kind: str) -> None:
    generator = np.random.default_rng(4)
    scenes = [walkers(generator, count, steps=12) for count in (3, 4)]  # short windows: a cheap test
    tiny = TrajectoryDataset("tiny", "train", scenes, observed_steps=5)
    torch.manual_seed(4)
    model = build_model(kind, LOCAL.get(kind))
    # the inertial pooled models start from a random Δv far off constant velocity: more steps back
    epochs = 60 if kind in ("slstm", "nri", "gn") else 120
    config = TrainConfig(
        max_epochs=epochs,
        min_epochs=0,
        patience=epochs,
        burn_in=False,
        batch_size=1,
        learning_rate=1e-2,
        lr_decay=1.0,
    )
    trainer = Trainer(model, tiny, tiny, config)
    first = trainer.step()
    assert np.isfinite(first["train_loss"]) and np.isfinite(first["val_rmse"])
    while not trainer.done:
        trainer.step()
    # the tiny set fitted: 10x below its first epoch's error, and under constant velocity's
    cvm = Trainer(build_model("cvm"), tiny, tiny, TrainConfig(max_epochs=1, min_epochs=0)).step()["val_mse"]
    assert trainer.best_score < first["val_mse"] / 10
    assert trainer.best_score < cvm
    best = trainer.best_model()
    loaded, meta = load_checkpoint(checkpoint_bytes(best, {"scale": 1.0}))
    assert type(loaded) is type(best) and loaded.config == best.config and meta == {"scale": 1.0}
    batch = collate(scenes)
    with torch.no_grad():
        assert torch.equal(best(batch, 5), loaded(batch, 5))


@pytest.mark.parametrize("kind", BASELINES)
def test_scenes_of_different_sizes_batched_together_predict_as_they_do_alone(kind: str) -> None:
    generator = np.random.default_rng(5)
    torch.manual_seed(5)
    model = build_model(kind).eval()
    scenes = [walkers(generator, count) for count in (1, 5, 3, 8)]
    with torch.no_grad():
        together = model(collate(scenes), 8).view(4, 8, 19, 2)
        for index, scene in enumerate(scenes):
            alone = model(collate([scene]), 8)
            counted = counted_steps(collate([scene]), 8)
            assert torch.allclose(together[index, : scene.agents][counted], alone[counted], atol=1e-5)


@pytest.mark.parametrize("kind", ["slstm", "gsage", "gat"])
def test_an_agent_beyond_the_edges_reach_changes_no_other_prediction(kind: str) -> None:
    """dce (0.5) and Social LSTM's grid (0.5 wide): an agent 50 units away is no one's neighbour.
    Not GN_dce: its global attribute (the mean over every node) still hears the far agent."""
    generator = np.random.default_rng(6)
    torch.manual_seed(6)
    model = build_model(kind, LOCAL.get(kind)).eval()
    near = walkers(generator, 4, spread=0.1)
    far = walkers(generator, 1)
    positions = np.concatenate([near.positions, far.positions + 50 * far.mask[..., None]])
    joined = Scene(positions.astype(np.float32), np.concatenate([near.mask, far.mask]))
    with torch.no_grad():
        alone = model(collate([near]), 8)
        beside = model(collate([joined]), 8)[:4]
        interacting = build_model(kind, LOCAL.get(kind)).eval()(collate([near]), 8)
    counted = counted_steps(collate([near]), 8)
    assert torch.allclose(alone[counted], beside[counted], atol=1e-6)
    assert not torch.allclose(alone, interacting)  # (another model's weights do predict otherwise)


def test_without_dce_a_far_agent_does_reach_the_others_and_gn_dce_hears_it_through_its_global() -> None:
    """The control for the test above: all-pairs edges are not local (the thesis's point for dce),
    and neither is GN with dce edges, whose global state averages every node."""
    generator = np.random.default_rng(7)
    near, far = walkers(generator, 3, spread=0.1), walkers(generator, 1)
    joined = Scene(
        np.concatenate([near.positions, far.positions + 50 * far.mask[..., None]]).astype(np.float32),
        np.concatenate([near.mask, far.mask]),
    )
    for kind, options in (("gn", {}), ("gsage", {}), ("gat", {}), ("nri", {}), ("gn", LOCAL["gn"])):
        torch.manual_seed(7)
        model = build_model(kind, options).eval()
        with torch.no_grad():
            assert not torch.allclose(model(collate([near]), 8), model(collate([joined]), 8)[:3], atol=1e-6)


def test_gsage_pools_the_max_of_its_senders_embeddings_and_gat_weighs_them_by_softmax_heads() -> None:
    torch.manual_seed(8)
    embedded = torch.relu(torch.randn(2, 4, 32))  # [S, n, E]
    weight = torch.ones(2, 4, 4) - torch.eye(4)
    weight[1, 2] = 0  # scene 1's agent 2 sends nothing
    weight[1, :, 3] = 0  # and its agent 3 hears no one
    sage, gat = GSAGE(), GAT()
    pooled, attended = sage.pool(embedded, weight), gat.pool(embedded, weight)
    for scene in range(2):
        for receiver in range(4):
            senders = [s for s in range(4) if weight[scene, s, receiver] > 0]
            if not senders:
                assert not pooled[scene, receiver].any() and not attended[scene, receiver].any()
                continue
            assert torch.allclose(pooled[scene, receiver], embedded[scene, senders].amax(0))
            scores = torch.nn.functional.leaky_relu(
                gat.score_sender(embedded[scene, senders]) + gat.score_receiver(embedded[scene, receiver]),
                0.2,
            )  # [senders, K]
            alpha = torch.softmax(scores, dim=0)
            expected = (alpha[:, :, None] * embedded[scene, senders][:, None, :]).amax(0).mean(0)
            assert torch.allclose(attended[scene, receiver], expected, atol=1e-6)


def test_social_lstm_sums_each_neighbours_hidden_state_into_its_grid_cell() -> None:
    model = SLSTM()  # grid 4 over 0.5: cells of 0.125, the receiver at the grid's centre
    positions = torch.tensor([[0.0, 0.0], [0.1, 0.2], [-0.2, -0.05], [0.3, 0.0], [0.12, 0.18]])
    hidden = torch.randn(5, 40)
    present = torch.tensor([True, True, True, True, False])
    batch = collate([Scene(np.zeros((5, 2, 2), np.float32), np.ones((5, 2), bool))])
    social = model.social_tensor(hidden, positions, present, batch).view(5, 16, 40)
    expected = torch.zeros(16, 40)
    # agent 0's neighbours: 1 at (0.1, 0.2) -> cell (2, 3); 2 at (-0.2, -0.05) -> cell (0, 1);
    # 3 at 0.3 is outside the ±0.25 grid; 4 is absent
    expected[2 * 4 + 3] += hidden[1]
    expected[0 * 4 + 1] += hidden[2]
    assert torch.allclose(social[0], expected)


def test_nri_infers_one_edge_type_per_pair_at_evaluation_and_samples_with_a_kl_in_training() -> None:
    generator = np.random.default_rng(9)
    batch = collate([walkers(generator, 4)])
    torch.manual_seed(9)
    model = NRI()
    logits, seen = model.edge_distribution(batch, 8)
    assert logits.shape == (1, 4, 4, 3) and seen.sum() == 12  # every ordered pair of 4, no self-edges
    model.eval()
    edges = model.prepare(batch, 8)["edges"]
    assert torch.equal(edges.sum(-1), torch.ones(1, 4, 4)) and set(edges.unique().tolist()) == {0.0, 1.0}
    assert model.penalty() is None
    model.train()
    sampled = model.prepare(batch, 8)["edges"]
    assert torch.allclose(sampled.sum(-1), torch.ones(1, 4, 4)) and model.penalty() is not None
    assert float(model.penalty()) > 0  # type: ignore[arg-type]
    with torch.no_grad():  # uniform logits: the KL to the uniform prior is 0
        model.edge_logits.weight.zero_()
        model.edge_logits.bias.zero_()
    model.prepare(batch, 8)
    assert float(model.penalty()) == pytest.approx(0.0, abs=1e-9)  # type: ignore[arg-type]
