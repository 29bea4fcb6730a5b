import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_dbrm.envs import register_envs
from sb3_dbrm.envs.noisy import DEFAULT_NOISE_LEVEL, NOISY_ENVS
from sb3_dbrm.wrappers import RandomActionWrapper

N_STEPS = 20_000


class ActionEchoEnv(gym.Env):
    """Observes nothing, never ends: a cheap host for counting executed actions."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, action_space: spaces.Space) -> None:
        self.action_space = action_space
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert self.action_space.contains(action)
        return np.zeros(1, dtype=np.float32), 0.0, False, False, {}


def executed_actions(env: gym.Env, action: Any, n_steps: int = N_STEPS, seed: int = 0) -> list[Any]:
    env.reset(seed=seed)
    return [env.step(action)[4]["executed_action"] for _ in range(n_steps)]


def tolerance(p: float, n: int) -> float:
    """Four standard errors of a frequency estimated from n Bernoulli(p) draws."""
    return 4 * np.sqrt(p * (1 - p) / n)


def test_noise_04_executes_the_commanded_action_60_percent_plus_its_share_of_the_uniform_40():
    n_actions, p = 3, 0.4
    executed = np.array(executed_actions(RandomActionWrapper(ActionEchoEnv(spaces.Discrete(n_actions)), p), 0))
    frequencies = np.bincount(executed, minlength=n_actions) / N_STEPS
    # 60% commanded, 40% uniform over {0, 1, 2}: P(0) = 0.6 + 0.4 / 3, P(1) = P(2) = 0.4 / 3
    expected = np.array([1 - p + p / n_actions, p / n_actions, p / n_actions])
    for frequency, probability in zip(frequencies, expected, strict=True):
        assert abs(frequency - probability) < tolerance(probability, N_STEPS)


def test_noise_04_on_a_box_executes_the_commanded_action_exactly_60_percent():
    # a uniform draw from a continuous box never coincides with the commanded action
    space = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
    commanded = np.array([0.5, -0.5], dtype=np.float32)
    executed = executed_actions(RandomActionWrapper(ActionEchoEnv(space), 0.4), commanded)
    same = np.mean([np.array_equal(action, commanded) for action in executed])
    assert abs(same - 0.6) < tolerance(0.6, N_STEPS)
    assert all(space.contains(action) for action in executed)


def test_multidiscrete_noise_draws_every_component_uniformly():
    space = spaces.MultiDiscrete([2, 3], start=[1, -1])
    commanded = np.array([1, -1])
    executed = np.array(executed_actions(RandomActionWrapper(ActionEchoEnv(space), 0.5), commanded))
    same = np.mean((executed == commanded).all(axis=1))
    assert abs(same - (0.5 + 0.5 / 6)) < tolerance(0.5 + 0.5 / 6, N_STEPS)
    assert all(space.contains(action) for action in executed)


def test_integer_box_noise_stays_in_bounds():
    space = spaces.Box(0, 3, shape=(2,), dtype=np.int64)
    executed = executed_actions(RandomActionWrapper(ActionEchoEnv(space), 1.0), np.zeros(2, dtype=np.int64), 2000)
    assert all(space.contains(action) for action in executed)
    assert set(np.concatenate(executed)) == {0, 1, 2, 3}


def test_seeded_reset_makes_the_noise_reproducible_and_seeds_differ():
    env = RandomActionWrapper(ActionEchoEnv(spaces.Discrete(2)), 0.5)
    first = executed_actions(env, 0, 200, seed=1)
    again = executed_actions(env, 0, 200, seed=1)
    other = executed_actions(env, 0, 200, seed=2)
    assert first == again
    assert first != other


def rollout(env: gym.Env, actions: list[int], seed: int) -> tuple[list[np.ndarray], list[Any]]:
    """Observations and executed actions of ``actions``, resetting unseeded after the first episode."""
    observations, executed = [env.reset(seed=seed)[0]], []
    for action in actions:
        obs, _, terminated, truncated, info = env.step(action)
        executed.append(info.get("executed_action", action))
        observations.append(obs)
        if terminated or truncated:
            observations.append(env.reset()[0])
    return observations, executed


def test_noise_leaves_the_env_random_stream_alone():
    actions = list(np.random.default_rng(0).integers(2, size=300))
    noisy_obs, executed = rollout(RandomActionWrapper(gym.make("CartPole-v1"), 0.3), actions, seed=5)
    assert executed != actions
    # replaying the executed actions on the bare env, with its resets drawing the same initial states,
    # reproduces the noisy trajectory: the noise drew nothing from the env's np_random
    plain_obs, _ = rollout(gym.make("CartPole-v1"), executed, seed=5)
    assert len(noisy_obs) == len(plain_obs) > len(actions) + 1
    for noisy, plain in zip(noisy_obs, plain_obs, strict=True):
        np.testing.assert_array_equal(noisy, plain)


def test_zero_noise_is_transparent():
    actions = list(np.random.default_rng(1).integers(2, size=100))
    noisy_obs, executed = rollout(RandomActionWrapper(gym.make("CartPole-v1"), 0.0), actions, seed=3)
    plain_obs, _ = rollout(gym.make("CartPole-v1"), actions, seed=3)
    assert executed == actions
    np.testing.assert_array_equal(np.array(noisy_obs), np.array(plain_obs))


@pytest.mark.parametrize("noise_level", [-0.1, 1.5, float("nan"), "high"])
def test_noise_level_outside_0_1_is_rejected_by_value(noise_level):
    with pytest.raises(ValueError, match=f"noise_level.*{noise_level}"):
        RandomActionWrapper(gym.make("CartPole-v1"), noise_level)


def test_unbounded_box_is_rejected():
    env = ActionEchoEnv(spaces.Box(-np.inf, 1.0, shape=(2,), dtype=np.float32))
    with pytest.raises(ValueError, match=r"bounded Box.*low=\[-inf -inf\]"):
        RandomActionWrapper(env, 0.1)


def test_unsupported_space_is_rejected():
    with pytest.raises(TypeError, match="MultiBinary"):
        RandomActionWrapper(ActionEchoEnv(spaces.MultiBinary(3)), 0.1)


@pytest.mark.parametrize(
    "space",
    [spaces.Discrete(3), spaces.MultiDiscrete([2, 3]), spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)],
    ids=["discrete", "multidiscrete", "box"],
)
def test_env_checkers_pass(space):
    with warnings.catch_warnings():
        # gymnasium warns that the checked env is a wrapper: that is the point here
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        gym_check_env(RandomActionWrapper(ActionEchoEnv(space), 0.3), skip_render_check=True)
        sb3_check_env(RandomActionWrapper(ActionEchoEnv(space), 0.3))


@pytest.mark.parametrize("env_id", sorted(NOISY_ENVS))
def test_noisy_ids_pass_the_checkers_and_keep_the_classic_time_limits(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(different from the unwrapped version|infinity|precision)")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env)
    assert env.spec.max_episode_steps == {"CartPole-v1": 500, "Acrobot-v1": 500, "MountainCar-v0": 200}[NOISY_ENVS[env_id]]
    assert env.get_wrapper_attr("noise_level") == DEFAULT_NOISE_LEVEL == 0.1
    assert gym.make(env_id, noise_level=0.3).get_wrapper_attr("noise_level") == 0.3
    # the spec recreates the env with its noise once, not twice
    remade = gym.make(gym.make(env_id, noise_level=0.3).spec)
    assert str(remade).count("RandomActionWrapper") == 1
    assert remade.get_wrapper_attr("noise_level") == 0.3


def test_registration_is_idempotent():
    ours = {env_id: spec for env_id, spec in gym.registry.items() if env_id.startswith("sb3_dbrm/")}
    assert set(NOISY_ENVS) <= set(ours)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered again
        register_envs()
        register_envs()
    # the same specs, none added nor replaced
    assert {env_id: spec for env_id, spec in gym.registry.items() if env_id.startswith("sb3_dbrm/")} == ours


def test_make_vec_env_with_wrapper_class_and_with_noisy_id():
    vec_env = make_vec_env(
        "CartPole-v1", n_envs=2, seed=0, wrapper_class=RandomActionWrapper, wrapper_kwargs={"noise_level": 0.2}
    )
    assert vec_env.get_attr("noise_level") == [0.2, 0.2]
    vec_env.reset()
    _, _, _, infos = vec_env.step(np.array([0, 1]))
    assert all("executed_action" in info for info in infos)
    vec_env = make_vec_env("sb3_dbrm/NoisyAcrobot-v1", n_envs=2, seed=0, env_kwargs={"noise_level": 0.3})
    assert vec_env.get_attr("noise_level") == [0.3, 0.3]


def test_subproc_vec_env_reproduces_the_noise_of_a_seed():
    # SubprocVecEnv's default start method, forkserver, does not import sb3_dbrm in the workers
    # (a plain "sb3_dbrm/..." id crashes them under pytest): the "module:id" form makes them import it
    vec_env = make_vec_env(
        "sb3_dbrm:sb3_dbrm/NoisyCartPole-v1", n_envs=2, env_kwargs={"noise_level": 0.5}, vec_env_cls=SubprocVecEnv
    )
    runs = []
    for _ in range(2):
        vec_env.seed(0)
        vec_env.reset()
        runs.append([[info["executed_action"] for info in vec_env.step(np.zeros(2, dtype=np.int64))[3]] for _ in range(30)])
    vec_env.close()
    assert runs[0] == runs[1]
    # the two workers got seeds 0 and 1, hence different noise
    assert [step[0] for step in runs[0]] != [step[1] for step in runs[0]]


def test_rl_zoo3_env_wrapper_with_keyword_arguments():
    utils = pytest.importorskip("rl_zoo3.utils")
    wrap = utils.get_wrapper_class({"env_wrapper": [{"sb3_dbrm.wrappers.RandomActionWrapper": {"noise_level": 0.2}}]})
    env = wrap(gym.make("MountainCar-v0"))
    assert isinstance(env, RandomActionWrapper)
    assert env.noise_level == 0.2
    vec_env = make_vec_env("MountainCar-v0", n_envs=1, wrapper_class=wrap)
    assert vec_env.get_attr("noise_level") == [0.2]
