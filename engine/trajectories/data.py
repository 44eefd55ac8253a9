"""Trajectory datasets: scenes of agents with per-frame presence masks, and the two windowing protocols.

A `Scene` is one window: positions `[N, T, 2]` with a presence mask `[N, T]`, in the model's units
(the data's units divided by `scale`). Two protocols cut files of `frame agent x y` rows into scenes
(``../shared/data/README.md``):

- `social_gan_windows`: the ETH-UCY benchmark (Social-GAN, Gupta et al. 2018): 20 consecutive frames,
  stride 1, agents present in all 20, at least 2 agents; observe 8, predict 12.
- `fqa_windows`: the thesis's own splits (FQA reference code): 21 frames (T = 20 inputs and 20
  targets), a window at every frame kept if 6 frames have data, agents present in fewer than half the
  frames or absent at step T_obs - 3 dropped; agents enter and leave, so masks matter.

`load_dataset(name, split, fold)` returns a `TrajectoryDataset` for every named dataset.
"""

from __future__ import annotations

import json
import logging
from functools import lru_cache
from pathlib import Path

import numpy as np

from engine.trajectories.scenes import Scene, TrajectoryDataset, split_indices
from engine.trajectories.simulate import synthetic_dataset

log = logging.getLogger(__name__)
CHECKOUT_DATA_ROOT = Path(__file__).resolve().parents[3] / "shared" / "data"
"""``../shared/data`` beside the project checkout"""
_data_root = CHECKOUT_DATA_ROOT


def data_root() -> Path:
    """Where the datasets are: the checkout's ``../shared/data`` unless `use_data_root` said otherwise."""
    return _data_root


def use_data_root(root: Path | None) -> None:
    """Set the process's dataset folder (the worker hands it INTERPLAY_DATA_ROOT at process start, as
    it does the torch device: the engine never reads deployment settings itself); None: the checkout's."""
    global _data_root
    _data_root = CHECKOUT_DATA_ROOT if root is None else Path(root)

ETH_UCY_SCENES = (
    "biwi_eth",
    "biwi_hotel",
    "crowds_zara01",
    "crowds_zara02",
    "crowds_zara03",
    "students001",
    "students003",
    "uni_examples",
)
ETH_UCY_FOLDS: dict[str, tuple[str, ...]] = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}
"""fold -> its test scene(s); the fold trains and validates on every other scene"""

FQA_SCALES = {"fqa_ethucy": 3.317921, "fqa_ngsim": 25.59353587067071}
"""the thesis data are normalised: multiply by these to get metres (ETH-UCY) or NGsim units"""

ETH_UCY_SCALE = FQA_SCALES["fqa_ethucy"]
"""ETH-UCY in metres is divided by the thesis's own normalisation, so the models see the same units"""


def read_rows(path: Path | str) -> np.ndarray:
    """A `frame agent x y` text file (tabs or spaces) as a float64 array [R, 4], sorted by frame."""
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 4:
        raise ValueError(f"{path}: expected 4 columns (frame agent x y), found {rows.shape[1]}")
    return rows[np.argsort(rows[:, 0], kind="stable")]


def parse_rows(text: str) -> np.ndarray:
    """User data: the same `frame agent x y` format as text, or JSON `[[frame, agent, x, y], ...]`."""
    stripped = text.strip()
    if stripped.startswith("["):
        rows = np.asarray(json.loads(stripped), dtype=np.float64)
    else:
        rows = np.asarray([line.split() for line in stripped.splitlines() if line.strip()], dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 4:
        raise ValueError("trajectory rows must each be [frame, agent, x, y]")
    if not np.isfinite(rows).all():
        raise ValueError("trajectory rows contain NaN or infinite values")
    return rows[np.argsort(rows[:, 0], kind="stable")]


def _grid(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows -> (frames [F], agents [N], positions [N, F, 2], mask [N, F]) over the file's frames."""
    frames, frame_index = np.unique(rows[:, 0], return_inverse=True)
    agents, agent_index = np.unique(rows[:, 1], return_inverse=True)
    positions = np.zeros((len(agents), len(frames), 2), dtype=np.float64)
    mask = np.zeros((len(agents), len(frames)), dtype=bool)
    positions[agent_index, frame_index] = rows[:, 2:4]
    mask[agent_index, frame_index] = True
    return frames, agents, positions, mask


def social_gan_windows(
    rows: np.ndarray, scale: float, window: int = 20, min_agents: int = 2, stride: int = 1
) -> list[Scene]:
    """Social-GAN windowing: `window` consecutive frames of the file, agents present in all of them."""
    frames, agents, positions, mask = _grid(rows)
    scenes = []
    for start in range(0, len(frames) - window + 1, stride):
        present = mask[:, start : start + window].all(axis=1)  # [N]
        if present.sum() < min_agents:
            continue
        scenes.append(
            Scene(
                (positions[present, start : start + window] / scale).astype(np.float32),
                np.ones((int(present.sum()), window), dtype=bool),
                [str(int(agent)) if agent == int(agent) else str(agent) for agent in agents[present]],
            )
        )
    return scenes


def fqa_windows(
    rows: np.ndarray,
    frame_step: int,
    skip: int = 1,
    start_every: int = 1,
    window: int = 21,
    min_frames: int = 6,
    observed_steps: int = 8,
    require_all_frames: bool = False,
) -> list[Scene]:
    """The thesis's windowing (FQA reference code): a window of `window` frames every `start_every`
    frames (taking every `skip`-th frame), kept if `min_frames` of them (or all) have data; agents
    present in under half its frames or absent at step `observed_steps - 3` are dropped."""
    frames, agents, positions, mask = _grid(rows)
    lookup = {round(frame): index for index, frame in enumerate(frames)}
    step = frame_step * skip
    scenes = []
    # Windows start at the file's own frames (not every multiple of the frame step): this is what
    # reproduces the reference code's 2248 / 451 / 476 fqa_ethucy windows.
    for start in (round(frame) for frame in frames[::start_every]):
        columns = [lookup.get(start + k * step, -1) for k in range(window)]
        have = np.asarray([c >= 0 for c in columns])
        if have.sum() < (window if require_all_frames else min_frames):
            continue
        index = np.asarray([max(c, 0) for c in columns])
        window_mask = mask[:, index] & have  # [N, W]
        keep = (window_mask.sum(axis=1) >= window / 2) & window_mask[:, observed_steps - 3]
        if not keep.any():
            continue
        # the kept agents' rows of the window only: a copy of all their frames first would cost
        # agents × frames per window, quadratic in a long file
        window_positions = positions[np.ix_(keep, index)] * window_mask[keep][..., None]  # [n, W, 2]
        scenes.append(
            Scene(
                window_positions.astype(np.float32),
                window_mask[keep],
                [str(int(agent)) for agent in agents[keep]],
            )
        )
    return scenes


def _fqa_dataset(name: str, split: str, data_root: Path) -> TrajectoryDataset:
    folder = {"train": "train", "val": "validation", "validation": "validation", "test": "test"}[split]
    scenes: list[Scene] = []
    for path in sorted((data_root / name / folder).glob("*.txt")):
        rows = read_rows(path)
        if name == "fqa_ngsim":
            scenes += fqa_windows(rows, frame_step=1, skip=3, start_every=4, require_all_frames=True)
        else:
            scenes += fqa_windows(rows, frame_step=10)
    unit = "m" if name == "fqa_ethucy" else "ft"
    return TrajectoryDataset(name, split, scenes, observed_steps=8, scale=FQA_SCALES[name], unit=unit)


def eth_ucy_scene_files(fold: str | None, split: str, data_root: Path) -> list[Path]:
    """The files of one split of a leave-one-scene-out fold (fold None: every scene, for general use)."""
    test_scenes = ETH_UCY_FOLDS[fold] if fold else ()
    if fold is not None and fold not in ETH_UCY_FOLDS:
        raise ValueError(f"unknown ETH-UCY fold {fold!r}; one of {sorted(ETH_UCY_FOLDS)}")
    root = data_root / "eth_ucy"
    if split == "test":
        if fold is None:
            raise ValueError("the all-scenes ETH-UCY set has no test split; name a fold")
        return [root / "all_data" / f"{scene}.txt" for scene in test_scenes]
    folder = {"train": "train", "val": "val", "validation": "val"}[split]
    return [root / folder / f"{scene}_{folder}.txt" for scene in ETH_UCY_SCENES if scene not in test_scenes]


def _eth_ucy_dataset(fold: str | None, split: str, data_root: Path) -> TrajectoryDataset:
    scenes: list[Scene] = []
    for path in eth_ucy_scene_files(fold, split, data_root):
        scenes += social_gan_windows(read_rows(path), ETH_UCY_SCALE)
    name = f"eth_ucy-{fold}" if fold else "eth_ucy"
    return TrajectoryDataset(name, split, scenes, observed_steps=8, scale=ETH_UCY_SCALE, unit="m")


def rows_dataset(
    rows: np.ndarray, name: str = "user", protocol: str = "social_gan", scale: float = 1.0
) -> TrajectoryDataset:
    """A user's own `frame agent x y` rows, windowed by one of the two protocols."""
    if protocol == "social_gan":
        scenes = social_gan_windows(rows, scale)
    elif protocol == "fqa":
        steps = np.diff(np.unique(rows[:, 0]))
        frame_step = round(float(np.min(steps))) if len(steps) else 1
        scenes = [
            Scene(s.positions / scale, s.mask, s.agent_ids)
            for s in fqa_windows(rows, frame_step=max(frame_step, 1))
        ]
    else:
        raise ValueError(f"unknown windowing protocol {protocol!r}: 'social_gan' or 'fqa'")
    return TrajectoryDataset(name, "all", scenes, observed_steps=8, scale=scale, unit="")


def nba_dataset(
    split: str, data_root: Path | None = None, window: int = 30, stride: int = 15
) -> TrajectoryDataset:
    """The NBA sample: the starters' 44 plays cut into windows of `window` steps at 25/5 = 5 Hz (every
    5th sample), 70/15/15 by window; court feet scaled by 1/10 (a demonstration set, not Table 4.1's)."""
    folder = (data_root or _data_root) / "nba_sample"
    stem = "basketball_game_TOR_vs_CHA_post_halftime_timestep_13841"
    players = np.load(folder / f"{stem}_stacked_starter_plays.npy")  # [S, 5, 2]
    ends = np.load(folder / f"{stem}_end_times.npy").astype(int).ravel()
    scale = 10.0
    scenes = []
    # end_times marks each play's last row (the first entry, -1, is the row before the first play)
    for first, last in zip(ends[:-1] + 1, np.minimum(ends[1:], len(players) - 1), strict=True):
        play = players[first : last + 1 : 5]  # [S', 5, 2] at 5 Hz
        for start in range(0, len(play) - window + 1, stride):
            chunk = play[start : start + window].transpose(1, 0, 2) / scale  # [5, window, 2]
            seen = np.isfinite(chunk).all(axis=-1)  # [5, window]: the tracking drops players at times
            scenes.append(Scene(np.nan_to_num(chunk).astype(np.float32), seen))
    indices = split_indices(len(scenes))[("val" if split == "validation" else split)]
    return TrajectoryDataset(
        "nba", split, [scenes[i] for i in indices], observed_steps=12, scale=scale, unit="ft"
    )


def _trajnet_dev_dataset(split: str, data_root: Path) -> TrajectoryDataset:
    """Ten Stanford Drone scenes in TrajNet's conversion (metres, 0.4 s steps), Social-GAN windows:
    users' wide-area scenes no shipped model trains on. Evaluation only, so a test split only."""
    if split != "test":
        raise ValueError("trajnet_dev is for evaluation only: it has a test split and nothing to train on")
    scenes: list[Scene] = []
    for path in sorted((data_root / "trajnet_dev").glob("*.txt")):
        scenes += social_gan_windows(read_rows(path), ETH_UCY_SCALE)
    return TrajectoryDataset("trajnet_dev", split, scenes, observed_steps=8, scale=ETH_UCY_SCALE, unit="m")


DATASETS = ("eth_ucy", "fqa_ethucy", "fqa_ngsim", "nba", "charges", "collisions", "trajnet_dev")


def load_dataset(
    name: str, split: str, fold: str | None = None, data_root: Path | str | None = None, seed: int = 0
) -> TrajectoryDataset:
    """A named dataset's split: 'train', 'val' or 'test'. `fold` picks an ETH-UCY benchmark fold."""
    if split not in ("train", "val", "validation", "test"):
        raise ValueError(f"unknown split {split!r}: 'train', 'val' or 'test'")
    root = Path(data_root) if data_root else _data_root
    if (
        name not in ("charges", "collisions")
        and not (root / ("nba_sample" if name == "nba" else name)).is_dir()
    ):
        # the message reaches the job's error: the worker's folder stays in its log
        log.warning("dataset %r not found under %s", name, root)
        raise ValueError(
            f"dataset {name!r} is not on this worker: its data root has no {name}/ (the operator sets "
            "INTERPLAY_DATA_ROOT to the folder holding eth_ucy/, fqa_ethucy/, fqa_ngsim/, nba_sample/ "
            "and trajnet_dev/)"
        )
    if name == "eth_ucy":
        return _cached_eth_ucy(fold, split, root)
    if name in FQA_SCALES:
        return _cached_fqa(name, split, root)
    if name == "nba":
        return nba_dataset(split, root)
    if name == "trajnet_dev":
        return _cached_trajnet_dev(split, root)
    if name in ("charges", "collisions"):
        return synthetic_dataset(name, split, seed=seed)
    raise ValueError(f"unknown dataset {name!r}; one of {list(DATASETS)}")


@lru_cache(maxsize=16)
def _cached_eth_ucy(fold: str | None, split: str, root: Path) -> TrajectoryDataset:
    return _eth_ucy_dataset(fold, split, root)


@lru_cache(maxsize=2)
def _cached_trajnet_dev(split: str, root: Path) -> TrajectoryDataset:
    return _trajnet_dev_dataset(split, root)


@lru_cache(maxsize=8)
def _cached_fqa(name: str, split: str, root: Path) -> TrajectoryDataset:
    return _fqa_dataset(name, split, root)
