"""
What tells a working value function from a flat one: the action gap and Q against Monte-Carlo returns.

A Q-function that has collapsed to the flat solution of a constant-reward task (Q ≈ -1 / (1 - γ) on
Acrobot-v1 and MountainCar-v0) has a small Bellman residual but almost no action gap, and its greedy
policy is close to arbitrary.
"""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN


def q_values(model: DQN, observations: np.ndarray) -> np.ndarray:
    """
    Q(s, ·) of the model's online network for a batch of (flat) observations.

    :param model: a DQN-family model
    :param observations: shape ``(n, *observation_shape)``
    :return: shape (n, n_actions)
    """
    with th.no_grad():
        obs = th.as_tensor(np.asarray(observations, dtype=np.float32), device=model.device)
        return model.q_net(obs).cpu().numpy()


def action_gap(model: DQN, observations: np.ndarray) -> float:
    """
    Mean over the observations of max_a Q(s, a) minus the second largest Q(s, a).

    :param model: a DQN-family model
    :param observations: shape ``(n, *observation_shape)``
    :return: the mean gap
    """
    top2 = np.sort(q_values(model, observations), axis=1)[:, -2:]
    return float((top2[:, 1] - top2[:, 0]).mean())


def replay_action_gap(model: DQN) -> float:
    """:func:`action_gap` over the observations of the model's replay buffer (first env)."""
    buffer = model.replay_buffer
    assert buffer is not None, "the model has no replay buffer"
    return action_gap(model, buffer.observations[: buffer.size(), 0])


@dataclass
class ValueCalibration:
    """
    Q at the initial states against what the policy then collects.

    :param q0: mean max_a Q(s0, a) over the episodes' initial states
    :param mc0: mean discounted (γ of the model) Monte-Carlo return from those states
    :param returns: undiscounted return of each episode
    """

    q0: float
    mc0: float
    returns: np.ndarray

    @property
    def undiscounted(self) -> float:
        """Mean undiscounted return."""
        return float(self.returns.mean())


def value_calibration(
    model: DQN, env: gym.Env, n_episodes: int = 10, epsilon: float = 0.02, seed: int = 0
) -> ValueCalibration:
    """
    Play ε-greedy episodes from seeded initial states; compare Q(s0) with the discounted return.

    A calibrated Q has ``q0 ≈ mc0``; the flat solution has ``q0 ≈ -1 / (1 - γ)`` whatever ``mc0`` is.

    :param model: a DQN-family model
    :param env: the environment (with its time limit)
    :param n_episodes: episodes
    :param epsilon: random-action probability
    :param seed: seeds the initial states (``seed + episode``) and the random actions
    :return: the calibration
    """
    rng = np.random.default_rng(seed)
    q0s, discounted, undiscounted = [], [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        q0s.append(q_values(model, obs[None]).max())
        total, value, discount, done = 0.0, 0.0, 1.0, False
        while not done:
            if rng.random() < epsilon:
                action = int(rng.integers(env.action_space.n))  # type: ignore[attr-defined]
            else:
                action = int(q_values(model, obs[None]).argmax())
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            value += discount * float(reward)
            discount *= model.gamma
            done = terminated or truncated
        discounted.append(value)
        undiscounted.append(total)
    return ValueCalibration(float(np.mean(q0s)), float(np.mean(discounted)), np.array(undiscounted))
