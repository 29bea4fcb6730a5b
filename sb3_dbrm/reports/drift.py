"""The four residuals of thesis Appendix B.2 (Fig. B.2) along trajectories of trained agents."""

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3 import DQN

KINDS = ("a", "b", "c", "d")


def _q(model: DQN, obs: np.ndarray) -> np.ndarray:
    with th.no_grad():
        return model.q_net(model.policy.obs_to_tensor(obs)[0]).cpu().numpy()[0]


def _rollout(model: DQN, env: gym.Env, seed: int, horizon: int) -> list[tuple[np.ndarray, int, float, np.ndarray, bool]]:
    """Greedy transitions (s, a, r, s', terminated) of ``model`` for at most ``horizon`` steps."""
    obs, _ = env.reset(seed=seed)
    transitions = []
    for _ in range(horizon):
        action = int(np.argmax(_q(model, obs)))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        transitions.append((obs, action, float(reward), next_obs, terminated))
        if terminated or truncated:
            break
        obs = next_obs
    return transitions


def residual_drift(
    q_on: DQN, q_off: DQN, env_id: str, n_restarts: int = 20, horizon: int = 200, seed: int = 0
) -> pd.DataFrame:
    """
    δ_(a)–δ_(d) of thesis Eq. B.1–B.4 at each step of greedy trajectories.

    (a) Q_off(s, π_on(s)) - R - γ max_a Q_off(s', a), (b) the same with Q_on throughout,
    (c) Q_off(s, π_on(s)) - R - γ Q_off(s', π_on(s')), along trajectories of π_on;
    (d) Q_off(s, π_off(s)) - R - γ max_a Q_off(s', a), along trajectories of π_off.
    A small (a) with a large (c) means Q_off fits the residual through actions π_on never takes:
    the residual drift. Terminal transitions have no next-state term.

    :param q_on: the agent trained on-policy (its greedy policy is π_on)
    :param q_off: the agent trained off-policy (π_off)
    :param env_id: the environment both were trained on
    :param n_restarts: trajectories per policy, each from a seeded initial state
    :param horizon: steps per trajectory (the thesis cut them at 200)
    :param seed: seed of the first initial state
    :return: one row per (restart, t, kind) with the residual ``delta``
    """
    gamma = q_off.gamma
    env = gym.make(env_id)
    rows = []
    for restart in range(n_restarts):
        for t, (obs, action, reward, next_obs, terminated) in enumerate(_rollout(q_on, env, seed + restart, horizon)):
            continuation = 0.0 if terminated else gamma
            q_off_s, q_off_next = _q(q_off, obs), _q(q_off, next_obs)
            q_on_s, q_on_next = _q(q_on, obs), _q(q_on, next_obs)
            pi_on_next = int(np.argmax(q_on_next))
            rows.append((restart, t, "a", q_off_s[action] - reward - continuation * q_off_next.max()))
            rows.append((restart, t, "b", q_on_s[action] - reward - continuation * q_on_next.max()))
            rows.append((restart, t, "c", q_off_s[action] - reward - continuation * q_off_next[pi_on_next]))
        for t, (obs, action, reward, next_obs, terminated) in enumerate(_rollout(q_off, env, seed + restart, horizon)):
            continuation = 0.0 if terminated else gamma
            rows.append((restart, t, "d", _q(q_off, obs)[action] - reward - continuation * _q(q_off, next_obs).max()))
    return pd.DataFrame(rows, columns=["restart", "t", "kind", "delta"])
