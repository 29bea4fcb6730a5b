"""The fleet env interface (:class:`FleetEnv`) and the checks of its arguments, shared by every implementation."""

from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Real
from typing import Any

import numpy as np
from gymnasium import spaces


class FleetEnv(ABC):
    """
    K member environments stepped as one batch, without autoreset.

    Member k is seeded with ``seeds[k]`` on its first reset and executes a uniformly random action
    instead of the commanded one with probability ``noise_levels[k]``. Attributes: ``num_envs`` (K),
    ``seeds``, ``noise_levels`` (float64, shape (K,)), ``max_episode_steps``, ``observation_space``
    and ``action_space`` of one member, and ``executed_actions`` (int64, shape (K,)) of the last step.

    :param env_id: the env id the fleet was made for
    :param seeds: one seed per member
    :param noise_levels: the action-noise level of each member, or one for all (in [0, 1])
    :param max_episode_steps: time limit of an episode (truncation); ``None`` for none
    :param observation_space: observation space of one member
    :param action_space: action space of one member
    """

    def __init__(
        self,
        env_id: str,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | np.ndarray | float,
        max_episode_steps: int | None,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
    ) -> None:
        self.env_id = env_id
        self.seeds = _check_seeds(seeds)
        self.num_envs = len(self.seeds)
        self.noise_levels = _check_noise_levels(noise_levels, self.num_envs)
        self.max_episode_steps = _check_max_episode_steps(max_episode_steps)
        self.observation_space = observation_space
        self.action_space = action_space
        self.executed_actions = np.zeros(self.num_envs, dtype=np.int64)

    @abstractmethod
    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """
        Reset the members in ``mask`` (all if ``None``).

        A member's first reset seeds it with its seed; a later one continues its generator, as a
        single env's ``reset()`` without a seed does.

        :param mask: boolean array of shape (K,) of the members to reset
        :return: the observations of all K members, shape (K, obs_dim); a member not reset keeps its
            current observation (zeros before its first reset)
        """

    @abstractmethod
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Advance every member by one step; ``executed_actions`` then holds the actions executed.

        :param actions: commanded actions, integer array of shape (K,)
        :return: observations (K, obs_dim), rewards (K,) float64, terminated (K,) and truncated (K,) bool
        :raises RuntimeError: if a member was never reset or its episode ended and it was not reset since
        """

    @abstractmethod
    def get_state(self) -> dict[str, Any]:
        """
        Everything needed to resume the fleet bit for bit, deep-copied and picklable.

        :return: the state, for :meth:`set_state`
        """

    @abstractmethod
    def set_state(self, state: dict[str, Any]) -> None:
        """
        Restore a state of :meth:`get_state` (of this fleet or of one made with the same arguments).

        :param state: the state to restore; it is copied, not kept
        """

    def close(self) -> None:  # noqa: B027 (a fleet without resources has nothing to release)
        """Release the members' resources."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env_id}, num_envs={self.num_envs})"

    def _check_mask(self, mask: np.ndarray | None) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"mask must be a boolean array of shape ({self.num_envs},), got {mask.dtype} {mask.shape}")
        return mask

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(
                f"actions must be an integer array of shape ({self.num_envs},), got {actions.dtype} {actions.shape}"
            )
        start, n = int(self.action_space.start), int(self.action_space.n)
        if actions.size and (actions.min() < start or actions.max() >= start + n):
            raise ValueError(f"actions must lie in {self.action_space}, got {actions}")
        return actions.astype(np.int64)

    @staticmethod
    def _raise_if_ended(needs_reset: np.ndarray) -> None:
        if needs_reset.any():
            members = np.flatnonzero(needs_reset).tolist()
            raise RuntimeError(f"members {members} were never reset or their episode ended: reset them before stepping")


def _check_seeds(seeds: Sequence[int]) -> tuple[int, ...]:
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence | np.ndarray):
        raise ValueError(f"seeds must be a sequence of non-negative integers, got {seeds!r}")
    if len(seeds) == 0:
        raise ValueError("seeds must hold one seed per member, got none")
    for seed in seeds:
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seeds must be non-negative integers, got {seed!r} in {seeds!r}")
    return tuple(int(seed) for seed in seeds)


def _check_level(level: Any, name: str) -> float:
    if isinstance(level, (bool, np.bool_)) or not isinstance(level, Real):
        raise ValueError(f"{name} must be numbers in [0, 1], got {level!r}")
    # the negated test also rejects NaN
    if not 0.0 <= float(level) <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {level!r}")
    return float(level)


def _check_noise_levels(noise_levels: Sequence[float] | np.ndarray | float, n_members: int) -> np.ndarray:
    if isinstance(noise_levels, (str, bytes)):
        raise ValueError(f"noise_levels must be a number or a sequence of numbers in [0, 1], got {noise_levels!r}")
    if isinstance(noise_levels, np.ndarray) and noise_levels.ndim == 0:
        noise_levels = noise_levels.item()
    if not isinstance(noise_levels, Sequence | np.ndarray):
        return np.full(n_members, _check_level(noise_levels, "noise_levels"))
    if len(noise_levels) != n_members:
        raise ValueError(f"noise_levels must hold one level per seed ({n_members}), got {len(noise_levels)}")
    return np.array([_check_level(level, "noise_levels") for level in noise_levels], dtype=np.float64)


def _check_max_episode_steps(max_episode_steps: int | None) -> int | None:
    if max_episode_steps is None:
        return None
    if isinstance(max_episode_steps, (bool, np.bool_)) or not isinstance(max_episode_steps, (int, np.integer)):
        raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
    if max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be at least 1, got {max_episode_steps}")
    return int(max_episode_steps)
