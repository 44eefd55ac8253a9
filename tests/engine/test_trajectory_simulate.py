"""The synthetic trajectory sets: NRI's charged particles and our balls among landmarks."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from engine.trajectories import collisions
from engine.trajectories import simulate as sim
from engine.trajectories.data import load_dataset
from engine.trajectories.simulate import (
    cache_path,
    integrate_charges,
    simulate_charges,
    simulate_collisions,
    synthetic_arrays,
    synthetic_dataset,
)

SCENES = 40


def nri_reference(loc: np.ndarray, vel: np.ndarray, charges: np.ndarray, length: int, sample_freq: int):
    """NRI's ChargedParticlesSim.sample_trajectory (data/synthetic_sim.py), ported line by line for one
    scene with the random draws given: loc, vel [2, n], charges [n]; returns loc, vel [T_save, 2, n]."""
    box, dt, strength = 5.0, 0.001, 1.0
    max_f = 0.1 / dt
    n = len(charges)

    def clamp(loc, vel):
        over = loc > box
        loc[over] = 2 * box - loc[over]
        vel[over] = -np.abs(vel[over])
        under = loc < -box
        loc[under] = -2 * box - loc[under]
        vel[under] = np.abs(vel[under])
        return loc, vel

    def l2(a, b):
        a_norm = (a**2).sum(axis=1).reshape(a.shape[0], 1)
        b_norm = (b**2).sum(axis=1).reshape(1, b.shape[0])
        return a_norm + b_norm - 2 * a.dot(b.transpose())

    def force(loc_next, edges):
        forces_size = strength * edges / np.power(l2(loc_next.T, loc_next.T), 3.0 / 2.0)
        np.fill_diagonal(forces_size, 0)
        f = (
            forces_size.reshape(1, n, n)
            * np.concatenate(
                (
                    np.subtract.outer(loc_next[0, :], loc_next[0, :]).reshape(1, n, n),
                    np.subtract.outer(loc_next[1, :], loc_next[1, :]).reshape(1, n, n),
                )
            )
        ).sum(axis=-1)
        f[f > max_f] = max_f
        f[f < -max_f] = -max_f
        return f

    t_save = int(length / sample_freq - 1)
    edges = charges.reshape(n, 1).dot(charges.reshape(1, n))
    out_loc, out_vel = np.zeros((t_save, 2, n)), np.zeros((t_save, 2, n))
    loc_next, vel_next = loc.copy(), vel.copy()
    out_loc[0], out_vel[0] = clamp(loc_next, vel_next)
    counter = 0
    with np.errstate(divide="ignore", invalid="ignore"):  # the diagonal, zeroed by fill_diagonal
        vel_next += dt * force(loc_next, edges)
        for i in range(1, length):
            loc_next += dt * vel_next
            loc_next, vel_next = clamp(loc_next, vel_next)
            if i % sample_freq == 0:
                out_loc[counter], out_vel[counter] = loc_next, vel_next
                counter += 1
            vel_next += dt * force(loc_next, edges)
    return out_loc, out_vel


def test_charges_follow_nri_step_for_step() -> None:
    rng = np.random.default_rng(3)
    scenes, n = 4, 5
    charges = rng.choice([-1.0, 1.0], size=(scenes, n))
    loc = rng.standard_normal((scenes, n, 2))
    loc[0, 0] = [5.3, -5.2]  # starts outside the box: NRI's initial clamp
    vel = rng.standard_normal((scenes, n, 2))
    vel *= 0.5 / np.linalg.norm(vel, axis=-1, keepdims=True)
    positions, velocities = integrate_charges(loc, vel, charges)  # 25 records of 100 steps
    assert positions.shape == velocities.shape == (scenes, n, 25, 2)
    for s in range(scenes):
        ref_loc, ref_vel = nri_reference(loc[s].T, vel[s].T, charges[s], length=2600, sample_freq=100)
        ours, theirs = (
            np.stack([positions[s], velocities[s]]),
            np.stack([ref_loc, ref_vel]).transpose(0, 3, 1, 2),
        )
        # the same to rounding at first; close encounters then amplify rounding (NRI's |a|^2 + |b|^2 - 2ab)
        np.testing.assert_allclose(ours[:, :, :5], theirs[:, :, :5], rtol=0, atol=1e-10)
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-5)


def test_opposite_charges_attract_and_like_charges_repel() -> None:
    loc = np.array([[[-0.5, 0.0], [0.5, 0.0]]] * 2)
    vel = np.zeros_like(loc)
    charges = np.array([[1.0, -1.0], [1.0, 1.0]])
    positions, _ = integrate_charges(loc, vel, charges, records=1, sample_freq=50)
    gap = positions[:, 1, 0, 0] - positions[:, 0, 0, 0]
    assert gap[0] < 1.0 < gap[1]
    assert np.allclose(positions[..., 1], 0.0)  # the force is along the line joining them
    assert np.isclose(positions[0, 0, 0, 0] + positions[0, 1, 0, 0], 0.0)  # and symmetric


def test_charges_dataset_shapes_walls_and_charges(tmp_path: Path) -> None:
    data = synthetic_dataset("charges", "train", seed=0, scenes=SCENES, cache_dir=tmp_path)
    assert data.name == "charges" and data.split == "train" and len(data) == 28
    assert data.observed_steps == 10 and data.scale == 1.0 and data.unit == "" and data.steps == 25
    for scene in data.scenes:
        assert scene.positions.shape == (5, 25, 2) and scene.positions.dtype == np.float32
        assert scene.mask.shape == (5, 25) and scene.mask.all()
        assert np.isfinite(scene.positions).all() and np.abs(scene.positions).max() <= 5.0
        assert len(scene.agent_ids) == 5
    whole = synthetic_arrays("charges", 0, SCENES, tmp_path)
    assert set(np.unique(whole.charge)) == {-1.0, 1.0}
    speed = np.linalg.norm(simulate_charges(20, np.random.default_rng(1), steps=2).velocities, axis=-1)
    assert 0.1 < speed.mean() < 2.0  # starts at 0.5; the dynamics change it, but not wildly in 200 steps


def collision_scenes(seed: int = 0, count: int = SCENES) -> sim.Simulation:
    return simulate_collisions(count, np.random.default_rng(seed))


def test_collisions_agent_counts_and_landmarks_stand_still(tmp_path: Path) -> None:
    data = synthetic_dataset("collisions", "test", seed=2, scenes=SCENES, cache_dir=tmp_path)
    assert len(data) == 6 and data.observed_steps == 10 and data.steps == 25
    for scene in data.scenes:
        balls = [i for i, name in enumerate(scene.agent_ids) if name.startswith("ball")]
        marks = [i for i, name in enumerate(scene.agent_ids) if name.startswith("landmark")]
        assert 3 <= len(balls) <= 6 and 1 <= len(marks) <= 3 and len(balls) + len(marks) == scene.agents
        assert scene.mask.all() and scene.positions.shape == (scene.agents, 25, 2)
        assert (scene.positions[marks] == scene.positions[marks, :1]).all()
        assert (np.abs(np.diff(scene.positions[balls], axis=1)).sum(axis=(1, 2)) > 0).all()
    whole = collision_scenes()
    counts = (whole.exists & ~whole.landmark).sum(axis=1)
    assert counts.min() >= 3 and counts.max() <= 6 and len(np.unique(counts)) > 1
    radii = whole.radius[whole.exists & whole.landmark]
    assert radii.min() >= 0.1 and radii.max() <= 0.2
    assert (whole.velocities[whole.landmark] == 0).all()


def test_balls_stay_in_the_box_and_do_not_overlap() -> None:
    whole = collision_scenes(seed=4)
    worst = -np.inf
    for s in range(len(whole.exists)):
        keep = np.flatnonzero(whole.exists[s])
        pos, radius, landmark = whole.positions[s, keep], whole.radius[s, keep], whole.landmark[s, keep]
        assert np.abs(pos[~landmark]).max() <= 1.0 - 0.05 + 1e-9
        distance = np.linalg.norm(pos[:, None] - pos[None], axis=-1)  # [n, n, T]
        touching = (radius[:, None] + radius[None])[..., None]
        pairs = ~(landmark[:, None] & landmark[None]) & ~np.eye(len(keep), dtype=bool)
        worst = max(worst, float((touching - distance)[pairs].max()))
    assert worst < 0.005  # a tenth of a ball radius, at the recorded steps


def test_kinetic_energy_is_conserved_and_collisions_happen() -> None:
    whole = collision_scenes(seed=5)
    energy = (whole.velocities**2).sum(axis=(1, 3))  # [S, T]
    np.testing.assert_allclose(energy, energy[:, :1].repeat(25, axis=1), rtol=1e-9)
    assert (whole.ball_collisions > 0).mean() > 0.3
    assert whole.landmark_hits.any(axis=(1, 2)).mean() > 0.3
    # and the speeds change: collisions are not all with walls
    speed = np.linalg.norm(whole.velocities[:, :6], axis=-1)
    assert (np.abs(speed[:, :, -1] - speed[:, :, 0]) > 1e-3).any()


def bounce(x, v, centres=None, radii=None, steps=3):
    """One scene through the integrator: x, v [B, 2] balls; optional landmarks centres [L, 2], radii [L]."""
    centres = np.zeros((1, 2)) if centres is None else np.asarray(centres, dtype=float)
    radii = np.zeros(1) if radii is None else np.asarray(radii, dtype=float)
    balls = len(x)
    (positions, velocities), hits = collisions._bounce(
        np.asarray(x, dtype=float)[..., None].copy(),
        np.asarray(v, dtype=float)[..., None].copy(),
        centres[..., None],
        radii[:, None],
        np.ones((balls, 1), dtype=bool),
        (radii > 0)[:, None],
        0.05,
        1.0,
        steps,
        1.0,
        0.0125,
        4.0,
    )
    ball_hits, landmark_hits, pairs = hits
    return positions[..., 0], velocities[..., 0], (ball_hits[..., 0], landmark_hits[..., 0], pairs)


def test_head_on_equal_masses_exchange_velocities() -> None:
    positions, velocities, (ball_hits, _, pairs) = bounce(
        [[-0.3, 0.0], [0.3, 0.0]], [[1.0, 0.0], [-0.5, 0.0]]
    )
    np.testing.assert_allclose(velocities[-1], [[-0.5, 0.0], [1.0, 0.0]], atol=1e-12)
    # contact at t = 1/3, at x = 1/30 ± 0.05; the mirrored overlap puts them where the exact bounce does
    np.testing.assert_allclose(positions[1], [[-0.05, 0.0], [0.3, 0.0]], atol=1e-9)
    assert ball_hits[1, :2].all()  # within the first interval (0.5 long): they meet at t = 0.333
    assert pairs.tolist() == [[0, 0, 1, 1]]  # scene 0, balls 0 and 1, the interval ending at step 1


def test_oblique_collision_keeps_momentum_and_energy() -> None:
    v0 = np.array([[1.0, 0.2], [-0.3, 0.1], [0.0, 0.0]])
    _, velocities, _ = bounce([[-0.3, 0.02], [0.3, -0.03], [0.0, 0.8]], v0, steps=2)
    v1 = velocities[-1]
    assert not np.allclose(v1, v0)
    np.testing.assert_allclose(v1.sum(axis=0), v0.sum(axis=0), atol=1e-12)
    np.testing.assert_allclose((v1**2).sum(), (v0**2).sum(), rtol=1e-12)


def test_a_ball_bounces_off_a_landmark_and_a_wall() -> None:
    positions, velocities, (_, landmark_hits, pairs) = bounce(
        [[-0.61, 0.0], [0.901, 0.5]], [[1.0, 0.0], [0.4, 0.0]], centres=[[0.0, 0.0]], radii=[0.15]
    )
    np.testing.assert_allclose(velocities[-1], [[-1.0, 0.0], [-0.4, 0.0]], atol=1e-12)
    assert landmark_hits[1, 0] and landmark_hits[1, 2] and not landmark_hits[1, 1]
    assert pairs.tolist() == [[0, 0, 2, 1]]  # ball 0 and the landmark (agent 2); the wall is no pair
    # contact with the landmark at t = 0.41, with the wall at t = 0.1225 (both between sub-steps): the
    # mirrored overlaps put the balls exactly where the bounces do
    expected = [[[-0.29, 0.0], [0.799, 0.5]], [[-0.79, 0.0], [0.599, 0.5]]]
    np.testing.assert_allclose(positions[1:], expected, atol=1e-9)


def test_same_seed_same_data_other_seed_other_data(tmp_path: Path) -> None:
    for name in ("charges", "collisions"):
        first = synthetic_arrays(name, 7, SCENES, tmp_path / "a")
        again = synthetic_arrays(name, 7, SCENES, tmp_path / "b")  # generated afresh
        other = synthetic_arrays(name, 8, SCENES, tmp_path / "a")
        for key in sim._FIELDS:
            np.testing.assert_array_equal(getattr(first, key), getattr(again, key))
        assert first.positions.shape[0] == other.positions.shape[0] == SCENES
        assert not np.allclose(first.positions[:, :, 0], other.positions[:, :, 0])
    charges = synthetic_arrays("charges", 7, SCENES, tmp_path / "a")
    collisions = synthetic_arrays("collisions", 7, SCENES, tmp_path / "a")
    assert not np.allclose(charges.positions[:, :3, 0], collisions.positions[:, :3, 0])


def test_the_cache_file_is_reused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = synthetic_dataset("collisions", "val", seed=1, scenes=SCENES, cache_dir=tmp_path)
    path = cache_path("collisions", 1, SCENES, tmp_path)
    assert path.is_file() and path.suffix == ".npz" and sim.GENERATOR_VERSION in path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary left behind
    inode = path.stat().st_ino
    sim._load.cache_clear()  # forget the in-memory copy: the file itself must be read

    def no_generating(*args, **kwargs):
        raise AssertionError("regenerated instead of loading the cache")

    monkeypatch.setattr(sim, "simulate", no_generating)
    again = synthetic_dataset("collisions", "validation", seed=1, scenes=SCENES, cache_dir=tmp_path)
    assert path.stat().st_ino == inode  # read, not rewritten (a write replaces the file: a new inode)
    assert [s.agent_ids for s in again.scenes] == [s.agent_ids for s in data.scenes]
    for a, b in zip(again.scenes, data.scenes, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
    with pytest.raises(AssertionError, match="regenerated"):
        synthetic_dataset("collisions", "val", seed=1, scenes=SCENES + 1, cache_dir=tmp_path)


def test_splits_are_70_15_15_and_partition_the_set(tmp_path: Path) -> None:
    splits = {
        split: synthetic_dataset("charges", split, seed=3, scenes=SCENES, cache_dir=tmp_path)
        for split in ("train", "val", "test")
    }
    assert {split: len(data) for split, data in splits.items()} == {"train": 28, "val": 6, "test": 6}
    whole = synthetic_arrays("charges", 3, SCENES, tmp_path).positions
    starts = sorted(tuple(s.positions[:, 0].ravel()) for data in splits.values() for s in data.scenes)
    assert starts == sorted(tuple(scene[:, 0].ravel()) for scene in whole)
    with pytest.raises(ValueError, match="split"):
        synthetic_dataset("charges", "everything", scenes=SCENES, cache_dir=tmp_path)
    with pytest.raises(ValueError, match="synthetic"):
        synthetic_dataset("springs", "train", scenes=SCENES, cache_dir=tmp_path)


def test_load_dataset_uses_the_cache_dir_set(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sim, "_cache_dir", None)  # restored after the test
    sim.use_cache_dir(tmp_path)
    monkeypatch.setitem(sim.DEFAULT_SCENES, "charges", SCENES)  # keep the default set small here
    data = load_dataset("charges", "val", seed=4)
    assert len(data) == 6 and data.observed_steps == 10
    assert cache_path("charges", 4, SCENES, tmp_path).is_file()


def test_the_cache_keeps_its_size_cap_by_deleting_the_least_recently_used_sets(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sim, "_cache_dir", None)  # restored after the test
    monkeypatch.setattr(sim, "_cache_max_bytes", sim.DEFAULT_CACHE_MAX_BYTES)
    foreign = tmp_path / "notes.npz"
    foreign.write_bytes(b"x" * 10_000)
    sim.use_cache_dir(tmp_path, max_bytes=10**12)
    synthetic_arrays("charges", 0, SCENES)
    one_set = cache_path("charges", 0, SCENES, tmp_path).stat().st_size
    sim.use_cache_dir(tmp_path, max_bytes=int(2.5 * one_set))  # room for two sets
    for seed in (1, 2):
        synthetic_arrays("charges", seed, SCENES)
        time.sleep(0.02)  # distinct mtimes
    sim._load.cache_clear()
    synthetic_arrays("charges", 0, SCENES)  # read from disk: now the most recently used
    time.sleep(0.02)
    synthetic_arrays("charges", 3, SCENES)  # written: the least recently used go
    kept = {seed for seed in range(4) if cache_path("charges", seed, SCENES, tmp_path).exists()}
    assert kept == {0, 3}
    assert foreign.exists()  # not a generated set: never deleted
    assert sum(path.stat().st_size for path in tmp_path.glob("charges-*.npz")) <= 2.5 * one_set
    sim.use_cache_dir(tmp_path, max_bytes=0)
    synthetic_arrays("charges", 4, SCENES)  # a zero cap keeps the set in use only
    assert [path.name for path in tmp_path.glob("charges-*.npz")] == [cache_path("charges", 4, SCENES).name]


def test_collisions_label_each_colliding_pair_as_the_balls_hits_say() -> None:
    """Table 4.3's labels: every (scene, a, b, step) pair event is a ball–ball hit of both balls or
    a ball–landmark hit of both, at touching distance; every flagged hit has its pair; charges have none."""
    made = collision_scenes(seed=4, count=200)
    events = made.pair_hits
    assert events.shape[1] == 4 and len(events) > 100 and (events[:, 1] < events[:, 2]).all()
    assert len(np.unique(events, axis=0)) == len(events)  # each collision once
    scene, a, b, step = events.T
    landmark_b = made.landmark[scene, b]
    assert not made.landmark[scene, a].any()  # the lower index is always a ball
    balls = ~landmark_b
    assert made.ball_hits[scene[balls], a[balls], step[balls]].all()
    assert made.ball_hits[scene[balls], b[balls], step[balls]].all()
    assert made.landmark_hits[scene[~balls], a[~balls], step[~balls]].all()
    assert made.landmark_hits[scene[~balls], b[~balls], step[~balls]].all()
    # near each other at the end of that interval (touching, give or take one step's travel)
    gap = np.linalg.norm(made.positions[scene, a, step] - made.positions[scene, b, step], axis=-1)
    assert (gap <= made.radius[scene, a] + made.radius[scene, b] + 0.5).all()
    # and the other way: a flagged ball hit belongs to some pair of that scene and step
    for s, i, t in zip(*np.nonzero(made.ball_hits), strict=True):
        here = (scene == s) & (step == t) & ~landmark_b
        assert ((a[here] == i) | (b[here] == i)).any(), (s, i, t)
    dense = made.pair_collided(int(scene[0]))
    assert dense[a[0], b[0], step[0]] and dense[b[0], a[0], step[0]]
    assert len(simulate_charges(4, np.random.default_rng(0)).pair_hits) == 0
