"""The charged-particle simulator of Neural Relational Inference (Kipf, Fetaya, Wang,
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
"""

from __future__ import annotations

import numpy as np

from engine.trajectories.simulation import SIMULATION_BATCH, STEPS, Simulation


def clamp_to_box(loc: np.ndarray, vel: np.ndarray, box: float) -> None:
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
    clamp_to_box(x, v, box)
    kick()
    for record in range(records):
        for step in range(sample_freq):
            x += dt * v
            clamp_to_box(x, v, box)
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
    for start in range(0, n_scenes, SIMULATION_BATCH):
        part = slice(start, min(start + SIMULATION_BATCH, n_scenes))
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
