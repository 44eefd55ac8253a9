"""What every trajectory simulator returns (`Simulation`) and the constants they share."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STEPS = 25
"""recorded steps per scene"""

SIMULATION_BATCH = 1024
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
    pair_hits: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), dtype=np.int32))
    """[H, 4] int32 (scene, agent a, agent b, step), a < b: agents a and b collided during the interval
    ending at that step (ball–ball or ball–landmark; each collision once). Table 4.3's labels"""

    def pair_collided(self, scene: int) -> np.ndarray:
        """[N, N, T] bool: which pairs of `scene` collided in the interval ending at step t (symmetric)."""
        agents, steps = self.exists.shape[1], self.positions.shape[2]
        collided = np.zeros((agents, agents, steps), dtype=bool)
        events = self.pair_hits[self.pair_hits[:, 0] == scene]
        collided[events[:, 1], events[:, 2], events[:, 3]] = True
        collided[events[:, 2], events[:, 1], events[:, 3]] = True
        return collided

    @property
    def collided(self) -> np.ndarray:
        """[S, N, T] bool: in any collision other than with a wall during the interval ending at step t."""
        return self.ball_hits | self.landmark_hits

    @property
    def ball_collisions(self) -> np.ndarray:
        """[S] int: about the ball–ball collisions per scene (flagged (ball, interval) pairs, halved)."""
        return self.ball_hits.sum(axis=(1, 2)) // 2
