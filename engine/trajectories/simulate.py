"""Synthetic trajectory sets: NRI's charged particles and our bouncing balls with landmarks.

**Charges** — the charged-particle simulator of Neural Relational Inference (Kipf, Fetaya, Wang,
Welling and Zemel, *Neural Relational Inference for Interacting Systems*, ICML 2018; reference code
``data/synthetic_sim.py``, ``ChargedParticlesSim``), vectorised over scenes and otherwise followed step
by step: 5 particles; charges ±1 with equal probability; initial location ``randn * loc_std``
(``loc_std`` 1.0); initial velocity ``randn`` rescaled to norm 0.5; force on i
``F_i = strength * sum_j q_i q_j (x_i - x_j) / |x_i - x_j|^3`` (strength 1.0; like charges repel),
each component clipped to ±100 (NRI's ``max_F = 0.1 / dt``); dt 0.001; NRI's leapfrog (a first kick
``v += dt F`` from the initial state, then per step: drift ``x += dt v``, the walls, a record every
100 steps, a kick); elastic walls at ±5 (NRI's ``_clamp``: a coordinate past a wall is mirrored back
and that velocity component turned inward). As in NRI the initial state is not recorded: record k
is the state after ``100 k`` drifts, k = 1..25, which is NRI's ``sample_trajectory(T=2600,
sample_freq=100)``. No observation noise (NRI's default ``noise_var`` 0). 3600 scenes of T = 25.

**Collisions** — the thesis's generator is unpublished; this is our design (SPEC §Datasets):

- a box [-1, 1]^2 with invisible walls; 3–6 balls (uniform) of radius 0.05 and 1–3 landmarks
  (uniform) of radius U(0.1, 0.2). Landmarks are agents that never move (constant positions), listed
  after the balls in each scene (ids ``ball<i>``, ``landmark<k>``); all masks are True.
- time: a scene lasts 1 time unit, recorded at T = 25 evenly spaced instants (the first is the initial
  state), so one recorded step is 1/24.
- landmarks are placed uniformly, at least 0.15 (3 ball radii) from the walls and from each other
  (surface to surface), so a ball never touches two obstacles at once; balls are placed uniformly,
  not touching a wall, a landmark or each other (0.01 clearance), by vectorised rejection sampling.
- initial speeds U(1, 3) per time unit (0.5–1.5 box widths per scene) in uniform directions: most
  balls hit a wall, about 60% of the scenes have a ball–ball collision and 80% a ball–landmark one
  (``Simulation.ball_hits``, ``landmark_hits``). All balls have the same mass.
- integration: sub-steps short enough that no ball moves more than a quarter of its radius (the
  bound is ``sqrt(sum |v|^2)`` of the scene, which kinetic-energy conservation keeps valid for the
  whole scene), so no contact is missed. After each drift, contacts are resolved: ball–ball pairs in
  5 rounds of disjoint pairs (a round-robin schedule, so every update is a two-body one), each
  approaching touching pair exchanging its normal velocity components (elastic, equal masses:
  momentum and energy kept exactly up to rounding); then ball–landmark contacts (velocity reflected
  about the contact normal); then the walls (as NRI's ``_clamp``, with the ball's radius). An
  approaching overlap is mirrored (the pair or ball is put where it would be had it bounced at
  contact); a separating overlap left by another contact is removed by pushing apart.

Both sets are deterministic by seed, cached as compressed ``.npz`` files (see ``cache_path``) and
split 70/15/15 by ``data.split_indices(total, seed)``; ``synthetic_dataset`` returns the
``TrajectoryDataset`` of one split, with T_obs = 10 (2T/5).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from engine.trajectories.scenes import Scene, TrajectoryDataset, split_indices

GENERATOR_VERSION = "1"
"""part of the cache key: bump it whenever a generator's output changes"""

STEPS = 25
OBSERVED_STEPS = 10
DEFAULT_SCENES = {"charges": 3600, "collisions": 9500}
_STREAM = {"charges": 0, "collisions": 1}
"""mixed into the seed so that the two sets draw independent streams"""

_BATCH = 1024
"""scenes simulated together (keeps the working arrays in cache)"""


@dataclass
class Simulation:
    """Scenes padded to the same number of agents; ``exists`` says which are real."""

    positions: np.ndarray
    """[S, N, T, 2]: float64 from the simulators, float32 from the cache"""
    velocities: np.ndarray
    """[S, N, T, 2] (zeros for landmarks and absent agents), as positions"""
    exists: np.ndarray
    """[S, N] bool"""
    landmark: np.ndarray
    """[S, N] bool: a fixed obstacle"""
    radius: np.ndarray
    """[S, N] (charges: zeros)"""
    charge: np.ndarray
    """[S, N] (collisions: zeros)"""
    ball_hits: np.ndarray
    """[S, N, T] bool: the ball was in a ball–ball collision during the interval ending at step t"""
    landmark_hits: np.ndarray
    """[S, N, T] bool: a ball–landmark collision (for the ball and for the landmark) in that interval"""

    @property
    def collided(self) -> np.ndarray:
        """[S, N, T] bool: in any collision other than with a wall during the interval ending at step t."""
        return self.ball_hits | self.landmark_hits

    @property
    def ball_collisions(self) -> np.ndarray:
        """[S] int: about the ball–ball collisions per scene (flagged (ball, interval) pairs, halved)."""
        return self.ball_hits.sum(axis=(1, 2)) // 2


# ----------------------------------------------------------------------------------------- charges


def _clamp(loc: np.ndarray, vel: np.ndarray, box: float) -> None:
    """NRI's `_clamp`, in place: mirror coordinates past ±box back inside and turn that velocity inward."""
    if not (np.abs(loc) > box).any():
        return
    over = loc > box
    loc[over] = 2 * box - loc[over]
    vel[over] = -np.abs(vel[over])
    under = loc < -box
    loc[under] = -2 * box - loc[under]
    vel[under] = np.abs(vel[under])


def integrate_charges(
    loc: np.ndarray,
    vel: np.ndarray,
    charges: np.ndarray,
    records: int = STEPS,
    sample_freq: int = 100,
    dt: float = 0.001,
    box: float = 5.0,
    strength: float = 1.0,
    max_force: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """NRI's leapfrog from given initial states: loc, vel [S, n, 2], charges [S, n].

    Returns positions and velocities [S, n, records, 2] after ``sample_freq * k`` steps, k = 1..records.
    ``max_force`` defaults to NRI's ``0.1 / dt``."""
    limit = 0.1 / dt if max_force is None else max_force
    scenes, n = charges.shape
    # batch last: [n, 2, S], so that summing the pair forces is one matrix product
    x = np.ascontiguousarray(np.asarray(loc, dtype=np.float64).transpose(1, 2, 0))
    v = np.ascontiguousarray(np.asarray(vel, dtype=np.float64).transpose(1, 2, 0))
    first, second = np.triu_indices(n, k=1)
    pairs = len(first)
    qq = strength * (charges[:, first] * charges[:, second]).T.astype(np.float64)  # [P, S]
    incidence = np.zeros((n, pairs))
    incidence[first, np.arange(pairs)] = 1.0
    incidence[second, np.arange(pairs)] = -1.0

    def kick() -> None:
        diff = x[first] - x[second]  # [P, 2, S]
        r2 = diff[:, 0] ** 2 + diff[:, 1] ** 2
        diff *= (qq / (r2 * np.sqrt(r2)))[:, None, :]
        force = (incidence @ diff.reshape(pairs, 2 * scenes)).reshape(n, 2, scenes)
        np.clip(force, -limit, limit, out=force)
        force *= dt
        v[...] += force

    positions = np.empty((records, n, 2, scenes))
    velocities = np.empty((records, n, 2, scenes))
    _clamp(x, v, box)
    kick()
    for record in range(records):
        for step in range(sample_freq):
            x += dt * v
            _clamp(x, v, box)
            if step == sample_freq - 1:
                positions[record], velocities[record] = x, v
                if record == records - 1:
                    break
            kick()
    return positions.transpose(3, 1, 0, 2), velocities.transpose(3, 1, 0, 2)


def simulate_charges(
    n_scenes: int,
    rng: np.random.Generator,
    steps: int = STEPS,
    particles: int = 5,
    box: float = 5.0,
    loc_std: float = 1.0,
    vel_norm: float = 0.5,
    strength: float = 1.0,
    dt: float = 0.001,
    sample_freq: int = 100,
) -> Simulation:
    """NRI's charged particles (``ChargedParticlesSim`` with charges ±1), ``n_scenes`` at once."""
    charges = rng.choice(np.array([-1.0, 1.0]), size=(n_scenes, particles))
    loc = rng.standard_normal((n_scenes, particles, 2)) * loc_std
    vel = rng.standard_normal((n_scenes, particles, 2))
    vel *= vel_norm / np.linalg.norm(vel, axis=-1, keepdims=True)
    positions = np.empty((n_scenes, particles, steps, 2))
    velocities = np.empty_like(positions)
    for start in range(0, n_scenes, _BATCH):
        part = slice(start, min(start + _BATCH, n_scenes))
        positions[part], velocities[part] = integrate_charges(
            loc[part], vel[part], charges[part], steps, sample_freq, dt, box, strength
        )
    shape = (n_scenes, particles)
    return Simulation(
        positions,
        velocities,
        np.ones(shape, dtype=bool),
        np.zeros(shape, dtype=bool),
        np.zeros(shape),
        charges,
        np.zeros((*shape, steps), dtype=bool),
        np.zeros((*shape, steps), dtype=bool),
    )


# -------------------------------------------------------------------------------------- collisions


def _round_robin(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """n - 1 rounds (n even) of n / 2 disjoint pairs covering every pair once (the circle method)."""
    ring = list(range(n))
    rounds = []
    for _ in range(n - 1):
        pairs = [(ring[i], ring[n - 1 - i]) for i in range(n // 2)]
        rounds.append((np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])))
        ring = [ring[0], ring[-1], *ring[1:-1]]
    return rounds


def _place(
    rng: np.random.Generator,
    todo: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    clear_of: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> np.ndarray:
    """Uniform points in [low, high]^2 ([S] bounds) for the scenes in `todo`, each at least its given
    distance from the listed (centres [S, 2], distances [S], active [S]) others; [S, 2] (zeros elsewhere)."""
    points = np.zeros((len(todo), 2))
    pending = np.flatnonzero(todo)
    for _ in range(10_000):
        if not len(pending):
            return points
        span = (high[pending] - low[pending])[:, None]
        candidates = low[pending][:, None] + span * rng.random((len(pending), 2))
        ok = np.ones(len(pending), dtype=bool)
        for centres, distance, active in clear_of:
            gap = np.linalg.norm(candidates - centres[pending], axis=1)
            ok &= ~active[pending] | (gap >= distance[pending])
        points[pending[ok]] = candidates[ok]
        pending = pending[~ok]
    raise RuntimeError("could not place the collisions scene's agents without overlap")


def simulate_collisions(
    n_scenes: int,
    rng: np.random.Generator,
    steps: int = STEPS,
    balls: tuple[int, int] = (3, 6),
    landmarks: tuple[int, int] = (1, 3),
    ball_radius: float = 0.05,
    landmark_radius: tuple[float, float] = (0.1, 0.2),
    box: float = 1.0,
    speed: tuple[float, float] = (1.0, 3.0),
    duration: float = 1.0,
    max_move: float = 0.25,
) -> Simulation:
    """Bouncing balls among fixed landmarks in [-box, box]^2 (the module docstring has the design).

    Agents are padded to ``balls[1]`` balls then ``landmarks[1]`` landmarks; ``max_move`` is the largest
    distance a ball may move in one sub-step, in ball radii."""
    nb, nl = balls[1], landmarks[1]
    r = ball_radius
    gap = 3 * r
    clearance = 0.01
    ball_count = rng.integers(balls[0], balls[1] + 1, size=n_scenes)
    land_count = rng.integers(landmarks[0], landmarks[1] + 1, size=n_scenes)
    ball_exists = np.arange(nb)[:, None] < ball_count[None, :]  # [B, S]
    land_exists = np.arange(nl)[:, None] < land_count[None, :]  # [L, S]
    radii = np.where(land_exists, rng.uniform(*landmark_radius, size=(nl, n_scenes)), 0.0)  # [L, S]

    centres = np.zeros((nl, n_scenes, 2))
    for k in range(nl):
        others = [(centres[j], radii[j] + radii[k] + gap, land_exists[j]) for j in range(k)]
        centres[k] = _place(rng, land_exists[k], -box + radii[k] + gap, box - radii[k] - gap, others)
    start = np.zeros((nb, n_scenes, 2))
    low = np.full(n_scenes, -box + r + clearance)
    for i in range(nb):
        others = [(centres[k], radii[k] + r + clearance, land_exists[k]) for k in range(nl)]
        others += [(start[j], np.full(n_scenes, 2 * r + clearance), ball_exists[j]) for j in range(i)]
        start[i] = _place(rng, ball_exists[i], low, -low, others)
    angle = rng.uniform(0.0, 2 * np.pi, size=(nb, n_scenes))
    size = np.where(ball_exists, rng.uniform(*speed, size=(nb, n_scenes)), 0.0)
    velocity = np.stack([size * np.cos(angle), size * np.sin(angle)], axis=-1)  # [B, S, 2]

    positions = np.empty((n_scenes, nb + nl, steps, 2))
    velocities = np.zeros((n_scenes, nb + nl, steps, 2))
    ball_hits = np.zeros((n_scenes, nb + nl, steps), dtype=bool)
    landmark_hits = np.zeros((n_scenes, nb + nl, steps), dtype=bool)
    # a bound on every ball's speed for the whole scene: kinetic energy is conserved
    fastest = np.sqrt(nb) * speed[1]
    for first in range(0, n_scenes, _BATCH):
        part = slice(first, min(first + _BATCH, n_scenes))
        x = np.ascontiguousarray(start[:, part].transpose(0, 2, 1))  # [B, 2, S]
        v = np.ascontiguousarray(velocity[:, part].transpose(0, 2, 1))
        c = np.ascontiguousarray(centres[:, part].transpose(0, 2, 1))  # [L, 2, S]
        track, hits = _bounce(
            x,
            v,
            c,
            radii[:, part],
            ball_exists[:, part],
            land_exists[:, part],
            r,
            box,
            steps,
            duration,
            max_move * r,
            fastest,
        )
        positions[part, :nb] = track[0].transpose(3, 1, 0, 2)
        velocities[part, :nb] = track[1].transpose(3, 1, 0, 2)
        positions[part, nb:] = centres[:, part][:, :, None, :].transpose(1, 0, 2, 3)
        ball_hits[part] = hits[0].transpose(2, 1, 0)
        landmark_hits[part] = hits[1].transpose(2, 1, 0)
    exists = np.concatenate([ball_exists, land_exists]).T
    landmark = np.zeros((n_scenes, nb + nl), dtype=bool)
    landmark[:, nb:] = True
    radius = np.concatenate([np.where(ball_exists, r, 0.0), radii]).T
    charge = np.zeros(exists.shape)
    return Simulation(positions, velocities, exists, landmark, radius, charge, ball_hits, landmark_hits)


def _bounce(
    x: np.ndarray,
    v: np.ndarray,
    c: np.ndarray,
    radii: np.ndarray,
    ball_exists: np.ndarray,
    land_exists: np.ndarray,
    r: float,
    box: float,
    steps: int,
    duration: float,
    max_move: float,
    fastest: float,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Integrate one batch in place: x, v [B, 2, S], landmarks c [L, 2, S], radii [L, S].

    ``max_move`` is the longest sub-step move allowed, ``fastest`` a bound on every ball's speed.
    Returns ((positions, velocities) [T, B, 2, S], (ball hits, landmark hits) [T, B + L, S])."""
    nb, nl = len(x), len(c)
    interval = duration / (steps - 1)
    substeps = max(1, int(np.ceil(fastest * interval / max_move)))
    h = interval / substeps
    rounds = []
    for first, second in _round_robin(nb + nb % 2):
        keep = (first < nb) & (second < nb)  # an odd count plays against a dummy
        a, b = first[keep], second[keep]
        rounds.append((a, b, ball_exists[a] & ball_exists[b]))
    touch = [(radii[k] + r) ** 2 for k in range(nl)]
    limit = box - r

    positions = np.empty((steps, *x.shape))
    velocities = np.empty((steps, *x.shape))
    ball_hits = np.zeros((steps, nb + nl, x.shape[-1]), dtype=bool)
    landmark_hits = np.zeros_like(ball_hits)
    positions[0], velocities[0] = x, v
    for step in range(1, steps):
        ball_now, landmark_now = ball_hits[step], landmark_hits[step]
        for _ in range(substeps):
            x += h * v
            for a, b, active in rounds:
                diff = x[a] - x[b]  # [p, 2, S]
                d2 = diff[:, 0] ** 2 + diff[:, 1] ** 2
                pair, scene = np.nonzero(active & (d2 < (2 * r) ** 2))
                if not len(pair):
                    continue
                ia, ib = a[pair], b[pair]
                d = np.sqrt(np.maximum(d2[pair, scene], 1e-24))
                normal = diff[pair, :, scene] / d[:, None]  # [m, 2]
                along = ((v[ia, :, scene] - v[ib, :, scene]) * normal).sum(axis=1)
                closing = along < 0
                exchange = np.where(closing, along, 0.0)[:, None] * normal
                v[ia, :, scene] -= exchange
                v[ib, :, scene] += exchange
                # mirror an approaching overlap; push a separating one apart
                shift = np.where(closing, 2 * r - d, (2 * r - d) / 2)[:, None] * normal
                x[ia, :, scene] += shift
                x[ib, :, scene] -= shift
                ball_now[ia[closing], scene[closing]] = True
                ball_now[ib[closing], scene[closing]] = True
            for k in range(nl):
                diff = x - c[k]  # [B, 2, S]
                d2 = diff[:, 0] ** 2 + diff[:, 1] ** 2
                ball, scene = np.nonzero(ball_exists & land_exists[k] & (d2 < touch[k]))
                if not len(ball):
                    continue
                d = np.sqrt(np.maximum(d2[ball, scene], 1e-24))
                normal = diff[ball, :, scene] / d[:, None]
                along = (v[ball, :, scene] * normal).sum(axis=1)
                closing = along < 0
                v[ball, :, scene] -= (2 * np.where(closing, along, 0.0))[:, None] * normal
                depth = radii[k, scene] + r - d
                x[ball, :, scene] += (np.where(closing, 2 * depth, depth))[:, None] * normal
                landmark_now[ball[closing], scene[closing]] = True
                landmark_now[nb + k, scene[closing]] = True
            _clamp(x, v, limit)
        positions[step], velocities[step] = x, v
    return (positions, velocities), (ball_hits, landmark_hits)


# ------------------------------------------------------------------------------------ the datasets


def default_cache_dir() -> Path:
    """INTERPLAY_CACHE_DIR, else ``~/.cache/interplay/trajectories``."""
    explicit = os.environ.get("INTERPLAY_CACHE_DIR")
    return Path(explicit) if explicit else Path.home() / ".cache" / "interplay" / "trajectories"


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
    return simulate_charges(count, rng) if name == "charges" else simulate_collisions(count, rng)


_FIELDS = ("positions", "velocities", "exists", "landmark", "radius", "charge", "ball_hits", "landmark_hits")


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
            return _frozen(Simulation(*(stored[key] for key in _FIELDS)))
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
