import math

import gymnasium as gym
import numpy as np
import pytest

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.wrappers import RandomActionWrapper


@pytest.mark.parametrize("p", [0.5, 0, -2, math.nan, math.inf, "10", True, None])
def test_bad_p(p):
    with pytest.raises(ValueError, match=r"`p` must be a finite number >= 1"):
        PNormDBRM("MlpPolicy", "CartPole-v1", p=p)


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
@pytest.mark.parametrize("weight", [-0.1, 1.5, math.nan, "0.5", True])
def test_bad_residual_weight(model_class, weight):
    with pytest.raises(ValueError, match=r"`residual_weight` must be a number in \[0, 1\] \(got "):
        model_class("MlpPolicy", "CartPole-v1", residual_weight=weight)


def test_bad_loss():
    with pytest.raises(ValueError, match=r"`loss` must be one of 'squared', 'huber' \(got 'l1', a str\)"):
        DBRM("MlpPolicy", "CartPole-v1", loss="l1")


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
@pytest.mark.parametrize("name,value", [("tau", 1.0), ("target_update_interval", 500)])
def test_target_network_parameters_are_rejected(model_class, name, value):
    with pytest.raises(ValueError, match=f"no target network: `{name}` must be None"):
        model_class("MlpPolicy", "CartPole-v1", **{name: value})


@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_continuous_actions_are_rejected(model_class):
    with pytest.raises(AssertionError, match=r"only supports .*Discrete"):
        model_class("MlpPolicy", "Pendulum-v1")


@pytest.mark.parametrize(
    "name,value,message",
    [
        ("batch_size", 0, "`batch_size` must be an integer >= 1 (got 0)"),
        ("gamma", 2, "`gamma` must be a number in [0, 1] (got 2)"),
        ("buffer_size", -5, "`buffer_size` must be an integer >= 1 (got -5)"),
        ("max_grad_norm", -1, "`max_grad_norm` must be a number > 0 (got -1)"),
        ("max_grad_norm", math.nan, "`max_grad_norm` must be a number > 0 (got nan)"),
        ("n_steps", 10.5, "`n_steps` must be an integer >= 1 (got 10.5)"),
        ("gradient_steps", 2.5, "`gradient_steps` must be an integer >= 0 or -1 (got 2.5)"),
        ("gradient_steps", -2, "`gradient_steps` must be an integer >= 0 or -1 (got -2)"),
        ("learning_starts", True, "`learning_starts` must be an integer >= 0 (got True, a bool)"),
        ("learning_rate", "1e-3", "`learning_rate` must be a finite number > 0 or a schedule"),
        ("learning_rate", 0.0, "`learning_rate` must be a finite number > 0 or a schedule"),
        ("exploration_final_eps", 1.5, "`exploration_final_eps` must be a number in [0, 1] (got 1.5)"),
        ("train_freq", (4, "epoch"), "`train_freq` must be an integer >= 1 or a pair (integer >= 1, 'step' or 'episode')"),
        ("train_freq", 0, "`train_freq` must be an integer >= 1 or a pair"),
        ("stats_window_size", 0, "`stats_window_size` must be an integer >= 1 (got 0)"),
        ("seed", -1, "`seed` must be None or an integer in [0, 2**32 - 1] (got -1)"),
        ("optimize_memory_usage", "yes", "`optimize_memory_usage` must be True or False (got 'yes', a str)"),
        ("policy_kwargs", [64, 64], "`policy_kwargs` must be None or a dict of keyword arguments"),
        ("optimize_memory_usage", True, "`optimize_memory_usage=True` needs replay_buffer_kwargs=dict(handle_timeout_"),
    ],
)
@pytest.mark.parametrize("model_class", [DBRM, PNormDBRM])
def test_bad_dqn_parameters_are_refused_before_sb3_sees_them(model_class, name, value, message, tmp_path):
    with pytest.raises(ValueError) as error:
        model_class("MlpPolicy", "CartPole-v1", tensorboard_log=str(tmp_path / "tb"), **{name: value})
    assert str(error.value).startswith(message)
    assert not (tmp_path / "tb").exists()


def test_numpy_numbers_are_what_they_say():
    model = PNormDBRM(
        "MlpPolicy",
        "CartPole-v1",
        p=np.int64(6),
        batch_size=np.int64(16),
        gamma=np.float32(0.5),
        residual_weight=np.float32(0.5),
        train_freq=(np.int64(2), "step"),
        seed=np.int64(3),
    )
    assert (model.p, model.batch_size, model.gamma, model.residual_weight) == (6.0, 16, 0.5, 0.5)
    assert type(model.batch_size) is int and type(model.gamma) is float and model.train_freq.frequency == 2


@pytest.mark.parametrize(
    "args,error,message",
    [
        ((True,), ValueError, "`noise_level` must be a number in [0, 1] (got True, a bool)"),
        (("0.3",), ValueError, "`noise_level` must be a number in [0, 1] (got '0.3', a str)"),
        ((None,), ValueError, "`noise_level` must be a number in [0, 1] (got None)"),
    ],
)
def test_random_action_wrapper_refuses_ambiguous_noise_levels(args, error, message):
    with pytest.raises(error) as raised:
        RandomActionWrapper(gym.make("CartPole-v1"), *args)
    assert str(raised.value) == message


def test_random_action_wrapper_needs_an_env():
    with pytest.raises(TypeError, match=r"RandomActionWrapper wraps a gymnasium.Env, got None \(NoneType\)"):
        RandomActionWrapper(None, 0.1)
    assert RandomActionWrapper(gym.make("CartPole-v1"), np.float32(0.25)).noise_level == 0.25
