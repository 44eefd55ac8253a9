"""What every trajectory simulator returns (`Simulation`) and the constants they share."""

from __future__ import annotations

from dataclasses import dataclass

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

    @property
    def collided(self) -> np.ndarray:
        """[S, N, T] bool: in any collision other than with a wall during the interval ending at step t."""
        return self.ball_hits | self.landmark_hits

    @property
    def ball_collisions(self) -> np.ndarray:
        """[S] int: about the ball–ball collisions per scene (flagged (ball, interval) pairs, halved)."""
        return self.ball_hits.sum(axis=(1, 2)) // 2
