"""SB3's own test cases with DBRM in DQN's place (the differences are listed on the DBRM page of the docs)."""

import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.offline import collect_dataset, train_offline


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_offpolicy_multi_env(model_class):
    # SB3's tests/test_run.py::test_offpolicy_multi_env, DQN's branch
    def make_env():
        # to check that the code handling timeouts runs
        return gym.wrappers.TimeLimit(gym.make("CartPole-v1"), 50)

    env = make_vec_env(make_env, n_envs=2)
    policy_kwargs = dict(net_arch=[64])
    model = model_class("MlpPolicy", env, policy_kwargs=policy_kwargs, learning_starts=100, buffer_size=10000, train_freq=5)
    model.learn(total_timesteps=150)

    # gradient_steps=-1: as many gradient steps as transitions collected
    train_freq = 3
    model = model_class(
        "MlpPolicy",
        env,
        policy_kwargs=policy_kwargs,
        learning_starts=0,
        buffer_size=10000,
        train_freq=train_freq,
        gradient_steps=-1,
    )
    model.learn(total_timesteps=train_freq)
    assert model.logger.name_to_value["train/n_updates"] == train_freq * env.num_envs


class NaNRewardAfter(gym.RewardWrapper):
    """Rewards turn NaN after ``n`` steps."""

    def __init__(self, env: gym.Env, n: int) -> None:
        super().__init__(env)
        self.n = n

    def reward(self, reward: float) -> float:
        self.n -= 1
        return float("nan") if self.n < 0 else reward


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_a_non_finite_loss_stops_the_training_at_the_next_log_dump_naming_the_update(model_class):
    model = model_class("MlpPolicy", NaNRewardAfter(gym.make("CartPole-v1"), 300), learning_starts=100, seed=0)
    with pytest.raises(FloatingPointError, match=r"stopped: the loss is not finite at update (\d+) \(of (\d+),") as error:
        model.learn(2_000, log_interval=1)
    # the first NaN reward enters the buffer at step 301, the first update at step 101: update 201 at the earliest
    first, last = map(int, re.search(r"update (\d+) \(of (\d+)", str(error.value)).groups())
    assert 201 <= first <= last < 2_000 - 100
    assert not all(th.isfinite(param).all() for param in model.policy.q_net.parameters())


def test_non_finite_parameters_stop_the_training_too():
    model = DBRM("MlpPolicy", "CartPole-v1", learning_starts=0, seed=0)
    model.learn(10)
    with np.errstate(all="ignore"):
        next(model.policy.parameters()).data.fill_(float("inf"))
    model._train_stats_count = 1  # an update since the last dump, whose loss stayed finite
    with pytest.raises(FloatingPointError, match=r"the parameters are not finite after update 10 "):
        model.check_finite()


def test_offline_training_stops_on_a_non_finite_loss():
    collector = DBRM("MlpPolicy", "CartPole-v1", seed=0, learning_starts=50)
    dataset = collect_dataset(collector, 200, learn=True, seed=0)
    # a huge learning rate without clipping sends the parameters to infinity
    model = DBRM("MlpPolicy", "CartPole-v1", learning_rate=1e30, max_grad_norm=float("inf"), seed=0)
    with pytest.raises(FloatingPointError, match=r"DBRM stopped: the (loss|parameters) (is|are) not finite"):
        train_offline(model, dataset, 200, log_interval=50)
