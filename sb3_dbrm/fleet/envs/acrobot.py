"""Acrobot-v1 for K members, gymnasium 1.4.0's dynamics vectorized (to about 1e-10: tests/test_fleet_envs.py)."""

import math

import numpy as np
from gymnasium import spaces

from sb3_dbrm.fleet.envs.batched import BatchedFleetEnv


class AcrobotFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control AcrobotEnv (tested in tests/test_fleet_envs.py).

    The book dynamics (``book_or_nips="book"``), one rk4 step of ``dt = 0.2`` s, angles wrapped to
    [-π, π], velocities bounded to ±4π and ±9π, no torque noise; reward -1, 0 on reaching the height.
    As in gymnasium, a reset state is drawn in float64, rounded to float32, and observed in float32.
    Squares are ``x * x`` (numpy's array ``**``), where gymnasium's numpy scalars call libm's ``pow``:
    about 0.1% of them differ by one ulp, which stays far below float32 resolution over an episode
    (bit-exact squares would need a Dekker test per rk4 stage, about +50% per step).
    """

    base_id = "Acrobot-v1"
    state_dim = 4

    DT = 0.2
    LINK_LENGTH_1 = 1.0
    LINK_MASS_1 = 1.0
    LINK_MASS_2 = 1.0
    LINK_COM_POS_1 = 0.5
    LINK_COM_POS_2 = 0.5
    LINK_MOI = 1.0
    MAX_VEL_1 = 4 * math.pi
    MAX_VEL_2 = 9 * math.pi
    AVAIL_TORQUE = np.array([-1.0, 0.0, +1])

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        high = np.array([1.0, 1.0, 1.0, 1.0, self.MAX_VEL_1, self.MAX_VEL_2], dtype=np.float32)
        return spaces.Box(low=-high, high=high, dtype=np.float32), spaces.Discrete(3)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)

    def _reset_observation(self, states: np.ndarray) -> np.ndarray:
        # gymnasium keeps the reset state in float32, so its first observation is computed in float32
        return self._observe(states.astype(np.float32))

    def _derivatives(self, s: np.ndarray, torque: np.ndarray) -> np.ndarray:
        m1, m2 = self.LINK_MASS_1, self.LINK_MASS_2
        l1 = self.LINK_LENGTH_1
        lc1, lc2 = self.LINK_COM_POS_1, self.LINK_COM_POS_2
        I1 = I2 = self.LINK_MOI  # gymnasium's names
        g = 9.8
        a = torque
        theta1, theta2, dtheta1, dtheta2 = s.T
        # gymnasium's _dsdt, operation for operation (each cosine and sine of theta2 computed once)
        cos2, sin2 = np.cos(theta2), np.sin(theta2)
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos2) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos2) + I2
        phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - math.pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dtheta2**2 * sin2
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - math.pi / 2)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * sin2 - phi2) / (m2 * lc2**2 + I2 - d2**2 / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack([dtheta1, dtheta2, ddtheta1, ddtheta2], axis=1)

    @staticmethod
    def _wrap(x: np.ndarray, m: float, M: float) -> np.ndarray:
        diff = M - m
        while (above := x > M).any():
            x = np.where(above, x - diff, x)
        while (below := x < m).any():
            x = np.where(below, x + diff, x)
        return x

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        torque = self.AVAIL_TORQUE[actions]
        # gymnasium's rk4 over [0, dt] (the torque's derivative is 0, so it stays a separate input)
        dt = self.DT - 0
        dt2 = dt / 2.0
        k1 = self._derivatives(states, torque)
        k2 = self._derivatives(states + dt2 * k1, torque)
        k3 = self._derivatives(states + dt2 * k2, torque)
        k4 = self._derivatives(states + dt * k3, torque)
        ns = states + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ns[:, 0] = self._wrap(ns[:, 0], -math.pi, math.pi)
        ns[:, 1] = self._wrap(ns[:, 1], -math.pi, math.pi)
        ns[:, 2] = np.clip(ns[:, 2], -self.MAX_VEL_1, self.MAX_VEL_1)
        ns[:, 3] = np.clip(ns[:, 3], -self.MAX_VEL_2, self.MAX_VEL_2)
        terminated = -np.cos(ns[:, 0]) - np.cos(ns[:, 1] + ns[:, 0]) > 1.0
        rewards = np.where(terminated, 0.0, -1.0)
        return ns, rewards, terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        s0, s1, s2, s3 = states.T
        return np.stack([np.cos(s0), np.sin(s0), np.cos(s1), np.sin(s1), s2, s3], axis=1).astype(np.float32)
