"""MountainCar-v0 for K members, gymnasium 1.4.0's dynamics vectorized (bit-identical: tests/test_fleet_envs.py)."""

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from sb3_dbrm.fleet.envs.batched import BatchedFleetEnv


class MountainCarFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control MountainCarEnv (tested in tests/test_fleet_envs.py).

    Inelastic left wall, termination at position >= 0.5 with velocity >= ``goal_velocity``, reward -1.

    :param goal_velocity: the gymnasium env's keyword argument
    """

    base_id = "MountainCar-v0"
    state_dim = 2
    supported_kwargs = ("goal_velocity",)

    MIN_POSITION = -1.2
    MAX_POSITION = 0.6
    MAX_SPEED = 0.07
    GOAL_POSITION = 0.5
    FORCE = 0.001
    GRAVITY = 0.0025

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | np.ndarray | float = 0.0,
        max_episode_steps: int | None = None,
        env_id: str | None = None,
        goal_velocity: float = 0,
    ) -> None:
        self.goal_velocity = goal_velocity
        super().__init__(seeds, noise_levels, max_episode_steps, env_id)

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        low = np.array([self.MIN_POSITION, -self.MAX_SPEED], dtype=np.float32)
        high = np.array([self.MAX_POSITION, self.MAX_SPEED], dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32), spaces.Discrete(3)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(low=-0.6, high=-0.4), 0])

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        position, velocity = states.T
        velocity = velocity + ((actions - 1) * self.FORCE + np.cos(3 * position) * (-self.GRAVITY))
        velocity = np.clip(velocity, -self.MAX_SPEED, self.MAX_SPEED)
        position = np.clip(position + velocity, self.MIN_POSITION, self.MAX_POSITION)
        velocity = np.where((position == self.MIN_POSITION) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.GOAL_POSITION) & (velocity >= self.goal_velocity)
        return np.stack([position, velocity], axis=1), np.full(len(states), -1.0), terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        return states.astype(np.float32)
