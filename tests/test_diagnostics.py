"""Value diagnostics (action gap, Q against Monte-Carlo returns) and the termination counter, on known cases."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_dbrm import DBRM
from sb3_dbrm.callbacks import TerminationCounter
from sb3_dbrm.common.diagnostics import action_gap, q_values, replay_action_gap, value_calibration


def _constant_q(model: DBRM, values: list[float]) -> None:
    # the last layer outputs `values` whatever the state; with the default dueling head, A's last layer outputs
    # `values` and V's their mean, so that Q = V + A - mean A = `values`
    q_net = model.q_net
    layers = (
        [(q_net.action_scores[-1], values), (q_net.state_value[-1], [sum(values) / len(values)])]
        if getattr(q_net, "dueling", False)
        else [(q_net.q_net[-1], values)]
    )
    with th.no_grad():
        for last, bias in layers:
            last.weight.zero_()
            last.bias.copy_(th.tensor(bias))


def test_action_gap_is_the_top_two_difference():
    model = DBRM("MlpPolicy", "MountainCar-v0", seed=0)
    _constant_q(model, [-3.0, 1.5, -1.0])
    observations = np.random.default_rng(0).uniform(-1, 1, size=(20, 2)).astype(np.float32)
    assert q_values(model, observations).shape == (20, 3)
    assert action_gap(model, observations) == pytest.approx(2.5)
    # against a direct computation on a trained-from-scratch network
    fresh = DBRM("MlpPolicy", "MountainCar-v0", seed=1)
    q = q_values(fresh, observations)
    top = np.sort(q, axis=1)
    assert action_gap(fresh, observations) == pytest.approx(float(np.mean(top[:, -1] - top[:, -2])), rel=1e-6)


def test_flat_q_on_mountaincar_is_exposed_by_the_calibration():
    # Q = -100 everywhere: the flat solution. A policy that never reaches the goal in 200 steps collects
    # sum_{t<200} -γ^t exactly; Q(s0) stays -100 whatever the return.
    model = DBRM("MlpPolicy", "MountainCar-v0", seed=0)
    _constant_q(model, [-100.0, -100.0, -100.0])
    calibration = value_calibration(model, gym.make("MountainCar-v0"), n_episodes=3, epsilon=0.5, seed=0)
    assert calibration.q0 == pytest.approx(-100.0)
    assert calibration.undiscounted == -200.0
    assert calibration.mc0 == pytest.approx(-(1 - 0.99**200) / (1 - 0.99))


def test_termination_counter_counts_terminations_not_time_limits():
    # MountainCar with random actions never reaches the goal: every episode is truncated
    model = DBRM("MlpPolicy", gym.make("MountainCar-v0", max_episode_steps=50), learning_starts=10_000, seed=0)
    counter = TerminationCounter()
    model.learn(400, callback=counter)
    assert counter.terminations == 0 and model._episode_num == 8
    # CartPole episodes of a random policy end by termination: one per episode
    model = DBRM("MlpPolicy", "CartPole-v1", learning_starts=10_000, exploration_initial_eps=1.0, seed=0)
    counter = TerminationCounter()
    model.learn(400, callback=counter)
    assert counter.terminations == model._episode_num > 5
    assert counter.steps == sorted(counter.steps) and counter.steps[-1] <= 400
    assert replay_action_gap(model) >= 0
