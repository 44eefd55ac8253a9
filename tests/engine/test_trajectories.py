"""Trajectory data, models and training: loader counts and constant-velocity numbers against
data/README.md's independently reproduced values, FQA's exact shape, batching and checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from engine.trajectories.batch import chunks, collate
from engine.trajectories.checkpoints import FORMAT_VERSION, checkpoint_bytes, load_checkpoint
from engine.trajectories.data import Scene, TrajectoryDataset, load_dataset, parse_rows, rows_dataset
from engine.trajectories.metrics import counted_steps, masked_mse
from engine.trajectories.models import FQA, build_model
from engine.trajectories.models.base import _unit
from engine.trajectories.models.fqa import _split_edge_weight
from engine.trajectories.predict import predict_scenes
from engine.trajectories.train import TrainConfig, Trainer, augmented, causal_rmse, evaluate
from tests.engine.fixtures_engine import straight_walker_rows

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "trajectories"


def cvm_metrics(dataset: TrajectoryDataset) -> dict[str, float]:
    return evaluate(build_model("cvm"), dataset)


def test_fqa_ethucy_test_split_matches_the_thesis_protocol_counts_and_inertia_rmse():
    test = load_dataset("fqa_ethucy", "test", data_root=FIXTURES)
    assert len(test) == 476  # windows keeping at least one agent (data/README.md)
    metrics = cvm_metrics(test)
    assert metrics["rmse"] == pytest.approx(0.576, abs=0.0006)  # Table 4.2, FQA_inert


def test_fqa_ngsim_test_split_matches_the_thesis_protocol_counts_and_inertia_rmse():
    test = load_dataset("fqa_ngsim", "test", data_root=FIXTURES)
    assert 840 <= len(test) <= 860  # "about 850 test windows" (data/README.md)
    assert all(scene.steps == 21 for scene in test.scenes)
    assert cvm_metrics(test)["rmse"] == pytest.approx(6.155, abs=0.008)  # 6.15-6.16; thesis 6.159


@pytest.mark.parametrize(
    ("fold", "agents", "ade", "fde"), [("eth", 181, 0.99, 2.23), ("hotel", 1053, 0.32, 0.62)]
)
def test_eth_ucy_folds_reproduce_agent_counts_and_constant_velocity_errors(fold, agents, ade, fde):
    test = load_dataset("eth_ucy", "test", fold, data_root=FIXTURES)
    assert test.agents == agents
    assert all(scene.steps == 20 and scene.mask.all() and scene.agents >= 2 for scene in test.scenes)
    metrics = cvm_metrics(test)
    assert metrics["ade"] == pytest.approx(ade, abs=0.006)
    assert metrics["fde"] == pytest.approx(fde, abs=0.006)
    assert metrics["agents"] == agents


def test_fqa_has_the_reference_codes_parameter_count_and_its_variants_match_it():
    count = lambda model: sum(p.numel() for p in model.parameters())  # noqa: E731
    assert count(build_model("fqa")) == 28_256  # SPEC §4, response width 41
    no_decisions = count(build_model("fqa", {"use_decisions": False}))
    assert abs(no_decisions - 28_256) / 28_256 < 0.01  # NoDec: "same parameter count"
    assert count(build_model("fqa", {"human_knowledge": True})) > 28_256  # the 9th decision's responses
    with pytest.raises(ValueError, match="unknown fqa options"):
        build_model("fqa", {"hiden": 3})


def naive_attention(model: FQA, hidden, position, present, own=None, heading=None):
    """The thesis's formulas with the [pairs, 136] edge features built explicitly; `own`: what each
    agent reads as its own position (p_s, p_r), its position in the scene if not given; `heading`
    [n, 2] (cos, sin): p_sr read in the receiver's frame."""
    config = model.config
    own = position if own is None else own
    n = position.shape[0]
    s, r = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    s, r = s.reshape(-1), r.reshape(-1)
    p_sr, h_sr = position[s] - position[r], hidden[s] - hidden[r]
    if heading is not None:  # rotate by minus the receiver's angle
        cos, sin = heading[r, 0:1], heading[r, 1:2]
        p_sr = torch.cat([cos * p_sr[:, :1] + sin * p_sr[:, 1:], cos * p_sr[:, 1:] - sin * p_sr[:, :1]], -1)
    features = torch.cat([own[s], own[r], p_sr, _unit(p_sr), hidden[s], hidden[r], h_sr, _unit(h_sr)], -1)
    keys = model.keys(features).view(-1, config.decisions, config.key_dim)
    queries = model.queries(features).view(-1, config.decisions, config.key_dim)
    decisions = torch.sigmoid((keys * queries).sum(-1) + model.decision_bias)
    response_input = torch.cat([p_sr, hidden[s]], -1)
    yes = model.yes(response_input).view(-1, config.decisions, config.response_dim)
    no = model.no(response_input).view(-1, config.decisions, config.response_dim)
    responses = (decisions[..., None] * yes + (1 - decisions[..., None]) * no).flatten(1)
    weight = present[s].float() * (s != r).float()
    messages = model.message(responses) * weight[:, None]
    pooled = messages.view(n, n, -1).amax(dim=0)  # over senders
    return model.attend(pooled) * present[:, None].float()


@pytest.mark.parametrize("frame", ["scene", "agent", "heading"])
def test_fqa_attention_equals_the_formulas_built_from_explicit_edge_features(frame: str):
    torch.manual_seed(0)
    model = build_model("fqa", {"frame": frame})
    agents = 6
    position, hidden = torch.randn(agents, 2), torch.randn(agents, 32)
    own = position if frame == "scene" else position - torch.randn(agents, 2)  # displacements from anchors
    present = torch.tensor([True, True, False, True, True, True])
    walks = np.cumsum(np.random.default_rng(0).normal(size=(agents, 3, 2)), axis=1).astype(np.float32)
    batch = collate([Scene(walks, np.ones((agents, 3), bool))])
    zeros = torch.zeros(agents, 2)
    prepared = model.prepare(batch, 3)
    heading = prepared.get("heading")
    if frame == "heading":  # each agent's heading: its walk's first-to-last direction
        moved = torch.from_numpy(walks[:, -1] - walks[:, 0])
        assert torch.allclose(heading, moved / moved.norm(dim=-1, keepdim=True), atol=1e-6)
    fast = model._attention(hidden, position, own, present, zeros, batch, prepared)
    assert torch.allclose(fast, naive_attention(model, hidden, position, present, own, heading), atol=1e-5)
    sender, receiver, _ = _split_edge_weight(model.keys.weight, 32)
    assert sender.shape == receiver.shape == (32, 36)  # on [x, d, h]


def random_scene(generator: np.random.Generator, agents: int, steps: int = 20) -> Scene:
    start = generator.normal(size=(agents, 1, 2))
    velocity = generator.normal(scale=0.05, size=(agents, 1, 2))
    positions = (start + velocity * np.arange(steps)[None, :, None]).astype(np.float32)
    mask = np.ones((agents, steps), bool)
    mask[0, :3] = False  # the first agent enters late
    positions[~mask] = 0
    return Scene(positions, mask)


def test_scenes_of_different_sizes_batched_together_predict_as_they_do_alone():
    generator = np.random.default_rng(1)
    torch.manual_seed(1)
    model = build_model("fqa", {"center": True})
    scenes = [random_scene(generator, count) for count in (1, 5, 3, 8)]
    with torch.no_grad():
        together = model(collate(scenes), 8)  # [4 * 8, 19, 2]
        for index, scene in enumerate(scenes):
            alone = model(collate([scene]), 8)
            slots = together.view(4, 8, 19, 2)[index, : scene.agents]
            counted = counted_steps(collate([scene]), 8)
            assert torch.allclose(slots[counted], alone[counted], atol=1e-5)


def test_a_single_agent_is_predicted_without_interactions():
    scene = random_scene(np.random.default_rng(2), 1)
    torch.manual_seed(2)
    model = build_model("fqa")
    with torch.no_grad():
        before = model(collate([scene]), 8)
        for layer in (model.keys, model.queries, model.yes[0], model.no[2], model.message[0]):
            layer.weight.add_(1.0)  # the pair computations cannot matter without a second agent
        after = model(collate([scene]), 8)
    assert torch.isfinite(before).all()
    assert torch.equal(before, after)


def test_constant_velocity_resets_an_entering_agents_velocity_and_holds_the_mask_after_t_obs():
    positions = np.zeros((1, 6, 2), np.float32)
    positions[0, 2:, 0] = [5.0, 6.0, 7.0, 8.0]  # seen from step 2 on, moving +1 per step
    mask = np.array([[False, False, True, True, True, True]])
    batch = collate([Scene(positions, mask)])
    predicted = build_model("cvm")(batch, teacher_steps=4)  # [1, 5, 2]
    assert predicted[0, 2, 0] == pytest.approx(5.0)  # just appeared: no velocity yet
    assert predicted[0, 3, 0] == pytest.approx(7.0)
    assert predicted[0, 4, 0] == pytest.approx(8.0)  # step 4 is fed the model's own 7.0
    counted = counted_steps(batch, 4)
    assert counted[0].tolist() == [False, False, True, True, True]


def test_the_thesis_vlstm_predicts_the_offset_and_the_inertial_variant_adds_constant_velocity():
    positions = np.zeros((1, 6, 2), np.float32)
    positions[0, 2:, 0] = [5.0, 6.0, 7.0, 8.0]  # as above: seen from step 2, moving +1 per step
    batch = collate([Scene(positions, np.array([[False, False, True, True, True, True]]))])
    thesis, inertial = build_model("vlstm"), build_model("vlstm", {"inertia": True})
    assert thesis.embed[0].in_features == 4 and inertial.embed[0].in_features == 2  # [p, mask] vs p
    for model in (thesis, inertial):
        torch.nn.init.zeros_(model.out.weight)
        torch.nn.init.zeros_(model.out.bias)  # output 0: what the rollout alone predicts
    with torch.no_grad():
        offset, with_velocity = thesis(batch, teacher_steps=4), inertial(batch, teacher_steps=4)
    counted = counted_steps(batch, 4)[0]
    assert offset[0, counted, 0].tolist() == [5.0, 6.0, 6.0]  # p̂_{t+1} = p_t, then its own 6.0 held
    assert torch.equal(with_velocity, build_model("cvm")(batch, teacher_steps=4))


def test_vlstm_checkpoints_from_before_the_inertia_option_load_as_inertial():
    import io

    model = build_model("vlstm", {"inertia": True})
    config = {key: value for key, value in model.describe()["config"].items() if key != "inertia"}
    buffer = io.BytesIO()
    torch.save(
        {
            "kind": "vlstm",
            "config": config,
            "state_dict": model.state_dict(),
            "meta": {},
            "format": FORMAT_VERSION,
        },
        buffer,
    )
    loaded, _ = load_checkpoint(buffer.getvalue())
    assert loaded.config.inertia and loaded.embed[0].in_features == 2


def test_predict_scenes_takes_metres_with_nans_and_returns_the_horizon():
    observed = np.array([[[0.0, 0.0], [0.4, 0.2], [0.8, 0.4]], [[np.nan, np.nan], [1.0, 1.0], [1.0, 1.5]]])
    out = predict_scenes(build_model("cvm"), {"scale": 3.0}, [observed], horizon=4)[0]
    assert out.shape == (2, 4, 2)
    assert np.allclose(out[0], [[1.2, 0.6], [1.6, 0.8], [2.0, 1.0], [2.4, 1.2]], atol=1e-5)
    assert np.allclose(out[1, -1], [1.0, 3.5], atol=1e-5)


def test_checkpoints_rebuild_the_model_from_their_config_and_load_weights_only():
    torch.manual_seed(3)
    model = build_model("fqa", {"human_knowledge": True, "edge_distance": 0.5})
    blob = checkpoint_bytes(model, {"scale": 2.0, "unit": "m"})
    loaded, meta = load_checkpoint(blob)
    assert meta == {"scale": 2.0, "unit": "m"}
    assert loaded.config == model.config
    batch = collate([random_scene(np.random.default_rng(3), 4)])
    with torch.no_grad():
        assert torch.equal(model(batch, 8), loaded(batch, 8))


def test_training_lowers_the_validation_error_and_burn_in_shortens_teacher_forcing():
    from engine.trajectories.simulate import synthetic_dataset

    train = synthetic_dataset("charges", "train", seed=0, scenes=60)
    val = synthetic_dataset("charges", "val", seed=0, scenes=60)
    torch.manual_seed(0)
    trainer = Trainer(build_model("fqa"), train, val, TrainConfig(max_epochs=4, min_epochs=0, batch_size=8))
    teacher = []
    while not trainer.done:
        teacher.append(trainer.teacher_steps())
        trainer.step()
    assert teacher == [24, 23, 22, 21]
    first, best = trainer.history[0]["val_mse"], trainer.best_score
    assert best < first
    assert evaluate(trainer.best_model(), val)["mse"] == pytest.approx(best, rel=1e-4)


def test_the_causal_rmse_is_the_thesis_rmse_for_the_scene_frame_and_not_for_the_agent_frames():
    """Only frames that read the last observed step (anchor, heading, a centred mean) differ."""
    generator = np.random.default_rng(6)
    dataset = TrajectoryDataset("x", "test", [random_scene(generator, count) for count in (1, 3, 4)], 8)
    for options, same in (({}, True), ({"center": True}, False), ({"frame": "heading"}, False)):
        torch.manual_seed(6)
        model = build_model("fqa", options)
        thesis, causal = evaluate(model, dataset)["rmse"], causal_rmse(model, dataset)
        assert (causal == thesis) is same, (options, causal, thesis)  # the same rollout: bit for bit


def stopping_trainer(**config) -> Trainer:
    """A Trainer with only what `done` reads: 20-step windows, T_obs 8 (so 11 burn-in epochs)."""
    trainer = Trainer.__new__(Trainer)
    trainer.config = TrainConfig(**config)
    trainer.train_set = TrajectoryDataset("x", "train", [random_scene(np.random.default_rng(0), 2)], 8)
    trainer.optimizer, trainer.out_of_time = object(), False
    return trainer


def test_early_stopping_waits_for_min_epochs_and_patience():
    trainer = stopping_trainer(min_epochs=5, patience=2, max_epochs=50, burn_in=False)
    trainer.epoch, trainer.best_epoch = 4, 1
    assert not trainer.done  # stalled, but before min_epochs
    trainer.epoch = 5
    assert trainer.done
    trainer.best_epoch = 4
    assert not trainer.done


def test_training_never_stops_inside_burn_in_but_stops_when_out_of_time():
    trainer = stopping_trainer(min_epochs=0, patience=2, max_epochs=50)
    assert trainer.burn_in_epochs == 11
    trainer.epoch, trainer.best_epoch = 10, 1
    assert not trainer.done  # stalled for 9 epochs, but the model is still fed extra ground truth
    trainer.epoch = 11
    assert trainer.done
    trainer.epoch, trainer.best_epoch = 3, 3
    trainer.out_of_time = True
    assert trainer.done


def test_user_rows_in_text_or_json_are_windowed_by_the_social_gan_protocol():
    lines = [
        f"{frame * 10} {agent} {agent + 0.1 * frame} {0.2 * frame}" for frame in range(25) for agent in (1, 2)
    ]
    text_rows = parse_rows("\n".join(lines))
    json_rows = parse_rows(str([[float(v) for v in line.split()] for line in lines]))
    assert np.array_equal(text_rows, json_rows)
    dataset = rows_dataset(text_rows)
    assert len(dataset) == 6  # 25 frames, windows of 20 at stride 1
    assert dataset.scenes[0].agents == 2
    with pytest.raises(ValueError, match="NaN"):
        parse_rows("0 1 nan 2")
    with pytest.raises(ValueError, match="frame, agent, x, y"):
        parse_rows("0 1 2")


def test_chunks_respect_the_pair_budget_and_keep_every_scene():
    generator = np.random.default_rng(4)
    scenes = [random_scene(generator, int(count)) for count in generator.integers(1, 30, size=40)]
    parts = chunks(scenes, pair_budget=900)
    assert sum(part.scenes for part in parts) == 40
    assert all(part.scenes * part.slots**2 <= 900 or part.scenes == 1 for part in parts)


def test_trajectory_train_handler_fits_a_users_rows_and_registers_the_model():
    from engine.jobs import NullContext
    from engine.trajectories.jobs import train_trajectory
    from schemas.trajectories import TrajectoryTrainInput

    params = TrajectoryTrainInput.model_validate(
        {
            "name": "mine",
            "dataset": "custom",
            "data": {"rows": straight_walker_rows(5)},
            "model": "vlstm",
            "training": {"max_epochs": 2, "min_epochs": 0},
        }
    )
    context = NullContext()
    output = train_trajectory(params, context)
    assert output.model == "mine" and output.epochs == 2
    assert output.metrics["val"].scenes + output.metrics["test"].scenes + 29 == 41  # 70/15/15 of 41 windows
    checkpoint, info = context.models["mine"]
    model, meta = load_checkpoint(checkpoint)
    assert model.kind == "vlstm" and info["dataset"] == "custom" and meta["observed_steps"] == 8


def test_an_agent_gone_at_the_last_observed_step_continues_at_its_last_velocity():
    observed = np.array([[[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan]], [[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]])
    out = predict_scenes(build_model("fqa"), {"scale": 1.0}, [observed], horizon=3)[0]
    assert np.allclose(out[0], [[3.0, 0.0], [4.0, 0.0], [5.0, 0.0]])  # seen at step 1, moving +1 per step
    assert np.isfinite(out[1]).all()


@pytest.mark.parametrize(
    "options",
    [
        {"human_knowledge": True},
        {"edge_distance": 0.5},
        {"interactions": False},
        {"use_decisions": False},
        {"inert": True},
    ],
    ids=["hk", "dce", "NoIntr", "NoDec", "inert"],
)
def test_every_ablation_trains_a_step_and_inert_is_constant_velocity(options):
    scenes = [random_scene(np.random.default_rng(6), count) for count in (3, 5)]
    batch = collate(scenes)
    torch.manual_seed(6)
    model = build_model("fqa", options)
    val = TrajectoryDataset("scenes", "val", scenes, observed_steps=8)
    trainer = Trainer(model, val, val, TrainConfig(max_epochs=1, min_epochs=0, burn_in=False))
    metrics = trainer.step()
    assert np.isfinite(metrics["train_loss"]) and np.isfinite(metrics["val_rmse"])
    if options.get("inert"):
        with torch.no_grad():
            assert torch.allclose(model(batch, 8), build_model("cvm")(batch, 8))


def test_fine_tuning_starts_from_the_registered_weights_and_never_registers_worse():
    from engine.jobs import NullContext
    from engine.trajectories.jobs import train_trajectory
    from schemas.trajectories import TrajectoryTrainInput

    lines = [
        f"{frame} {agent} {agent + 0.1 * frame} {0.05 * frame * agent}"
        for frame in range(40)
        for agent in range(3)
    ]
    data = {"rows": "\n".join(lines)}
    context = NullContext()
    base = {"dataset": "custom", "data": data, "model": "vlstm"}
    train_trajectory(
        TrajectoryTrainInput.model_validate(
            {**base, "name": "start", "training": {"max_epochs": 2, "min_epochs": 0}}
        ),
        context,
    )
    tuned = TrajectoryTrainInput.model_validate(
        {
            **base,
            "name": "tuned",
            "init_model": "start",
            "training": {"max_epochs": 1, "min_epochs": 0, "learning_rate": 1e-12, "burn_in": False},
        }
    )
    output = train_trajectory(tuned, context)
    assert output.best_epoch == 0  # a step of 1e-12 cannot beat the start, so the start is kept
    start, _ = load_checkpoint(context.models["start"][0])
    kept, _ = load_checkpoint(context.models["tuned"][0])
    assert all(
        torch.equal(a, b)
        for a, b in zip(start.state_dict().values(), kept.state_dict().values(), strict=True)
    )
    with pytest.raises(ValueError, match="is a vlstm model"):
        train_trajectory(
            TrajectoryTrainInput.model_validate({**base, "model": "fqa", "init_model": "start"}), context
        )


def test_in_the_agent_frame_where_an_agent_stands_does_not_matter_and_far_agents_do_not_interact():
    """Untrained weights: the invariances come from the frame and the radius, not from training."""
    torch.manual_seed(3)
    model = build_model("fqa", {"frame": "agent", "edge_distance": 1.5})
    generator = np.random.default_rng(3)
    near = random_scene(generator, 4)  # agents within a few units of each other
    pair = random_scene(generator, 2)
    lone = Scene(pair.positions[1:], pair.mask[1:])  # present throughout (random_scene's first enters late)
    far_away = Scene(lone.positions + np.float32(40.0) * lone.mask[..., None], lone.mask)
    with torch.no_grad():
        here, there = model(collate([lone]), 8), model(collate([far_away]), 8)
        assert torch.allclose(there - 40.0, here, atol=1e-4)  # a lone agent moved 40 units: the same walk
        joined = Scene(
            np.concatenate([near.positions, far_away.positions]), np.concatenate([near.mask, far_away.mask])
        )
        together, apart = model(collate([joined]), 8), model(collate([near]), 8)
        assert torch.allclose(together[: near.agents], apart, atol=1e-5)  # no edge reaches 40 units
        assert not torch.allclose(
            model(collate([near]), 8)[:1], model(collate([Scene(near.positions[:1], near.mask[:1])]), 8)
        )


def test_the_heading_frame_makes_any_weights_equivariant_to_any_rotation_and_keeps_locality():
    """Untrained weights, one rollout: every agent reads the scene turned to its own heading."""
    torch.manual_seed(5)
    model = build_model("fqa", {"frame": "heading", "edge_distance": 1.5})
    generator = np.random.default_rng(5)
    scene = random_scene(generator, 5)
    angle = 2.2  # radians: not a quarter turn
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]], np.float32)
    shift = np.float32([30.0, -7.0])
    moved = Scene((scene.positions @ turn.T + shift) * scene.mask[..., None], scene.mask)
    far = Scene(random_scene(generator, 2).positions[1:] + np.float32(60.0), np.ones((1, 20), bool))
    joined = Scene(np.concatenate([scene.positions, far.positions]), np.concatenate([scene.mask, far.mask]))
    with torch.no_grad():
        base, turned = model(collate([scene]), 8), model(collate([moved]), 8)
        counted = counted_steps(collate([scene]), 8)
        expected = base @ torch.from_numpy(turn).T + torch.from_numpy(shift)
        assert torch.allclose(turned[counted], expected[counted], atol=1e-4)
        assert torch.allclose(model(collate([joined]), 8)[: scene.agents][counted], base[counted], atol=1e-5)
        # the same weights in the unturned agent frame are not equivariant: the frame does the work
        agent = build_model("fqa", {"frame": "agent", "edge_distance": 1.5})
        agent.load_state_dict(model.state_dict())
        base, turned = agent(collate([scene]), 8), agent(collate([moved]), 8)
        expected = base @ torch.from_numpy(turn).T + torch.from_numpy(shift)
        assert not torch.allclose(turned[counted], expected[counted], atol=1e-3)


def test_agents_that_moved_less_than_still_distance_keep_still_and_the_others_are_untouched():
    torch.manual_seed(7)
    model = build_model("fqa", {"frame": "heading", "still_distance": 0.1})
    free = build_model("fqa", {"frame": "heading"})
    free.load_state_dict(model.state_dict())
    scene = random_scene(np.random.default_rng(7), 4)
    positions, mask = scene.positions.copy(), scene.mask.copy()
    positions[1] = [2.0, -1.0]  # standing
    positions[2, :8] = positions[2, 7] + np.linspace(-0.09, 0, 8)[:, None]  # crept 0.09 × √2 = 0.127
    mask[3, :7] = False  # first seen at the last observed step: no heading yet
    positions[~mask] = 0
    batch = collate([Scene(positions, mask)])
    with torch.no_grad():
        gated, ungated = model(batch, 8), free(batch, 8)
    assert torch.allclose(gated[1, 7:], torch.tensor([2.0, -1.0]).expand(12, 2), atol=1e-6)
    assert torch.allclose(gated[3, 7:], torch.from_numpy(positions[3, 7]).expand(12, 2), atol=1e-6)
    assert not torch.allclose(gated[1, 7:], ungated[1, 7:], atol=1e-3)  # untrained Δv would move it
    steps = torch.arange(1, 13, dtype=torch.float32)[:, None]
    creeping = torch.from_numpy(positions[2, 7]) + steps * torch.full((2,), 0.09 / 7)  # its constant velocity
    assert not torch.allclose(gated[2, 7:], creeping, atol=1e-3)  # past the threshold: its Δv acts
    walking = random_scene(np.random.default_rng(8), 4)  # everyone moved > 0.1: the option is a no-op
    walking = Scene(walking.positions * np.float32(10.0), walking.mask)
    with torch.no_grad():
        assert torch.equal(model(collate([walking]), 8), free(collate([walking]), 8))
    with pytest.raises(ValueError, match="still_distance"):
        build_model("fqa", {"still_distance": 0.0})


@pytest.mark.parametrize("center", [True, False])
def test_four_rotations_make_any_weights_equivariant_to_quarter_turns_and_a_standing_agent_stand(
    center: bool,
):
    """random_scene's first agent enters late: before it is seen it reads its anchor, not the origin."""
    torch.manual_seed(4)
    model = build_model("fqa", {"frame": "agent", "rotations": 4, "center": center})
    scene = random_scene(np.random.default_rng(4), 5)
    quarter = np.array([[0.0, -1.0], [1.0, 0.0]], dtype=np.float32)  # 90° counter-clockwise
    turned = Scene((scene.positions @ quarter.T) * scene.mask[..., None], scene.mask)
    standing = Scene(np.full((1, 20, 2), 3.0, np.float32), np.ones((1, 20), bool))
    with torch.no_grad():
        base, rotated = model(collate([scene]), 8), model(collate([turned]), 8)
        counted = counted_steps(collate([scene]), 8)
        assert torch.allclose(rotated[counted], (base @ torch.from_numpy(quarter).T)[counted], atol=1e-4)
        assert torch.allclose(model(collate([standing]), 8), torch.full((1, 19, 2), 3.0), atol=1e-5)
        single = build_model("fqa", {"frame": "agent", "center": center})
        single.load_state_dict(model.state_dict())
        assert not torch.allclose(single(collate([standing]), 8), torch.full((1, 19, 2), 3.0), atol=1e-3)


def test_a_model_served_with_rotations_fine_tunes_on_one_rollout_and_keeps_its_rotations(monkeypatch):
    """Training once per rollout (not K): the forward passes during training see rotations 1."""
    from engine.jobs import NullContext
    from engine.trajectories.jobs import train_trajectory
    from schemas.trajectories import TrajectoryTrainInput

    context = NullContext()
    start = build_model("fqa", {"frame": "agent", "rotations": 4, "center": True})
    context.register_model("served", checkpoint_bytes(start, {"scale": 1.0, "observed_steps": 8}), {})
    seen: list[int] = []
    forward = FQA.forward

    def spy(self, *args, **kwargs):
        seen.append(self.config.rotations)
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(FQA, "forward", spy)
    params = TrajectoryTrainInput.model_validate(
        {
            "dataset": "charges",
            "init_model": "served",
            "name": "tuned",
            "synthetic_scenes": 40,
            "training": {"max_epochs": 1, "min_epochs": 0, "batch_size": 8},
        }
    )
    train_trajectory(params, context)
    model, _ = load_checkpoint(context.models["tuned"][0])
    assert model.config.rotations == 4
    assert 1 in seen and seen[-1] == 4  # trained on one rollout, scored as served


def test_zero_initialised_fqa_is_constant_velocity_until_it_trains():
    torch.manual_seed(5)
    scenes = [random_scene(np.random.default_rng(5), 6), random_scene(np.random.default_rng(6), 3)]
    batch = collate(scenes)
    counted = counted_steps(batch, 8)  # before an agent is seen, no model's output counts
    model = build_model("fqa", {"frame": "agent", "edge_distance": 1.5, "zero_init": True})
    cvm = build_model("cvm")(batch, 8)[counted]
    with torch.no_grad():
        assert torch.allclose(model(batch, 8)[counted], cvm, atol=1e-6)
        assert not torch.allclose(build_model("fqa", {"frame": "agent"})(batch, 8)[counted], cvm, atol=1e-3)
    train = TrajectoryDataset("x", "train", [random_scene(np.random.default_rng(s), 4) for s in range(16)], 8)
    trainer = Trainer(model, train, train, TrainConfig(max_epochs=1, min_epochs=0, batch_size=4))
    trainer.step()
    with torch.no_grad():  # the zeroed layer gets a gradient: it leaves CVM
        assert not torch.allclose(model(batch, 8)[counted], cvm, atol=1e-6)


def test_the_future_loss_ignores_the_observed_steps_and_selects_on_them():
    scene = random_scene(np.random.default_rng(7), 3)
    batch = collate([scene])
    truth = batch.positions[:, 1:].clone()  # [A, 19, 2]: a perfect prediction of every step
    wrong_early = truth.clone()
    wrong_early[:, :7] += 1.0  # rows 0..6 predict observed steps 1..7
    assert float(masked_mse(batch, wrong_early, 8, first_row=7)) == 0.0
    assert float(masked_mse(batch, wrong_early, 8)) > 0.1
    wrong_late = truth.clone()
    wrong_late[:, 7] += 1.0  # row 7 predicts step 8, the first future one
    # 3 agents × 2 coordinates off by 1 at one of their 12 future rows: (6 / 2) / 36
    assert float(masked_mse(batch, wrong_late, 8, first_row=7)) == pytest.approx(1 / 12)
    train = TrajectoryDataset("x", "train", [random_scene(np.random.default_rng(s), 4) for s in range(8)], 8)
    trainer = Trainer(build_model("cvm"), train, train, TrainConfig(loss_steps="future"))
    assert (trainer.selected_on, trainer.first_loss_row) == ("mse_future", 7)
    nan = float("nan")
    displacement = Trainer(
        build_model("cvm"), train, train, TrainConfig(loss_steps="future", loss="displacement")
    )
    assert displacement.selected_on == "ade"
    assert displacement.score({"ade": 0.3, "mse_future": 0.2, "mse": 0.1}) == 0.3
    assert (
        displacement.score({"ade": nan, "mse_future": 0.2, "mse": 0.1}) == 0.2
    )  # no agent present throughout
    assert displacement.score({"ade": nan, "mse_future": nan, "mse": nan}) == float("inf")
    with pytest.raises(ValueError, match="loss_steps"):
        TrainConfig(loss_steps="observed")


def test_augmentation_mirrors_half_the_scenes_scales_within_range_and_keeps_absent_steps_zero():
    scenes = [random_scene(np.random.default_rng(s), 4) for s in range(64)]
    batch = collate(scenes)
    generator = torch.Generator().manual_seed(0)
    out = augmented(batch, generator, rotate=True, flip=True, speed_scale=(0.5, 2.0))
    assert torch.all(out.positions[~batch.mask] == 0)
    # per scene: the map is s·R·F, so distances scale by s and the signed area of a triangle by ±s²
    before, after = batch.positions.view(64, 4, 20, 2), out.positions.view(64, 4, 20, 2)

    def area(points: torch.Tensor) -> torch.Tensor:  # [S, 3, 2] -> [S]
        u, v = points[:, 1] - points[:, 0], points[:, 2] - points[:, 0]
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    step = 10  # every agent is present there
    ratio = (after[:, 1, step] - after[:, 2, step]).norm(dim=-1) / (
        before[:, 1, step] - before[:, 2, step]
    ).norm(dim=-1)
    assert ratio.min() >= 0.5 - 1e-5 and ratio.max() <= 2.0 + 1e-5 and ratio.std() > 0.2
    signs = area(after[:, 1:4, step]) / area(before[:, 1:4, step]) / ratio**2
    assert torch.allclose(signs.abs(), torch.ones(64), atol=1e-3)
    assert 16 <= int((signs < 0).sum()) <= 48  # about half mirrored
    plain = augmented(batch, torch.Generator().manual_seed(0), rotate=False)
    assert torch.equal(plain.positions, batch.positions)


def test_a_training_seed_fixes_the_initial_weights_whatever_the_process_drew_before():
    from engine.trajectories.jobs import training_setup
    from schemas.trajectories import TrajectoryTrainInput

    def initial(seed: int) -> list[torch.Tensor]:
        params = TrajectoryTrainInput.model_validate(
            {"dataset": "charges", "model": "fqa", "seed": seed, "synthetic_scenes": 20}
        )
        model, _, _ = training_setup(params)
        return [p.detach().clone() for p in model.parameters()]

    first = initial(3)
    torch.rand(1000)  # another job's draws in the same worker process
    again, other = initial(3), initial(4)
    assert all(torch.equal(a, b) for a, b in zip(first, again, strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(first, other, strict=True))
