"""CartPole-v1 for K members, gymnasium 1.4.0's dynamics vectorized (bit-identical: tests/test_fleet_envs.py)."""

import math
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from sb3_dbrm.fleet.envs.batched import BatchedFleetEnv


class CartPoleFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control CartPoleEnv (tested in tests/test_fleet_envs.py).

    Euler integration, termination outside ±2.4 m or ±12°, reward 1 per step including the
    terminating one (``sutton_barto_reward=True``: 0, and -1 on termination).

    :param sutton_barto_reward: the reward of the gymnasium env's keyword argument
    """

    base_id = "CartPole-v1"
    state_dim = 4
    supported_kwargs = ("sutton_barto_reward",)

    GRAVITY = 9.8
    MASSCART = 1.0
    MASSPOLE = 0.1
    TOTAL_MASS = MASSPOLE + MASSCART
    LENGTH = 0.5  # half the pole's length
    POLEMASS_LENGTH = MASSPOLE * LENGTH
    FORCE_MAG = 10.0
    TAU = 0.02
    THETA_THRESHOLD_RADIANS = 12 * 2 * math.pi / 360
    X_THRESHOLD = 2.4

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | np.ndarray | float = 0.0,
        max_episode_steps: int | None = None,
        env_id: str | None = None,
        sutton_barto_reward: bool = False,
    ) -> None:
        self.sutton_barto_reward = bool(sutton_barto_reward)
        super().__init__(seeds, noise_levels, max_episode_steps, env_id)

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        high = np.array([self.X_THRESHOLD * 2, np.inf, self.THETA_THRESHOLD_RADIANS * 2, np.inf], dtype=np.float32)
        return spaces.Box(-high, high, dtype=np.float32), spaces.Discrete(2)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low=-0.05, high=0.05, size=(4,))

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, x_dot, theta, theta_dot = states.T
        force = np.where(actions == 1, self.FORCE_MAG, -self.FORCE_MAG)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        # the operations of gymnasium's step, in its order, so that the results are bit-identical
        temp = (force + self.POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / self.TOTAL_MASS
        thetaacc = (self.GRAVITY * sintheta - costheta * temp) / (
            self.LENGTH * (4.0 / 3.0 - self.MASSPOLE * np.square(costheta) / self.TOTAL_MASS)
        )
        xacc = temp - self.POLEMASS_LENGTH * thetaacc * costheta / self.TOTAL_MASS
        x = x + self.TAU * x_dot
        x_dot = x_dot + self.TAU * xacc
        theta = theta + self.TAU * theta_dot
        theta_dot = theta_dot + self.TAU * thetaacc
        terminated = (
            (x < -self.X_THRESHOLD)
            | (x > self.X_THRESHOLD)
            | (theta < -self.THETA_THRESHOLD_RADIANS)
            | (theta > self.THETA_THRESHOLD_RADIANS)
        )
        rewards = np.where(terminated, -1.0, 0.0) if self.sutton_barto_reward else np.ones(len(states))
        return np.stack([x, x_dot, theta, theta_dot], axis=1), rewards, terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        return states.astype(np.float32)
