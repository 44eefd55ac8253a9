"""Small inputs several engine test modules share: a stepper for the one `run()` loop, and a user's
trajectory rows of agents walking straight lines."""

from __future__ import annotations

import time

import numpy as np


class Counter:
    """A stepper of `pause_s` steps that converges at `converge_at`."""

    def __init__(self, converge_at: int | None = None, pause_s: float = 0.0) -> None:
        self.count, self.converge_at, self.pause_s = 0, converge_at, pause_s

    @property
    def done(self) -> bool:
        return self.converge_at is not None and self.count >= self.converge_at

    def step(self) -> dict[str, float]:
        time.sleep(self.pause_s)
        self.count += 1
        return {"count": float(self.count)}


def straight_walker_rows(seed: int, agents: int = 4, frames: int = 60) -> str:
    """'frame agent x y' lines of `agents` walking straight from random starts at random velocities."""
    generator = np.random.default_rng(seed)
    lines = []
    for agent in range(agents):
        start, velocity = generator.normal(size=2), generator.normal(scale=0.1, size=2)
        lines += [
            f"{frame} {agent} {start[0] + velocity[0] * frame} {start[1] + velocity[1] * frame}"
            for frame in range(frames)
        ]
    return "\n".join(lines)
