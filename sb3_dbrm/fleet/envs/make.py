"""The fleet env of an env id (:func:`make_fleet_env`): batched where there is a numpy implementation."""

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_dbrm.envs.noisy import DEFAULT_NOISE_LEVEL, NOISY_ENVS
from sb3_dbrm.fleet.envs.acrobot import AcrobotFleetEnv
from sb3_dbrm.fleet.envs.base import FleetEnv, _check_level, _check_max_episode_steps, _check_noise_levels, _check_seeds
from sb3_dbrm.fleet.envs.batched import BatchedFleetEnv
from sb3_dbrm.fleet.envs.cartpole import CartPoleFleetEnv
from sb3_dbrm.fleet.envs.mountain_car import MountainCarFleetEnv
from sb3_dbrm.fleet.envs.sync import SyncFleetEnv

_BATCHED: dict[str, type[BatchedFleetEnv]] = {
    cls.base_id: cls for cls in (CartPoleFleetEnv, AcrobotFleetEnv, MountainCarFleetEnv)
}
BATCHED_ENV_IDS: tuple[str, ...] = (*_BATCHED, *(noisy for noisy, base in NOISY_ENVS.items() if base in _BATCHED))


def _noisy_id_levels(levels: np.ndarray, kwarg_level: Any) -> np.ndarray:
    """The noise of a ``sb3_dbrm/Noisy*`` id: ``env_kwargs["noise_level"]``, else ``noise_levels``, else the default."""
    if kwarg_level is not None:
        level = _check_level(kwarg_level, 'env_kwargs["noise_level"]')
        if levels.any() and not np.all(levels == level):
            raise ValueError(
                f'env_kwargs["noise_level"]={level} contradicts noise_levels={levels.tolist()}: give the noise in one of them'
            )
        return np.full(len(levels), level)
    return levels if levels.any() else np.full(len(levels), DEFAULT_NOISE_LEVEL)


def make_fleet_env(
    env_id: str,
    seeds: Sequence[int],
    noise_levels: Sequence[float] | np.ndarray | float = 0.0,
    max_episode_steps: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> FleetEnv:
    """
    The fleet of ``len(seeds)`` members of ``env_id``: batched for :data:`BATCHED_ENV_IDS`, else a :class:`SyncFleetEnv`.

    The noise of a ``sb3_dbrm/Noisy*`` id is ``env_kwargs["noise_level"]`` if given (for every
    member), else ``noise_levels`` if any is above 0, else ``DEFAULT_NOISE_LEVEL`` (0.1) for every
    member, as ``gym.make`` of that id defaults to; ``env_kwargs={"noise_level": 0.0}`` gives the noiseless
    env. Giving both with other nonzero levels is an error. Keyword arguments the batched version
    does not honour (``render_mode`` other than ``None``, ...) select the :class:`SyncFleetEnv`.

    :param env_id: a registered env id with a ``Discrete`` action space
    :param seeds: one seed per member, non-negative integers
    :param noise_levels: the probability of executing a uniform random action, one per member or one for all
    :param max_episode_steps: time limit replacing the registered one; ``None`` keeps it
    :param env_kwargs: keyword arguments of ``gym.make(env_id)``
    :return: the fleet, not yet reset
    :raises ValueError: on a bad argument, named in the message
    :raises TypeError: if the env's action space is not ``Discrete``
    """
    seeds = _check_seeds(seeds)
    levels = _check_noise_levels(noise_levels, len(seeds))
    max_episode_steps = _check_max_episode_steps(max_episode_steps)
    kwargs = dict(env_kwargs or {})
    base_id = env_id
    if env_id in NOISY_ENVS:
        levels = _noisy_id_levels(levels, kwargs.pop("noise_level", None))
        base_id = NOISY_ENVS[env_id]
    batched = _BATCHED.get(base_id)
    if batched is not None and batched.accepts(kwargs):
        kwargs.pop("render_mode", None)
        return batched(seeds, levels, max_episode_steps, env_id=env_id, **kwargs)
    return SyncFleetEnv(env_id, seeds, levels, max_episode_steps, kwargs)


def time_step(env_id: str, num_envs: int, noise_level: float = 0.0, n_steps: int = 2000) -> float:
    """
    Median seconds of one ``step`` of a fleet of ``num_envs`` members under uniform random actions.

    :param env_id: the env id
    :param num_envs: K
    :param noise_level: the action noise of every member
    :param n_steps: how many steps to time
    :return: the median duration of one step, in seconds
    """
    fleet = make_fleet_env(env_id, list(range(num_envs)), noise_level)
    rng = np.random.default_rng(0)
    actions = rng.integers(fleet.action_space.n, size=(n_steps, num_envs))
    fleet.reset()
    durations = np.empty(n_steps)
    for i in range(n_steps):
        start = time.perf_counter()
        _, _, terminated, truncated = fleet.step(actions[i])
        durations[i] = time.perf_counter() - start
        fleet.reset(terminated | truncated)
    fleet.close()
    return float(np.median(durations))
