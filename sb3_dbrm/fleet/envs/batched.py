"""The numpy implementations' shared part: K members' physical states stepped as one batch (:class:`BatchedFleetEnv`)."""

import copy
from abc import abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from sb3_dbrm.fleet.envs.base import FleetEnv
from sb3_dbrm.fleet.envs.noise import SECOND_SAMPLE_NOISE_STREAM, ActionNoise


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
        noise_levels: Sequence[float] | np.ndarray | float = 0.0,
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
