"""The classic-control envs of the thesis with the action noise of Section 4.2 built in."""

from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from sb3_dbrm.wrappers import RandomActionWrapper

DEFAULT_NOISE_LEVEL = 0.1

# registered id -> the classic env it wraps
NOISY_ENVS = {
    "sb3_dbrm/NoisyCartPole-v1": "CartPole-v1",
    "sb3_dbrm/NoisyAcrobot-v1": "Acrobot-v1",
    "sb3_dbrm/NoisyMountainCar-v0": "MountainCar-v0",
}


def make_noisy_env(base_id: str, noise_level: float = DEFAULT_NOISE_LEVEL, **kwargs: Any) -> gym.Env:
    """
    The raw env of ``base_id`` inside a :class:`~sb3_dbrm.wrappers.RandomActionWrapper`.

    The entry point of the ``sb3_dbrm/Noisy*`` ids: ``gym.make`` adds the base env's own
    ``TimeLimit`` (and checker) around the result, as it does for the classic env.

    :param base_id: id of the registered env to wrap (``CartPole-v1``, ...)
    :param noise_level: probability of executing a uniformly random action
    :param kwargs: keyword arguments of the base env (``render_mode``, ...)
    :return: the wrapped env
    """
    spec = gym.spec(base_id)
    entry_point = spec.entry_point
    assert entry_point is not None, f"{base_id} has no entry point"
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    env = creator(**{**spec.kwargs, **kwargs})
    assert isinstance(env, gym.Env), f"{base_id} makes a {type(env).__name__}, not a gymnasium.Env"
    return RandomActionWrapper(env, noise_level=noise_level)
