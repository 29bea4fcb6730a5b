import copy
import threading
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN

from sb3_dbrm import __main__ as cli
from sb3_dbrm.determinism import check, clone_env, expected_fraction_stochastic, main, make_env, parse_env_kwargs
from sb3_dbrm.wrappers import RandomActionWrapper

N_REPEATS = 10


class CoinEnv(gym.Env):
    """Every step lands on observation 0 or 1 by a fair coin of the env's np_random."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.lock = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.array([self.np_random.integers(2)], dtype=np.float32), 0.0, False, False, {}


def linear_dqn(env: gym.Env, scale: float) -> DQN:
    """A DQN whose q_net is Q(s, a) = scale * s[0] for both actions."""
    model = DQN("MlpPolicy", env, buffer_size=1, policy_kwargs={"net_arch": []}, device="cpu")
    with th.no_grad():
        layer = model.q_net.q_net[0]
        layer.weight.zero_()
        layer.weight[:, 0] = scale
        layer.bias.zero_()
    return model


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0", "Acrobot-v1", "Pendulum-v1"])
def test_deterministic_classic_control_reports_zero(env_id):
    report = check(gym.make(env_id), n_states=30, n_repeats=5)
    assert report.fraction_stochastic == 0.0
    assert report.mean_next_state_variance == 0.0
    assert report.epsilon_dtmn is None and report.expected_fraction_stochastic is None
    # every action of a discrete space is tried at every state, the policy's only otherwise
    assert report.n_pairs == 30 * (gym.make(env_id).action_space.n if env_id != "Pendulum-v1" else 1)


@pytest.mark.parametrize(
    ("env_id", "n_states", "n_repeats", "expected"),
    [
        # 1 - (1 - p + p/n)^R - (n - 1)(p/n)^R at p = 0.2: two actions, ten clones
        ("sb3_dbrm/NoisyCartPole-v1", 150, 10, 0.6513),
        # three actions, three clones (fewer clones per pair buy more pairs for the same time)
        ("sb3_dbrm/NoisyMountainCar-v0", 200, 3, 0.3484),
        ("sb3_dbrm/NoisyAcrobot-v1", 100, 3, 0.3484),
    ],
)
def test_noisy_ids_report_the_expected_fraction(env_id, n_states, n_repeats, expected):
    env = gym.make(env_id, noise_level=0.2)
    n_actions = int(env.action_space.n)
    assert expected_fraction_stochastic(0.2, n_actions, n_repeats) == pytest.approx(expected, abs=1e-4)
    report = check(env, n_states=n_states, n_repeats=n_repeats)
    assert report.expected_fraction_stochastic == pytest.approx(expected, abs=1e-4)
    # the pairs are independent Bernoulli(expected) draws: four standard errors (0.11 for CartPole, 0.08, 0.11)
    n_pairs = n_states * n_actions
    assert report.n_pairs == n_pairs
    assert abs(report.fraction_stochastic - expected) < 4 * np.sqrt(expected * (1 - expected) / n_pairs)
    assert report.mean_next_state_variance > 0


def test_two_repeats_match_the_formula_too():
    report = check(make_env("CartPole-v1", {"noise_level": 0.5}), n_states=200, n_repeats=2)
    # two clones agree with probability 0.75^2 + 0.25^2
    expected = 1 - 0.75**2 - 0.25**2
    assert abs(report.fraction_stochastic - expected) < 4 * np.sqrt(expected * (1 - expected) / report.n_pairs)


def test_clones_draw_independent_randomness_where_a_plain_deepcopy_replays_it():
    env = CoinEnv()
    env.reset(seed=0)
    plain = {float(copy.deepcopy(env).step(0)[0][0]) for _ in range(20)}
    assert len(plain) == 1
    rng = np.random.default_rng(0)
    reseeded = {float(clone_env(env, rng).step(0)[0][0]) for _ in range(20)}
    assert reseeded == {0.0, 1.0}
    # the wrapper's own noise generator is reseeded as well
    noisy = RandomActionWrapper(gym.make("CartPole-v1"), 0.5)
    noisy.reset(seed=0)
    executed = {int(clone_env(noisy, rng).step(0)[4]["executed_action"]) for _ in range(20)}
    assert executed == {0, 1}


def test_epsilon_dtmn_of_a_known_value_function():
    # V(s') = 3 s' with s' ~ Bernoulli(1/2): Var V(s') = 9 / 4, ε_dtmn = γ 9 / 4
    env = CoinEnv()
    model = linear_dqn(env, scale=3.0)
    report = check(env, n_states=100, n_repeats=N_REPEATS, model=model)
    assert report.gamma == model.gamma == 0.99
    assert report.epsilon_dtmn == pytest.approx(0.99 * 9 / 4, rel=0.1)
    # DBRM's bias at this f: Var(r + γ V(s')) = γ² 9 / 4 (the reward is 0), from the same clones
    assert report.bias_term == pytest.approx(0.99 * report.epsilon_dtmn, rel=1e-9)
    assert report.fraction_stochastic == pytest.approx(1 - 2 * 0.5**N_REPEATS, abs=0.01)
    assert report.mean_next_state_variance == pytest.approx(1 / 4, rel=0.1)


def test_epsilon_dtmn_is_zero_on_a_deterministic_env_and_positive_with_noise():
    model = DQN("MlpPolicy", "CartPole-v1", buffer_size=1, device="cpu")
    deterministic = check(gym.make("CartPole-v1"), n_states=20, model=model)
    assert deterministic.epsilon_dtmn == deterministic.bias_term == 0.0
    noisy = check(gym.make("sb3_dbrm/NoisyCartPole-v1", noise_level=0.2), n_states=20, model=model)
    assert noisy.epsilon_dtmn > 0 and noisy.bias_term > 0


def test_an_env_that_cannot_be_cloned_is_named():
    env = CoinEnv()
    env.lock = threading.Lock()
    with pytest.raises(TypeError, match=r"CoinEnv.*cannot be deep-copied"):
        check(env)


def test_too_few_repeats_are_rejected():
    with pytest.raises(ValueError, match=r"n_repeats.*got 1"):
        check(gym.make("CartPole-v1"), n_repeats=1)


def test_env_kwargs_follow_rl_zoo3_syntax():
    assert parse_env_kwargs(["noise_level:0.2", 'render_mode:"rgb_array"', "mode:human", "goal:(1, 2)"]) == {
        "noise_level": 0.2,
        "render_mode": "rgb_array",
        "mode": "human",
        "goal": (1, 2),
    }
    with pytest.raises(ValueError, match="key:value"):
        parse_env_kwargs(["noise_level"])


def test_noise_level_wraps_plain_ids_and_configures_noisy_ids():
    plain = make_env("MountainCar-v0", {"noise_level": 0.2})
    noisy = make_env("sb3_dbrm/NoisyMountainCar-v0", {"noise_level": 0.2})
    for env in (plain, noisy):
        assert str(env).count("RandomActionWrapper") == 1
        assert env.get_wrapper_attr("noise_level") == 0.2
    assert not isinstance(make_env("MountainCar-v0"), RandomActionWrapper)
    assert make_env("sb3_dbrm:sb3_dbrm/NoisyCartPole-v1").get_wrapper_attr("noise_level") == 0.1


def test_cli_prints_the_report(capsys):
    assert cli.main(["check-determinism", "MountainCar-v0", "--env-kwargs", "noise_level:0.2", "--n-states", "40"]) == 0
    out = capsys.readouterr().out
    assert "MountainCar-v0 (noise_level=0.2)" in out
    assert "fraction_stochastic" in out and "expected from the noise 0.7609" in out
    assert "epsilon_dtmn              n/a" in out


def test_cli_with_a_saved_model(tmp_path, capsys):
    DQN("MlpPolicy", "CartPole-v1", buffer_size=1, device="cpu").save(tmp_path / "dqn")
    args = ["CartPole-v1", "--n-states", "10", "--model", str(tmp_path / "dqn.zip"), "--algo", "dqn"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "epsilon_dtmn              0 (gamma = 0.99)" in out and "bias_term                 0 (" in out


def test_cli_rejects_unknown_envs(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["NoSuchEnv-v0"])
    assert exit_info.value.code == 2
    assert "NoSuchEnv" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n-states", "-5"], "argument --n-states: expected an integer >= 1, got -5"),
        (["--n-states", "ten"], "argument --n-states: expected an integer >= 1, got 'ten'"),
        (["--n-repeats", "1"], "argument --n-repeats: expected an integer >= 2, got 1"),
        (["--seed", "-1"], "argument --seed: expected an integer >= 0, got -1"),
        (["--model", "none.zip"], "--model none.zip: no such file"),
        (["--env-kwargs", "bogus:1"], "got an unexpected keyword argument 'bogus'"),
        (["--env-kwargs", "noise_level:True"], "`noise_level` must be a number in [0, 1] (got True, a bool)"),
        (["--model", "garbage.zip"], "--model garbage.zip: not a saved dbrm model"),
        (["--model", "acrobot.zip", "--algo", "dqn"], "--model acrobot.zip: its observation space Box("),
    ],
)
def test_cli_usage_errors_name_the_flag(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "garbage.zip").write_bytes(b"not a model")
    DQN("MlpPolicy", "Acrobot-v1", buffer_size=1, device="cpu").save(tmp_path / "acrobot")
    with pytest.raises(SystemExit) as exit_info:
        main(["CartPole-v1", *args])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert message in error and "Traceback" not in error
