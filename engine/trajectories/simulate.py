"""Synthetic trajectory sets: NRI's charged particles (`charges`) and our bouncing balls with
landmarks (`collisions`), as cached, split datasets.

Both sets are deterministic by seed, cached as compressed ``.npz`` files (see ``cache_path``) and
split 70/15/15 by ``data.split_indices(total, seed)``; ``synthetic_dataset`` returns the
``TrajectoryDataset`` of one split, with T_obs = 10 (2T/5).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import numpy as np

from engine.trajectories.charges import integrate_charges, simulate_charges
from engine.trajectories.collisions import simulate_collisions
from engine.trajectories.scenes import Scene, TrajectoryDataset, split_indices
from engine.trajectories.simulation import STEPS, Simulation

__all__ = [
    "STEPS",
    "Simulation",
    "cache_path",
    "integrate_charges",
    "simulate",
    "simulate_charges",
    "simulate_collisions",
    "synthetic_arrays",
    "synthetic_dataset",
]

GENERATOR_VERSION = "2"
"""part of the cache key: bump it whenever a generator's output changes"""

OBSERVED_STEPS = 10
DEFAULT_SCENES = {"charges": 3600, "collisions": 9500}
_STREAM = {"charges": 0, "collisions": 1}
"""mixed into the seed so that the two sets draw independent streams"""

SIMULATORS: dict[str, Callable[[int, np.random.Generator], Simulation]] = {
    "charges": simulate_charges,
    "collisions": simulate_collisions,
}


_cache_dir: Path | None = None
DEFAULT_CACHE_MAX_BYTES = 1024**3
_cache_max_bytes = DEFAULT_CACHE_MAX_BYTES
"""the cache's size cap: past it, writing a set deletes the least recently used others"""


def default_cache_dir() -> Path:
    """What `use_cache_dir` set, else ``~/.cache/interplay/trajectories``."""
    return _cache_dir if _cache_dir is not None else Path.home() / ".cache" / "interplay" / "trajectories"


def use_cache_dir(folder: Path | None, max_bytes: int = DEFAULT_CACHE_MAX_BYTES) -> None:
    """Set the process's cache of generated sets and its size cap (the worker hands it
    INTERPLAY_CACHE_DIR and INTERPLAY_CACHE_MAX_BYTES at process start); None: the default folder."""
    global _cache_dir, _cache_max_bytes
    _cache_dir = None if folder is None else Path(folder)
    _cache_max_bytes = max_bytes


def evict(folder: Path, max_bytes: int, keep: Path) -> list[Path]:
    """Delete the least recently used generated sets in `folder` (by mtime, which a read touches)
    until the sets take at most `max_bytes`; `keep` (the set just written) is never deleted, nor any
    file that is not a generated set. Returns what was deleted."""
    sets = [path for path in folder.glob("*-seed*-scenes*-v*.npz") if path != keep]
    stats = {}
    for path in sets:
        with contextlib.suppress(FileNotFoundError):  # another worker's eviction got there first
            stats[path] = path.stat()
    total = sum(stat.st_size for stat in stats.values()) + (keep.stat().st_size if keep.exists() else 0)
    deleted = []
    for path in sorted(stats, key=lambda path: stats[path].st_mtime):
        if total <= max_bytes:
            break
        path.unlink(missing_ok=True)
        total -= stats[path].st_size
        deleted.append(path)
    return deleted


def cache_path(name: str, seed: int, scenes: int, cache_dir: Path | str | None = None) -> Path:
    """Where one generated set lives: keyed by name, seed, scene count and GENERATOR_VERSION."""
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return folder / f"{name}-seed{seed}-scenes{scenes}-v{GENERATOR_VERSION}.npz"


def simulate(name: str, seed: int = 0, scenes: int | None = None) -> Simulation:
    """Generate a whole set (all splits), deterministic in (name, seed, scenes)."""
    if name not in DEFAULT_SCENES:
        raise ValueError(f"unknown synthetic dataset {name!r}: 'charges' or 'collisions'")
    count = DEFAULT_SCENES[name] if scenes is None else int(scenes)
    rng = np.random.default_rng(np.random.SeedSequence([_STREAM[name], int(seed)]))
    return SIMULATORS[name](count, rng)


_FIELDS = (
    "positions",
    "velocities",
    "exists",
    "landmark",
    "radius",
    "charge",
    "ball_hits",
    "landmark_hits",
    "pair_hits",
)


def synthetic_arrays(
    name: str, seed: int = 0, scenes: int | None = None, cache_dir: Path | str | None = None
) -> Simulation:
    """A whole set from its cache file, generating and writing it (atomically) if it is not there.

    Positions and velocities come back as float32."""
    count = DEFAULT_SCENES.get(name, 0) if scenes is None else int(scenes)
    return _load(name, int(seed), count, str(cache_path(name, seed, count, cache_dir)))


@lru_cache(maxsize=4)
def _load(name: str, seed: int, scenes: int, path: str) -> Simulation:
    target = Path(path)
    if target.exists():
        with np.load(target) as stored:
            loaded = _frozen(Simulation(*(stored[key] for key in _FIELDS)))
        with contextlib.suppress(OSError):
            os.utime(target)  # recently used: the cache evicts by mtime
        return loaded
    made = simulate(name, seed, scenes)
    made.positions = made.positions.astype(np.float32)
    made.velocities = made.velocities.astype(np.float32)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            np.savez_compressed(stream, **{key: getattr(made, key) for key in _FIELDS})
        os.replace(temporary, target)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    evict(target.parent, _cache_max_bytes, keep=target)
    return _frozen(made)


def _frozen(simulation: Simulation) -> Simulation:
    """The in-memory cache hands out the same arrays to every caller: make them read-only."""
    for key in _FIELDS:
        getattr(simulation, key).flags.writeable = False
    return simulation


def scenes_of(
    simulation: Simulation, name: str, indices: np.ndarray | list[int] | None = None
) -> list[Scene]:
    """`Scene`s of the chosen scenes (all by default), keeping only the agents that exist."""
    chosen = range(len(simulation.exists)) if indices is None else indices
    scenes = []
    for index in chosen:
        keep = np.flatnonzero(simulation.exists[index])
        positions = simulation.positions[index, keep].astype(np.float32)
        if name == "charges":
            ids = [f"particle{i}" for i in range(len(keep))]
        else:
            landmark = simulation.landmark[index, keep]
            ids = [f"ball{i}" for i in range(int((~landmark).sum()))]
            ids += [f"landmark{k}" for k in range(int(landmark.sum()))]
        scenes.append(Scene(positions, np.ones(positions.shape[:2], dtype=bool), ids))
    return scenes


def synthetic_dataset(
    name: str,
    split: str,
    seed: int = 0,
    scenes: int | None = None,
    cache_dir: Path | str | None = None,
) -> TrajectoryDataset:
    """One split ('train', 'val'/'validation' or 'test', 70/15/15) of 'charges' or 'collisions'.

    ``scenes`` is the size of the whole set before the split (default 3600 charges, 9500 collisions);
    the set is cached under ``cache_dir`` (default: ``default_cache_dir()``)."""
    if name not in DEFAULT_SCENES:
        raise ValueError(f"unknown synthetic dataset {name!r}: 'charges' or 'collisions'")
    key = {"train": "train", "val": "val", "validation": "val", "test": "test"}.get(split)
    if key is None:
        raise ValueError(f"unknown split {split!r}: 'train', 'val' or 'test'")
    simulation = synthetic_arrays(name, seed, scenes, cache_dir)
    indices = split_indices(len(simulation.exists), seed)[key]
    return TrajectoryDataset(
        name, split, scenes_of(simulation, name, indices), observed_steps=OBSERVED_STEPS, scale=1.0, unit=""
    )
