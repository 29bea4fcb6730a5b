"""
Two classical divergence examples of linear value prediction, as envs and as expected updates.

The update routines work on :class:`LinearTransitions`, the expected transitions of a fixed policy
with linear values v_θ(s) = θ·φ(s): one row per state, weighted by a state distribution μ. Each
returns the whole sequence θ_0, ..., θ_n so tests and figures can show divergence or convergence.

- Least-squares value iteration (the projected Bellman iteration of Example A.1, thesis Eq. A.3).
- Semi-gradient TD(0), the expected update of off-policy TD / Q-learning (target held constant).
- Residual gradient: gradient descent on the mean squared Bellman error, DBRM's update (thesis Eq. 3.1).
  Both examples have deterministic transitions under the evaluated policy, so the residual
  gradient needs no double sampling there (thesis Section 3.2).
"""

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class LinearTransitions(NamedTuple):
    """Expected transitions of a policy with linear features, one row per state."""

    features: np.ndarray  # φ(s), shape (n_states, d)
    rewards: np.ndarray  # E[r | s], shape (n_states,)
    next_features: np.ndarray  # E[φ(s') | s] under the evaluated policy, shape (n_states, d)
    weights: np.ndarray  # state distribution μ, shape (n_states,), summing to 1


def bellman_errors(theta: np.ndarray, transitions: LinearTransitions, gamma: float) -> np.ndarray:
    """δ(s) = θ·φ(s) - r(s) - γ θ·φ(s'), one per state."""
    phi, r, phi_next, _ = transitions
    return phi @ theta - r - gamma * phi_next @ theta


def mean_squared_bellman_error(theta: np.ndarray, transitions: LinearTransitions, gamma: float) -> float:
    """MSBE(θ) = Σ_s μ(s) δ(s)², the objective the residual gradient descends."""
    return float(transitions.weights @ bellman_errors(theta, transitions, gamma) ** 2)


def least_squares_value_iteration(
    theta0: np.ndarray, transitions: LinearTransitions, gamma: float, n_iters: int
) -> np.ndarray:
    """
    θ_{k+1} = argmin_θ Σ_s μ(s) (θ·φ(s) - r(s) - γ θ_k·φ(s'))² (thesis Eq. A.3).

    :return: θ_0, ..., θ_n, shape (n_iters + 1, d)
    """
    phi, r, phi_next, mu = transitions
    gram = phi.T @ (mu[:, None] * phi)
    thetas = [np.array(theta0, dtype=float)]
    for _ in range(n_iters):
        target = r + gamma * phi_next @ thetas[-1]
        thetas.append(np.linalg.lstsq(gram, phi.T @ (mu * target), rcond=None)[0])
    return np.stack(thetas)


def semi_gradient_td(theta0: np.ndarray, transitions: LinearTransitions, gamma: float, lr: float, n_iters: int) -> np.ndarray:
    """
    θ ← θ - lr Σ_s μ(s) δ(s) φ(s): the gradient of ½ MSBE with the target γ θ·φ(s') held constant.

    :return: θ_0, ..., θ_n, shape (n_iters + 1, d)
    """
    thetas = [np.array(theta0, dtype=float)]
    for _ in range(n_iters):
        delta = bellman_errors(thetas[-1], transitions, gamma)
        thetas.append(thetas[-1] - lr * transitions.features.T @ (transitions.weights * delta))
    return np.stack(thetas)


def residual_gradient(theta0: np.ndarray, transitions: LinearTransitions, gamma: float, lr: float, n_iters: int) -> np.ndarray:
    """
    θ ← θ - lr Σ_s μ(s) δ(s) (φ(s) - γ φ(s')): gradient descent on ½ MSBE, the gradient also through the target.

    :return: θ_0, ..., θ_n, shape (n_iters + 1, d)
    """
    grad_delta = transitions.features - gamma * transitions.next_features
    thetas = [np.array(theta0, dtype=float)]
    for _ in range(n_iters):
        delta = bellman_errors(thetas[-1], transitions, gamma)
        thetas.append(thetas[-1] - lr * grad_delta.T @ (transitions.weights * delta))
    return np.stack(thetas)


class TwoStateCounterexampleEnv(gym.Env[np.ndarray, np.int64]):
    """
    The two-state example of Tsitsiklis and Van Roy (1996) (thesis Example A.1, Fig. A.3).

    States 1 and 2, both moving to state 2; one action; zero reward; so V = 0. Linear values
    v_θ(s) = θ φ(s) with the single feature φ(1) = 1, φ(2) = 2, which is the observation: a linear
    network without bias is exactly this function class, and θ = 0 realizes V.

    Why γ > 5/6 diverges: with both states weighted equally, least-squares value iteration solves
    min_θ (θ - 2γθ_k)² + (2θ - 2γθ_k)², whose stationarity condition (θ - 2γθ_k) + 2(2θ - 2γθ_k) = 0
    gives θ_{k+1} = (6γ/5) θ_k: a growing geometric sequence exactly when γ > 5/6. The expected
    semi-gradient TD step is θ ← θ + (lr/2) [(2γ - 1) + 2(2γ - 2)] θ = (1 + (lr/2)(6γ - 5)) θ,
    which also grows for every lr > 0 exactly when γ > 5/6. The residual gradient multiplies θ by
    1 - (lr/2) [(1 - 2γ)² + 4(1 - γ)²], which lies in (-1, 1) for small enough lr: it converges
    to θ = 0 for every γ.

    Each episode is a single transition from a uniformly drawn state (registered with
    ``max_episode_steps=1``; the episode is truncated, not terminated), so sampled data follow the
    equal weighting the threshold assumes. :func:`two_state_transitions` gives the expected data.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Box(1.0, 2.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Discrete(1)
        self.state = 1

    def _obs(self) -> np.ndarray:
        return np.array([float(self.state)], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = int(self.np_random.integers(1, 3))
        return self._obs(), {"state": self.state}

    def step(self, action: int | np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.state = 2
        return self._obs(), 0.0, False, False, {"state": self.state}


def two_state_transitions() -> LinearTransitions:
    """The expected data of :class:`TwoStateCounterexampleEnv`: φ = (1, 2), φ' = (2, 2), zero reward, μ uniform."""
    return LinearTransitions(np.array([[1.0], [2.0]]), np.zeros(2), np.array([[2.0], [2.0]]), np.full(2, 0.5))


# Baird's star (Sutton and Barto, 2nd edition, Example 11.1)
DASHED, SOLID = 0, 1
BAIRD_GAMMA = 0.99
BEHAVIOUR_POLICY = np.array([6 / 7, 1 / 7])  # b(dashed), b(solid)
TARGET_POLICY = np.array([0.0, 1.0])  # π always takes solid
BAIRD_INITIAL_WEIGHTS = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0])


def baird_features() -> np.ndarray:
    """x(s) of the seven states, shape (7, 8): upper state i has 2 in component i and 1 in component 8, the lower 1 and 2."""
    features = np.zeros((7, 8))
    features[np.arange(6), np.arange(6)] = 2.0
    features[:6, 7] = 1.0
    features[6, 6], features[6, 7] = 1.0, 2.0
    return features


class BairdStarEnv(gym.Env[np.ndarray, np.int64]):
    """
    Baird's star counterexample (Sutton and Barto, 2nd edition, Example 11.1 and Fig. 11.2).

    Seven states: six upper states (indices 0..5) and a lower one (index 6). The dashed action
    (``DASHED = 0``) moves to one of the six upper states uniformly at random (drawn from the
    env's ``np_random``), the solid action (``SOLID = 1``) to the lower state; rewards are 0, so
    v_π = 0 for every policy. The observation is the feature vector x(s) of :func:`baird_features`,
    so a linear network without bias is the book's linear value function. Episodes start in a
    uniformly drawn state, the stationary distribution of the behaviour policy
    (dashed 6/7, solid 1/7); the task is continuing and registered with ``max_episode_steps=1000``,
    and restarting from the stationary distribution leaves the data's state distribution unchanged.

    Evaluating the target policy π (always solid) from the behaviour policy's data with γ = 0.99,
    semi-gradient off-policy TD diverges from w = (1, 1, 1, 1, 1, 1, 10, 1), while the residual
    gradient (DBRM's update) drives the mean squared Bellman error to 0. Transitions under π are
    deterministic, so the residual gradient needs no double sampling.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.features = baird_features().astype(np.float32)
        self.observation_space = spaces.Box(0.0, 2.0, shape=(8,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.state = 6

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = int(self.np_random.integers(7))
        return self.features[self.state].copy(), {"state": self.state}

    def step(self, action: int | np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.state = int(self.np_random.integers(6)) if action == DASHED else 6
        return self.features[self.state].copy(), 0.0, False, False, {"state": self.state}


def baird_transitions() -> LinearTransitions:
    """The expected data for evaluating π = solid: every state moves to the lower one, μ uniform over the seven states."""
    features = baird_features()
    return LinearTransitions(features, np.zeros(7), np.tile(features[6], (7, 1)), np.full(7, 1 / 7))
