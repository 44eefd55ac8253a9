"""Where trajectory models run: INTERPLAY_TORCH_DEVICE (`core/config.py`) resolved to a torch device.

The worker reads the setting and hands it here at process start, as it does INTERPLAY_WORKER_TORCH_THREADS
to `torch.set_num_threads`: the engine never reads deployment settings itself. Data is built on the
CPU (numpy, collate) and moved to the device per batch; what leaves the engine (predictions,
checkpoints) is on the CPU again, so a checkpoint trained on a GPU loads on any machine.
"""

from __future__ import annotations

import re

import torch

from engine.trajectories.models import TrajectoryModel

SETTINGS = "'auto', 'cpu', 'cuda' or 'cuda:N'"

_current = torch.device("cpu")
"""the process's device for training jobs: the CPU until the worker's process start sets it"""


def check_device(setting: str) -> torch.device | None:
    """The device `setting` names, None for 'auto'; ValueError for an unknown value, RuntimeError
    for a CUDA device this machine does not have.

    Safe before a fork: `torch.cuda.device_count()` asks NVML, which leaves the CUDA driver
    uninitialised, so the Celery parent can refuse a bad setting before its pool forks (a child of
    a process that initialised CUDA cannot use it)."""
    value = setting.strip().lower()
    if value == "auto":
        return None
    if not re.fullmatch(r"cpu|cuda(:\d+)?", value):
        raise ValueError(f"INTERPLAY_TORCH_DEVICE must be {SETTINGS}, got {setting!r}")
    device = torch.device(value)
    if device.type == "cuda":
        # an explicit request fails loudly instead of falling back: a GPU deployment that silently
        # trains on the CPU is hours slower and looks healthy ('auto' is the way to ask for either)
        count = torch.cuda.device_count()
        index = device.index or 0
        if index >= count:
            found = f"{count} CUDA device(s)" if torch.backends.cuda.is_built() else "a CPU-only torch build"
            raise RuntimeError(f"INTERPLAY_TORCH_DEVICE={setting!r}, but this machine has {found}")
    return device


def resolve_device(setting: str) -> torch.device:
    """The device for `setting`: 'auto' is CUDA where `torch.cuda.is_available()`, else the CPU.

    'auto' initialises the CUDA driver: call this in the process that will use the device (a pool
    child, the predictor), not in a parent that is about to fork."""
    device = check_device(setting)
    if device is not None:
        return device
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def use_device(device: torch.device) -> None:
    """Make `device` this process's device for training jobs (`current_device`)."""
    global _current
    _current = device


def current_device() -> torch.device:
    return _current


def model_device(model: TrajectoryModel) -> torch.device:
    """Where `model`'s parameters are; the CPU for a model without any (CVM)."""
    return next((parameter.device for parameter in model.parameters()), torch.device("cpu"))
