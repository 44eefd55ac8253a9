"""The thesis's generator is unpublished; this is our design (SPEC §Datasets):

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
"""

from __future__ import annotations

import numpy as np

from engine.trajectories.charges import clamp_to_box
from engine.trajectories.simulation import SIMULATION_BATCH, STEPS, Simulation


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
    pair_hits = []  # [H, 4] per batch: (scene, a, b, step)
    # a bound on every ball's speed for the whole scene: kinetic energy is conserved
    fastest = np.sqrt(nb) * speed[1]
    for first in range(0, n_scenes, SIMULATION_BATCH):
        part = slice(first, min(first + SIMULATION_BATCH, n_scenes))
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
        events = hits[2].copy()
        events[:, 0] += first  # the batch's scenes are the set's from `first` on
        pair_hits.append(events)
    exists = np.concatenate([ball_exists, land_exists]).T
    landmark = np.zeros((n_scenes, nb + nl), dtype=bool)
    landmark[:, nb:] = True
    radius = np.concatenate([np.where(ball_exists, r, 0.0), radii]).T
    charge = np.zeros(exists.shape)
    pairs = np.concatenate(pair_hits) if pair_hits else np.zeros((0, 4), dtype=np.int32)
    order = np.lexsort((pairs[:, 2], pairs[:, 1], pairs[:, 3], pairs[:, 0]))  # by scene, step, a, b
    return Simulation(
        positions, velocities, exists, landmark, radius, charge, ball_hits, landmark_hits, pairs[order]
    )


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
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Integrate one batch in place: x, v [B, 2, S], landmarks c [L, 2, S], radii [L, S].

    ``max_move`` is the longest sub-step move allowed, ``fastest`` a bound on every ball's speed.
    Returns ((positions, velocities) [T, B, 2, S], (ball hits, landmark hits) [T, B + L, S], and
    the pairs' collisions [H, 4] (scene, a, b, step), a < b, landmark k as agent B + k))."""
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
    events: list[np.ndarray] = []  # [m, 4] (scene, a, b, step) as they happen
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
                low, high = np.minimum(ia, ib)[closing], np.maximum(ia, ib)[closing]
                events.append(np.stack([scene[closing], low, high, np.full(len(low), step)], axis=1))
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
                hit = ball[closing]
                events.append(
                    np.stack(
                        [scene[closing], hit, np.full(len(hit), nb + k), np.full(len(hit), step)], axis=1
                    )
                )
            clamp_to_box(x, v, limit)
        positions[step], velocities[step] = x, v
    pairs = np.concatenate(events).astype(np.int32) if events else np.zeros((0, 4), dtype=np.int32)
    # one row per collision and interval: a pair that touched over several sub-steps counts once
    pairs = np.unique(pairs, axis=0) if len(pairs) else pairs
    return (positions, velocities), (ball_hits, landmark_hits, pairs)
