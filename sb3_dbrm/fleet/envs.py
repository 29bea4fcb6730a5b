"""
K member environments of the fleet stepped as one numpy batch.

Each member k of a fleet has its own environment, seed and action-noise level. A :class:`FleetEnv`
holds the K of them and steps them together, without autoreset: a member whose episode ended
stays ended until the caller resets it.

- :func:`make_fleet_env` builds the fleet of an env id: a batched numpy implementation for the
  ids of :data:`BATCHED_ENV_IDS` (CartPole, Acrobot and MountainCar, plain or ``sb3_dbrm/Noisy*``),
  a :class:`SyncFleetEnv` of K single gymnasium envs for any other registered id.
- The batched implementations reproduce gymnasium 1.4.0's classic-control envs step for step
  (tested in tests/test_fleet_envs.py): member k started from ``seeds[k]`` gives the observations,
  rewards, terminations and truncations of ``gym.make(env_id)`` reset once with ``seed=seeds[k]``
  and then without a seed, and its action noise is the exact random stream of
  :class:`~sb3_dbrm.wrappers.RandomActionWrapper` seeded by that reset. The resets of all three
  and the steps of CartPole and MountainCar are bit-identical (where numpy's cos is libm's, as on
  the development machine); Acrobot squares with ``x * x`` where gymnasium's numpy scalars call
  libm's ``pow``, which rounds about 0.1% of squares one ulp away, so its observations agree to
  about 1e-10 over a 500-step episode (under random actions, one of 32,000 observations differed).
- Their ``step`` is vectorized over the members; only resets loop over the members being reset.
  The batched fleets also offer :meth:`BatchedFleetEnv.sample_next`, an independent second draw
  of the next step (with :meth:`BatchedFleetEnv.second_sample_noise`, the noise stream of
  :class:`~sb3_dbrm.wrappers.DoubleSampleWrapper` over the noise wrapper, as DSBRM's runs stack
  them), and the physical :attr:`BatchedFleetEnv.state`.

Cost of one ``step`` in µs, noise 0 / 0.1 on every member (median over 1000 steps under random
actions, best of three, with :func:`time_step`, on one of two shared and busy cores of the
development machine, so ±30%); the last column is one step of a single ``gym.make`` env there:

==============  ===========  ===========  ===========  ======
env             K = 1        K = 32       K = 128      single
==============  ===========  ===========  ===========  ======
CartPole-v1     29 / 36      31 / 47      34 / 51      8
Acrobot-v1      126 / 136    139 / 163    169 / 201    33
MountainCar-v0  25 / 30      25 / 44      26 / 48      12
==============  ===========  ===========  ===========  ======

The exact noise costs 5-10 µs a step at K = 1 and 15-30 µs at K = 32 and 128 (calling each
member's generator, as the wrapper does, costs 65 µs at K = 128).
"""

import copy
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Real
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from sb3_dbrm.envs.noisy import DEFAULT_NOISE_LEVEL, NOISY_ENVS
from sb3_dbrm.wrappers import RandomActionWrapper

_UINT32_MASK = 0xFFFFFFFF
# spawn key, under SeedSequence(seed), of the generator of a member's action noise: the wrapper's reset(seed=s) seeds
# it with SeedSequence(s).spawn(1)[0]
NOISE_STREAM = (0,)
# and of its second samples' noise: DoubleSampleWrapper's reset(seed=s) seeds its streams from SeedSequence(s).spawn(2)[1]
# and gives the first of them to the noise wrapper below it (its only generator a classic-control step draws from)
SECOND_SAMPLE_NOISE_STREAM = (1, 0)
# numpy's Generator.random(): the top 53 bits of a raw 64-bit draw, scaled to [0, 1)
_DOUBLE_SCALE = 1.0 / 9007199254740992.0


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
        noise_levels: Sequence[float] | float,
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


class ActionNoise:
    """
    The action noise of :class:`~sb3_dbrm.wrappers.RandomActionWrapper` for K members, vectorized.

    Each noisy member has its own generator, seeded as the wrapper's ``reset(seed=s)`` seeds it
    (``np.random.default_rng(np.random.SeedSequence(s).spawn(1)[0])``), and executes the same
    actions as the wrapper: per step ``u = rng.random()`` and, if ``u < p``, ``start + rng.integers(n)``.
    Calling the generators once per member and step costs about 65 µs at K = 128, so the raw 64-bit
    outputs of each generator are drawn in blocks instead and turned into those two draws as numpy
    does: ``random()`` is the top 53 bits of one output, ``integers(n)`` is Lemire's bounded draw
    from numpy's 32-bit stream of PCG64 (the low half of one output, the high half kept for the
    next 32-bit draw). A member's generator thus runs ahead of the wrapper's by the block not yet
    used, which is part of :meth:`get_state`. Members of noise 0 own no generator and draw nothing.

    :param seeds: one seed per member
    :param noise_levels: one noise level per member, shape (K,)
    :param action_space: the members' action space, ``Discrete(n, start)`` with 2 <= n < 2**32
    :param block_size: how many raw outputs each refill draws
    :param stream: the spawn key of each member's generator under ``SeedSequence(seed)``: :data:`NOISE_STREAM`
        (the wrapper's), or :data:`SECOND_SAMPLE_NOISE_STREAM` (the noise of DSBRM's second samples)
    """

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: np.ndarray,
        action_space: spaces.Discrete,
        block_size: int = 256,
        stream: tuple[int, ...] = NOISE_STREAM,
    ) -> None:
        self.n, self.start = int(action_space.n), int(action_space.start)
        assert 2 <= self.n < 2**32, f"the batched noise supports Discrete(n) with 2 <= n < 2**32, got {action_space}"
        # numpy's Lemire rejection threshold (2**32 - n) % n, the same as 2**32 % n
        self.threshold = (2**32 - self.n) % self.n
        self.levels = np.array(noise_levels, dtype=np.float64)
        self.members = np.flatnonzero(self.levels > 0)
        self.member_levels = self.levels[self.members]
        self.generators = [np.random.default_rng(np.random.SeedSequence(seeds[k], spawn_key=stream)) for k in self.members]
        self.block_size = block_size
        n_noisy = len(self.members)
        self.buffer = np.zeros((n_noisy, block_size), dtype=np.uint64)
        # an exhausted buffer: the first draw fills it, so a fresh fleet's generators are untouched
        self.position = np.full(n_noisy, block_size, dtype=np.int64)
        self.has_upper = np.zeros(n_noisy, dtype=bool)
        self.upper = np.zeros(n_noisy, dtype=np.uint64)
        self._offsets = np.arange(n_noisy) * block_size

    def apply(self, actions: np.ndarray) -> np.ndarray:
        """
        The executed actions: the commanded ones, each replaced by a uniform one with its member's probability.

        :param actions: commanded actions, int64 array of shape (K,)
        :return: executed actions, int64 array of shape (K,)
        """
        executed = actions.copy()
        if not self.members.size:
            return executed
        # a step takes at most two raw outputs of a member (one more per rare Lemire rejection)
        if self.position.max() > self.block_size - 2:
            self._refill(np.flatnonzero(self.position > self.block_size - 2))
        raw = self.buffer.reshape(-1)
        index = self._offsets + self.position
        uniform = (raw.take(index) >> 11).astype(np.float64) * _DOUBLE_SCALE
        replaced = uniform < self.member_levels
        if not replaced.any():
            self.position += 1
            return executed
        # the 32-bit draw of integers(n) for every member, kept only where the action is replaced
        following = raw.take(index + 1)
        kept = self.has_upper
        product = np.where(kept, self.upper, following & _UINT32_MASK) * np.uint64(self.n)
        fresh = replaced & ~kept
        self.position += 1 + fresh
        self.upper = np.where(fresh, following >> 32, self.upper)
        self.has_upper = kept ^ replaced
        if self.threshold:
            for i in np.flatnonzero(replaced & ((product & _UINT32_MASK) < self.threshold)):  # probability ~ n / 2**32
                while (int(product[i]) & _UINT32_MASK) < self.threshold:
                    product[i] = self._next_uint32(i) * self.n
        draws = self.start + (product >> 32).astype(np.int64)
        executed[self.members] = np.where(replaced, draws, actions[self.members])
        return executed

    def _next_uint32(self, row: int) -> int:
        """The next output of a row's 32-bit stream: the kept high half, else the low half of a new raw output."""
        if self.has_upper[row]:
            self.has_upper[row] = False
            return int(self.upper[row])
        if self.position[row] >= self.block_size:
            self._refill([row])
        raw = int(self.buffer[row, self.position[row]])
        self.position[row] += 1
        self.upper[row] = raw >> 32
        self.has_upper[row] = True
        return raw & _UINT32_MASK

    def _refill(self, rows: Sequence[int]) -> None:
        for row in rows:
            left = self.buffer[row, self.position[row] :]
            fresh = self.generators[row].bit_generator.random_raw(self.block_size - left.size)
            self.buffer[row] = np.concatenate([left, fresh])
            self.position[row] = 0

    def sample(self, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """
        Executed actions with the noise drawn from ``rng`` instead of the members' generators.

        :param actions: commanded actions, int64 array of shape (K,)
        :param rng: the generator of the noise; the members' own generators are not touched
        :return: executed actions, int64 array of shape (K,)
        """
        executed = actions.copy()
        if len(self.members):
            replaced = self.members[rng.random(len(self.members)) < self.member_levels]
            executed[replaced] = self.start + rng.integers(self.n, size=replaced.size)
        return executed

    def get_state(self) -> dict[str, Any]:
        """The generators' states and the unused raw outputs, copied."""
        return {
            "generators": [generator.bit_generator.state for generator in self.generators],
            "buffer": self.buffer.copy(),
            "position": self.position.copy(),
            "has_upper": self.has_upper.copy(),
            "upper": self.upper.copy(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state`."""
        if len(state["generators"]) != len(self.generators) or state["buffer"].shape != self.buffer.shape:
            raise ValueError("the noise state was taken from a fleet with other noise levels")
        for generator, generator_state in zip(self.generators, state["generators"], strict=True):
            generator.bit_generator.state = copy.deepcopy(generator_state)
        for key in ("buffer", "position", "has_upper", "upper"):
            getattr(self, key)[...] = state[key]


class BatchedFleetEnv(FleetEnv):
    """
    A fleet of one classic-control env with numpy-vectorized dynamics.

    Subclasses give the physics: :meth:`_initial_state` (one member, drawn as the gymnasium env's
    ``reset`` draws it), :meth:`_transition` and :meth:`_observe` (all members at once).

    :param seeds: one seed per member
    :param noise_levels: the action-noise level of each member, or one for all
    :param max_episode_steps: time limit of an episode; ``None`` for the registered one
    :param env_id: the id the fleet was made for (a ``sb3_dbrm/Noisy*`` id or ``base_id``)
    """

    base_id: ClassVar[str]
    state_dim: ClassVar[int]
    # keyword arguments of the gymnasium env this class honours (besides ``render_mode=None``)
    supported_kwargs: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | float = 0.0,
        max_episode_steps: int | None = None,
        env_id: str | None = None,
    ) -> None:
        if max_episode_steps is None:
            max_episode_steps = gym.spec(self.base_id).max_episode_steps
        observation_space, action_space = self._spaces()
        super().__init__(env_id or self.base_id, seeds, noise_levels, max_episode_steps, observation_space, action_space)
        self._generators = [seeding.np_random(int(seed))[0] for seed in self.seeds]
        self._noise = ActionNoise(self.seeds, self.noise_levels, action_space)
        self._state = np.zeros((self.num_envs, self.state_dim), dtype=np.float64)
        self._observations = np.zeros((self.num_envs, *observation_space.shape), dtype=np.float32)
        self._elapsed_steps = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = np.ones(self.num_envs, dtype=bool)

    @classmethod
    def accepts(cls, env_kwargs: dict[str, Any]) -> bool:
        """Whether this class can honour the keyword arguments of ``gym.make``."""
        supported = cls.supported_kwargs
        return all(key in supported or (key == "render_mode" and value is None) for key, value in env_kwargs.items())

    @property
    def state(self) -> np.ndarray:
        """The members' physical states, shape (K, state_dim), float64 (a read-only view)."""
        view = self._state.view()
        view.flags.writeable = False
        return view

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        members = np.flatnonzero(self._check_mask(mask))
        if members.size:
            for k in members:
                self._state[k] = self._initial_state(self._generators[k])
            self._observations[members] = self._reset_observation(self._state[members])
            self._elapsed_steps[members] = 0
            self._needs_reset[members] = False
        return self._observations.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        actions = self._check_actions(actions)
        self._raise_if_ended(self._needs_reset)
        self.executed_actions = self._noise.apply(actions)
        self._state, rewards, terminated = self._transition(self._state, self.executed_actions)
        self._observations = self._observe(self._state)
        self._elapsed_steps += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self._elapsed_steps >= self.max_episode_steps
        self._needs_reset = terminated | truncated
        return self._observations.copy(), rewards, terminated, truncated

    def second_sample_noise(self) -> ActionNoise:
        """
        The members' own noise for :meth:`sample_next`, drawn as DSBRM's env stack draws its second samples' noise.

        A :class:`~sb3_dbrm.wrappers.DoubleSampleWrapper` around the noise wrapper around ``gym.make(env_id)``
        (the order of ``sb3_dbrm.experiments.runs.make_env``), reset with the member's seed, draws the noise of
        its second samples from a stream of its own; these are the same draws, independent of the first
        sample's noise. Its state is the caller's to checkpoint (:meth:`get_state` does not hold it).

        :return: the noise, generators untouched
        """
        return ActionNoise(self.seeds, self.noise_levels, self.action_space, stream=SECOND_SAMPLE_NOISE_STREAM)

    def sample_next(
        self, actions: np.ndarray, rng: np.random.Generator | ActionNoise, return_executed: bool = False
    ) -> tuple[np.ndarray, ...]:
        """
        An independent draw of the next step from the current state, which stays as it is.

        The action noise is drawn from ``rng``; the state, the elapsed steps and every generator of
        the fleet are left untouched, so a following :meth:`step` is the same as without this call.
        With noise 0 the draw is the next step's (truncation aside, which the caller knows).

        :param actions: commanded actions, integer array of shape (K,)
        :param rng: the generator of this draw's action noise, or each member's own generator
            (:meth:`second_sample_noise`, advanced by this call)
        :param return_executed: also return the executed actions
        :return: observations (K, obs_dim) float32, rewards (K,) float64, terminated (K,) bool
            [, executed actions (K,) int64]
        :raises RuntimeError: if a member was never reset or its episode ended
        """
        actions = self._check_actions(actions)
        self._raise_if_ended(self._needs_reset)
        executed = rng.apply(actions) if isinstance(rng, ActionNoise) else self._noise.sample(actions, rng)
        next_state, rewards, terminated = self._transition(self._state, executed)
        result = (self._observe(next_state), rewards, terminated)
        return (*result, executed) if return_executed else result

    def get_state(self) -> dict[str, Any]:
        """
        The physical states, elapsed steps, episode flags, observations, executed actions and every
        generator's ``bit_generator.state`` (reset and noise), copied.
        """
        return {
            "type": type(self).__name__,
            "state": self._state.copy(),
            "observations": self._observations.copy(),
            "elapsed_steps": self._elapsed_steps.copy(),
            "needs_reset": self._needs_reset.copy(),
            "executed_actions": self.executed_actions.copy(),
            "generators": [generator.bit_generator.state for generator in self._generators],
            "noise": self._noise.get_state(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        if state.get("type") != type(self).__name__ or state["state"].shape != self._state.shape:
            raise ValueError(
                f"the state was taken from {state.get('type')} with {len(state['state'])} members, "
                f"not {type(self).__name__} with {self.num_envs}"
            )
        self._noise.set_state(state["noise"])
        for generator, generator_state in zip(self._generators, state["generators"], strict=True):
            generator.bit_generator.state = copy.deepcopy(generator_state)
        self._state = state["state"].copy()
        self._observations = state["observations"].copy()
        self._elapsed_steps = state["elapsed_steps"].copy()
        self._needs_reset = state["needs_reset"].copy()
        self.executed_actions = state["executed_actions"].copy()

    @abstractmethod
    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        """The observation and action spaces of one member, as the gymnasium env defines them."""

    @abstractmethod
    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        """One member's initial state, drawn from its generator as the gymnasium env's ``reset`` does."""

    def _reset_observation(self, states: np.ndarray) -> np.ndarray:
        """The observations of freshly reset states, shape (M, obs_dim)."""
        return self._observe(states)

    @abstractmethod
    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Next states (K, state_dim), rewards (K,) and terminations (K,) of the executed actions."""

    @abstractmethod
    def _observe(self, states: np.ndarray) -> np.ndarray:
        """The observations of states, shape (M, obs_dim), float32."""


class CartPoleFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control CartPoleEnv (tested in tests/test_fleet_envs.py).

    Euler integration, termination outside ±2.4 m or ±12°, reward 1 per step including the
    terminating one (``sutton_barto_reward=True``: 0, and -1 on termination).

    :param sutton_barto_reward: the reward of the gymnasium env's keyword argument
    """

    base_id = "CartPole-v1"
    state_dim = 4
    supported_kwargs = ("sutton_barto_reward",)

    GRAVITY = 9.8
    MASSCART = 1.0
    MASSPOLE = 0.1
    TOTAL_MASS = MASSPOLE + MASSCART
    LENGTH = 0.5  # half the pole's length
    POLEMASS_LENGTH = MASSPOLE * LENGTH
    FORCE_MAG = 10.0
    TAU = 0.02
    THETA_THRESHOLD_RADIANS = 12 * 2 * math.pi / 360
    X_THRESHOLD = 2.4

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | float = 0.0,
        max_episode_steps: int | None = None,
        env_id: str | None = None,
        sutton_barto_reward: bool = False,
    ) -> None:
        self.sutton_barto_reward = bool(sutton_barto_reward)
        super().__init__(seeds, noise_levels, max_episode_steps, env_id)

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        high = np.array([self.X_THRESHOLD * 2, np.inf, self.THETA_THRESHOLD_RADIANS * 2, np.inf], dtype=np.float32)
        return spaces.Box(-high, high, dtype=np.float32), spaces.Discrete(2)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low=-0.05, high=0.05, size=(4,))

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, x_dot, theta, theta_dot = states.T
        force = np.where(actions == 1, self.FORCE_MAG, -self.FORCE_MAG)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        # the operations of gymnasium's step, in its order, so that the results are bit-identical
        temp = (force + self.POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / self.TOTAL_MASS
        thetaacc = (self.GRAVITY * sintheta - costheta * temp) / (
            self.LENGTH * (4.0 / 3.0 - self.MASSPOLE * np.square(costheta) / self.TOTAL_MASS)
        )
        xacc = temp - self.POLEMASS_LENGTH * thetaacc * costheta / self.TOTAL_MASS
        x = x + self.TAU * x_dot
        x_dot = x_dot + self.TAU * xacc
        theta = theta + self.TAU * theta_dot
        theta_dot = theta_dot + self.TAU * thetaacc
        terminated = (
            (x < -self.X_THRESHOLD)
            | (x > self.X_THRESHOLD)
            | (theta < -self.THETA_THRESHOLD_RADIANS)
            | (theta > self.THETA_THRESHOLD_RADIANS)
        )
        rewards = np.where(terminated, -1.0, 0.0) if self.sutton_barto_reward else np.ones(len(states))
        return np.stack([x, x_dot, theta, theta_dot], axis=1), rewards, terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        return states.astype(np.float32)


class AcrobotFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control AcrobotEnv (tested in tests/test_fleet_envs.py).

    The book dynamics (``book_or_nips="book"``), one rk4 step of ``dt = 0.2`` s, angles wrapped to
    [-π, π], velocities bounded to ±4π and ±9π, no torque noise; reward -1, 0 on reaching the height.
    As in gymnasium, a reset state is drawn in float64, rounded to float32, and observed in float32.
    Squares are ``x * x`` (numpy's array ``**``), where gymnasium's numpy scalars call libm's ``pow``:
    about 0.1% of them differ by one ulp, which stays far below float32 resolution over an episode
    (bit-exact squares would need a Dekker test per rk4 stage, about +50% per step).
    """

    base_id = "Acrobot-v1"
    state_dim = 4

    DT = 0.2
    LINK_LENGTH_1 = 1.0
    LINK_MASS_1 = 1.0
    LINK_MASS_2 = 1.0
    LINK_COM_POS_1 = 0.5
    LINK_COM_POS_2 = 0.5
    LINK_MOI = 1.0
    MAX_VEL_1 = 4 * math.pi
    MAX_VEL_2 = 9 * math.pi
    AVAIL_TORQUE = np.array([-1.0, 0.0, +1])

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        high = np.array([1.0, 1.0, 1.0, 1.0, self.MAX_VEL_1, self.MAX_VEL_2], dtype=np.float32)
        return spaces.Box(low=-high, high=high, dtype=np.float32), spaces.Discrete(3)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)

    def _reset_observation(self, states: np.ndarray) -> np.ndarray:
        # gymnasium keeps the reset state in float32, so its first observation is computed in float32
        return self._observe(states.astype(np.float32))

    def _derivatives(self, s: np.ndarray, torque: np.ndarray) -> np.ndarray:
        m1, m2 = self.LINK_MASS_1, self.LINK_MASS_2
        l1 = self.LINK_LENGTH_1
        lc1, lc2 = self.LINK_COM_POS_1, self.LINK_COM_POS_2
        I1 = I2 = self.LINK_MOI  # gymnasium's names
        g = 9.8
        a = torque
        theta1, theta2, dtheta1, dtheta2 = s.T
        # gymnasium's _dsdt, operation for operation (each cosine and sine of theta2 computed once)
        cos2, sin2 = np.cos(theta2), np.sin(theta2)
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos2) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos2) + I2
        phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - math.pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * dtheta2**2 * sin2
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - math.pi / 2)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * sin2 - phi2) / (m2 * lc2**2 + I2 - d2**2 / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack([dtheta1, dtheta2, ddtheta1, ddtheta2], axis=1)

    @staticmethod
    def _wrap(x: np.ndarray, m: float, M: float) -> np.ndarray:
        diff = M - m
        while (above := x > M).any():
            x = np.where(above, x - diff, x)
        while (below := x < m).any():
            x = np.where(below, x + diff, x)
        return x

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        torque = self.AVAIL_TORQUE[actions]
        # gymnasium's rk4 over [0, dt] (the torque's derivative is 0, so it stays a separate input)
        dt = self.DT - 0
        dt2 = dt / 2.0
        k1 = self._derivatives(states, torque)
        k2 = self._derivatives(states + dt2 * k1, torque)
        k3 = self._derivatives(states + dt2 * k2, torque)
        k4 = self._derivatives(states + dt * k3, torque)
        ns = states + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ns[:, 0] = self._wrap(ns[:, 0], -math.pi, math.pi)
        ns[:, 1] = self._wrap(ns[:, 1], -math.pi, math.pi)
        ns[:, 2] = np.clip(ns[:, 2], -self.MAX_VEL_1, self.MAX_VEL_1)
        ns[:, 3] = np.clip(ns[:, 3], -self.MAX_VEL_2, self.MAX_VEL_2)
        terminated = -np.cos(ns[:, 0]) - np.cos(ns[:, 1] + ns[:, 0]) > 1.0
        rewards = np.where(terminated, 0.0, -1.0)
        return ns, rewards, terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        s0, s1, s2, s3 = states.T
        return np.stack([np.cos(s0), np.sin(s0), np.cos(s1), np.sin(s1), s2, s3], axis=1).astype(np.float32)


class MountainCarFleetEnv(BatchedFleetEnv):
    """
    Reproduces gymnasium 1.4.0's classic_control MountainCarEnv (tested in tests/test_fleet_envs.py).

    Inelastic left wall, termination at position >= 0.5 with velocity >= ``goal_velocity``, reward -1.

    :param goal_velocity: the gymnasium env's keyword argument
    """

    base_id = "MountainCar-v0"
    state_dim = 2
    supported_kwargs = ("goal_velocity",)

    MIN_POSITION = -1.2
    MAX_POSITION = 0.6
    MAX_SPEED = 0.07
    GOAL_POSITION = 0.5
    FORCE = 0.001
    GRAVITY = 0.0025

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: Sequence[float] | float = 0.0,
        max_episode_steps: int | None = None,
        env_id: str | None = None,
        goal_velocity: float = 0,
    ) -> None:
        self.goal_velocity = goal_velocity
        super().__init__(seeds, noise_levels, max_episode_steps, env_id)

    def _spaces(self) -> tuple[spaces.Box, spaces.Discrete]:
        low = np.array([self.MIN_POSITION, -self.MAX_SPEED], dtype=np.float32)
        high = np.array([self.MAX_POSITION, self.MAX_SPEED], dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32), spaces.Discrete(3)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(low=-0.6, high=-0.4), 0])

    def _transition(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        position, velocity = states.T
        velocity = velocity + ((actions - 1) * self.FORCE + np.cos(3 * position) * (-self.GRAVITY))
        velocity = np.clip(velocity, -self.MAX_SPEED, self.MAX_SPEED)
        position = np.clip(position + velocity, self.MIN_POSITION, self.MAX_POSITION)
        velocity = np.where((position == self.MIN_POSITION) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.GOAL_POSITION) & (velocity >= self.goal_velocity)
        return np.stack([position, velocity], axis=1), np.full(len(states), -1.0), terminated

    def _observe(self, states: np.ndarray) -> np.ndarray:
        return states.astype(np.float32)


_BATCHED: dict[str, type[BatchedFleetEnv]] = {
    cls.base_id: cls for cls in (CartPoleFleetEnv, AcrobotFleetEnv, MountainCarFleetEnv)
}
BATCHED_ENV_IDS: tuple[str, ...] = (*_BATCHED, *(noisy for noisy, base in NOISY_ENVS.items() if base in _BATCHED))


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
        noise_levels: Sequence[float] | float = 0.0,
        max_episode_steps: int | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        self._env_kwargs = dict(env_kwargs or {})
        if _check_max_episode_steps(max_episode_steps) is not None:
            self._env_kwargs["max_episode_steps"] = max_episode_steps
        noise_levels = _check_noise_levels(noise_levels, len(_check_seeds(seeds)))
        first = self._make_member(env_id, float(noise_levels[0]))
        if not isinstance(first.action_space, spaces.Discrete):
            first.close()
            raise TypeError(f"the fleet needs a Discrete action space, {env_id} has {first.action_space}")
        self.envs: list[gym.Env] = [first, *(self._make_member(env_id, float(level)) for level in noise_levels[1:])]
        limit = first.spec.max_episode_steps if first.spec is not None else max_episode_steps
        super().__init__(env_id, seeds, noise_levels, limit, first.observation_space, first.action_space)
        space = self.observation_space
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


def _check_noise_levels(noise_levels: Sequence[float] | float, n_members: int) -> np.ndarray:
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
    noise_levels: Sequence[float] | float = 0.0,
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
