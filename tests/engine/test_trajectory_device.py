"""INTERPLAY_TORCH_DEVICE: the setting's values, and prediction and training through the device path
giving the plain CPU path's numbers. The CUDA comparison runs only where torch sees a GPU."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch

from engine.trajectories.batch import collate
from engine.trajectories.checkpoints import checkpoint_bytes, load_checkpoint
from engine.trajectories.data import TrajectoryDataset
from engine.trajectories.device import check_device, resolve_device
from engine.trajectories.models import TrajectoryModel, build_model
from engine.trajectories.predict import predict_scenes
from engine.trajectories.train import TrainConfig, Trainer
from tests.engine.test_trajectories import random_scene

CPU = torch.device("cpu")
AUGMENTED = TrainConfig(
    max_epochs=1, min_epochs=0, batch_size=16, rotate=True, flip=True, speed_scale=(0.8, 1.2)
)
"""every augmentation on, so its CPU draws meet the batch's device"""


def observed_scenes() -> list[np.ndarray]:
    """Three scenes in metres, 8 observed steps, one agent entering late (NaN before)."""
    scenes = []
    for seed, agents in ((1, 4), (2, 1), (3, 6)):
        scene = random_scene(np.random.default_rng(seed), agents)
        observed = scene.positions[:, :8].astype(np.float64) * 3.0
        observed[~scene.mask[:, :8]] = np.nan
        scenes.append(observed)
    return scenes


def fqa() -> TrajectoryModel:
    torch.manual_seed(11)  # agent frame, local edges, hk and four turns: every device-placed tensor
    return build_model(
        "fqa", {"frame": "agent", "edge_distance": 1.5, "human_knowledge": True, "rotations": 4}
    )


def datasets() -> tuple[TrajectoryDataset, TrajectoryDataset]:
    scenes = [random_scene(np.random.default_rng(seed), 2 + seed % 4) for seed in range(12)]
    return TrajectoryDataset("x", "train", scenes[:8], 8), TrajectoryDataset("x", "val", scenes[8:], 8)


def test_the_setting_resolves_auto_and_cpu_and_refuses_anything_else(monkeypatch):
    from core.config import Settings

    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    assert check_device("auto") is None  # resolved later, in the process that uses it
    assert resolve_device("cpu") == resolve_device(" CPU ") == CPU
    for value in ("gpu", "mps", "", "cuda:", "cuda:x", "cpu:0", "cuda,cpu"):
        with pytest.raises(
            ValueError, match="INTERPLAY_TORCH_DEVICE must be 'auto', 'cpu', 'cuda' or 'cuda:N'"
        ):
            check_device(value)
    assert Settings().torch_device == "auto"
    monkeypatch.setenv("INTERPLAY_TORCH_DEVICE", "cpu")
    assert resolve_device(Settings().torch_device) == CPU


def test_an_explicit_cuda_device_that_is_not_there_is_an_error_not_a_fallback():
    with pytest.raises(RuntimeError, match=r"INTERPLAY_TORCH_DEVICE='cuda:99', but this machine has"):
        resolve_device("cuda:99")
    if not torch.cuda.is_available():
        for value in ("cuda", "cuda:0"):
            with pytest.raises(RuntimeError, match=f"INTERPLAY_TORCH_DEVICE='{value}'"):
                check_device(value)


def test_predictions_on_an_explicit_cpu_device_are_the_plain_paths():
    model = fqa()
    plain = predict_scenes(model, {"scale": 3.0}, observed_scenes(), horizon=12)
    placed = predict_scenes(
        copy.deepcopy(model).to(resolve_device("cpu")), {"scale": 3.0}, observed_scenes(), 12
    )
    for before, after in zip(plain, placed, strict=True):
        assert after.dtype == np.float64 and np.array_equal(before, after)
    batch = collate([random_scene(np.random.default_rng(0), 3)])
    assert batch.to(CPU) is batch


def test_a_training_step_on_an_explicit_cpu_device_is_the_plain_trainers():
    train, val = datasets()
    plain, placed = fqa(), fqa()
    before = Trainer(plain, train, val, AUGMENTED).step()
    after = Trainer(placed, train, val, AUGMENTED, device=resolve_device("cpu")).step()
    assert after == before
    for (name, ours), theirs in zip(placed.state_dict().items(), plain.state_dict().values(), strict=True):
        assert torch.equal(ours, theirs), name


def saved_weights(model: TrajectoryModel) -> dict[str, torch.Tensor]:
    """The state_dict as the checkpoint file holds it (before any map_location)."""
    payload = torch.load(io.BytesIO(checkpoint_bytes(model, {})), weights_only=True)
    return payload["state_dict"]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_cuda_predictions_and_a_training_step_match_the_cpu_within_1e_4():
    from engine.jobs import NullContext
    from engine.trajectories.device import current_device, use_device
    from engine.trajectories.jobs import train_trajectory
    from schemas.trajectories import TrajectoryTrainInput

    cuda = resolve_device("cuda")
    model = fqa()
    on_cpu = predict_scenes(model, {"scale": 3.0}, observed_scenes(), horizon=12)
    on_cuda = predict_scenes(copy.deepcopy(model).to(cuda), {"scale": 3.0}, observed_scenes(), horizon=12)
    for expected, got in zip(on_cpu, on_cuda, strict=True):
        assert isinstance(got, np.ndarray) and np.allclose(got, expected, atol=1e-4)

    train, val = datasets()
    cpu_model, cuda_model = fqa(), fqa()
    cpu_metrics = Trainer(cpu_model, train, val, AUGMENTED).step()
    cuda_metrics = Trainer(cuda_model, train, val, AUGMENTED, device=cuda).step()
    assert cuda_metrics["train_loss"] == pytest.approx(cpu_metrics["train_loss"], abs=1e-4)
    for ours, theirs in zip(cuda_model.parameters(), cpu_model.parameters(), strict=True):
        assert ours.device.type == "cuda"
        assert ours.grad is not None and theirs.grad is not None  # one batch: the gradient at the start
        assert torch.allclose(ours.grad.cpu(), theirs.grad, atol=1e-4, rtol=1e-3)
        # Adam's first step is about lr * sign(g): a gradient near 0 may flip sign, so up to 2 lr apart
        assert torch.allclose(ours.detach().cpu(), theirs.detach(), atol=2 * AUGMENTED.learning_rate)
    assert all(tensor.device == CPU for tensor in saved_weights(cuda_model).values())
    reloaded, _ = load_checkpoint(checkpoint_bytes(cuda_model, {}))
    for ours, theirs in zip(reloaded.parameters(), cuda_model.parameters(), strict=True):
        assert ours.device == CPU and torch.equal(ours, theirs.detach().cpu())

    # the job handler trains on the process's device and registers a checkpoint of CPU tensors
    generator = np.random.default_rng(5)
    rows = []
    for agent in range(4):
        start, velocity = generator.normal(size=2), generator.normal(scale=0.1, size=2)
        rows += [[frame, agent, *(start + velocity * frame)] for frame in range(60)]
    params = TrajectoryTrainInput.model_validate(
        {
            "name": "on-gpu",
            "dataset": "custom",
            "data": {"rows": rows},
            "model": "fqa",
            "training": {"max_epochs": 1, "min_epochs": 0},
        }
    )
    previous = current_device()
    use_device(cuda)
    try:
        context = NullContext()
        train_trajectory(params, context)
    finally:
        use_device(previous)
    checkpoint = context.models["on-gpu"][0]
    payload = torch.load(io.BytesIO(checkpoint), weights_only=True)
    assert all(tensor.device == CPU for tensor in payload["state_dict"].values())
