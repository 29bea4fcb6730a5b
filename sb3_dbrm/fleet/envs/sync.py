"""Any registered env id as a fleet: K single gymnasium envs stepped in a loop (:class:`SyncFleetEnv`)."""

import copy
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_dbrm.envs.noisy import NOISY_ENVS
from sb3_dbrm.fleet.envs.base import FleetEnv, _check_max_episode_steps, _check_noise_levels, _check_seeds
from sb3_dbrm.wrappers import RandomActionWrapper


class SyncFleetEnv(FleetEnv):
    """
    The fleet of any registered env id: K single ``gym.make`` envs stepped in a Python loop.

    Member k is ``gym.make(env_id, **env_kwargs)`` inside a
    :class:`~sb3_dbrm.wrappers.RandomActionWrapper` of its noise level when that is above 0 (a
    ``sb3_dbrm/Noisy*`` id gets its level as its own ``noise_level`` argument instead). Observations
    are stacked as the members return them. :meth:`get_state` deep-copies the K envs (so they must
    support ``copy.deepcopy`` and, to pickle the state, ``pickle``); there is no ``sample_next``.

    :param env_id: a registered env id with a ``Discrete`` action space
    :param seeds: one seed per member
    :param noise_levels: the action-noise level of each member, or one for all
    :param max_episode_steps: time limit replacing the registered one; ``None`` keeps it
    :param env_kwargs: keyword arguments of ``gym.make``
    """

    def __init__(
        self,
        env_id: str,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | np.ndarray | float = 0.0,
        max_episode_steps: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self._env_kwargs = dict(env_kwargs or {})
        if _check_max_episode_steps(max_episode_steps) is not None:
            self._env_kwargs["max_episode_steps"] = max_episode_steps
        levels = _check_noise_levels(noise_levels, len(_check_seeds(seeds)))
        first = self._make_member(env_id, float(levels[0]))
        if not isinstance(first.action_space, spaces.Discrete):
            first.close()
            raise TypeError(f"the fleet needs a Discrete action space, {env_id} has {first.action_space}")
        self.envs: list[gym.Env] = [first, *(self._make_member(env_id, float(level)) for level in levels[1:])]
        limit = first.spec.max_episode_steps if first.spec is not None else max_episode_steps
        super().__init__(env_id, seeds, levels, limit, first.observation_space, first.action_space)
        space = self.observation_space
        assert space.shape is not None  # a gymnasium space's shape is None only for spaces without one
        self._observations = np.zeros((self.num_envs, *space.shape), dtype=space.dtype)
        self._seeded = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = np.ones(self.num_envs, dtype=bool)

    def _make_member(self, env_id: str, level: float) -> gym.Env:
        if env_id in NOISY_ENVS:
            return gym.make(env_id, **{**self._env_kwargs, "noise_level": level})
        env = gym.make(env_id, **self._env_kwargs)
        return RandomActionWrapper(env, level) if level > 0 else env

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        for k in np.flatnonzero(self._check_mask(mask)):
            seed = None if self._seeded[k] else int(self.seeds[k])
            self._observations[k] = self.envs[k].reset(seed=seed)[0]
            self._seeded[k] = True
            self._needs_reset[k] = False
        return self._observations.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        actions = self._check_actions(actions)
        self._raise_if_ended(self._needs_reset)
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        executed = actions.copy()
        for k, env in enumerate(self.envs):
            obs, rewards[k], terminated[k], truncated[k], info = env.step(actions[k])
            self._observations[k] = obs
            executed[k] = info.get("executed_action", actions[k])
        self.executed_actions = executed
        self._needs_reset = terminated | truncated
        return self._observations.copy(), rewards, terminated, truncated

    def get_state(self) -> dict[str, Any]:
        """Deep copies of the K envs (their generators included), the observations and the episode flags."""
        return copy.deepcopy(
            {
                "type": type(self).__name__,
                "envs": self.envs,
                "observations": self._observations,
                "seeded": self._seeded,
                "needs_reset": self._needs_reset,
                "executed_actions": self.executed_actions,
            }
        )

    def set_state(self, state: dict[str, Any]) -> None:
        if state.get("type") != type(self).__name__ or len(state["envs"]) != self.num_envs:
            raise ValueError(f"the state was not taken from a {type(self).__name__} of {self.num_envs} members")
        state = copy.deepcopy(state)
        self.close()
        self.envs = state["envs"]
        self._observations = state["observations"]
        self._seeded = state["seeded"]
        self._needs_reset = state["needs_reset"]
        self.executed_actions = state["executed_actions"]

    def close(self) -> None:
        for env in self.envs:
            env.close()
