"""A replay buffer whose transitions carry a second, independent next state (double sampling, for DSBRM)."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_dbrm.wrappers.double_sample import SECOND_SAMPLE_KEY


class DoubleSampleReplayBufferSamples(NamedTuple):
    """
    A batch of (s, a, r', s', done') with a second (r'', s'', done'') drawn independently from the same (s, a).

    The first six fields are those of SB3's ``ReplayBufferSamples``, so that code reading one reads the other.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    second_next_observations: th.Tensor
    second_dones: th.Tensor
    second_rewards: th.Tensor

    def second_sample(self) -> ReplayBufferSamples:
        """The same (s, a) with the second sample's (r'', s'', done'') in place of the first's."""
        return ReplayBufferSamples(
            self.observations, self.actions, self.second_next_observations, self.second_dones, self.second_rewards
        )


class DoubleSampleReplayBuffer(ReplayBuffer):
    """
    SB3's ``ReplayBuffer``, with a second next state, reward and termination stored for each transition.

    The second sample comes from ``info["second_sample"]`` of each step (:class:`~sb3_dbrm.wrappers.DoubleSampleWrapper`
    puts it there); a step without it is a ``ValueError``. Its termination is handled as the first's: a
    time-limit truncation bootstraps with ``handle_timeout_termination=True`` and ends the episode otherwise.

    Supported as in SB3: ``n_envs > 1``, ``handle_timeout_termination``, ``optimize_memory_usage`` (the first
    next state shares the observations array; the second always has its own, so the saving is a third rather
    than a half) and ``VecNormalize`` (both next states stored raw, normalized when sampled). Not supported:
    dict observation spaces (a ``ValueError`` here) and n-step returns (no ``n_steps`` argument: an n-step
    second sample would need an independent continuation of n steps, which one snapshot per step does not give).

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space (not a ``Dict``)
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: store the first next state in the observations array (see SB3's ``ReplayBuffer``)
    :param handle_timeout_termination: treat time-limit truncations as non-terminal (bootstrapped)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
    ):
        if isinstance(observation_space, spaces.Dict):
            raise ValueError("DoubleSampleReplayBuffer does not support Dict observation spaces")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        shape = (self.buffer_size, self.n_envs)
        self.second_next_observations = np.zeros((*shape, *self.obs_shape), dtype=observation_space.dtype)
        self.second_rewards = np.zeros(shape, dtype=np.float32)
        self.second_dones = np.zeros(shape, dtype=np.float32)
        self.second_timeouts = np.zeros(shape, dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        seconds: list[dict[str, Any]] = [info[SECOND_SAMPLE_KEY] for info in infos if SECOND_SAMPLE_KEY in info]
        if len(seconds) < len(infos):
            raise ValueError(
                f"a transition without a second sample (info[{SECOND_SAMPLE_KEY!r}]): double sampling needs every "
                "step to come from an env wrapped in sb3_dbrm.wrappers.DoubleSampleWrapper (DSBRM wraps the envs "
                "it makes itself; wrap a VecEnv's envs before vectorizing them)"
            )
        second_obs = np.array([second["next_observation"] for second in seconds])
        self.second_next_observations[self.pos] = second_obs.reshape((self.n_envs, *self.obs_shape))
        self.second_rewards[self.pos] = [second["reward"] for second in seconds]
        self.second_dones[self.pos] = [second["terminated"] or second["truncated"] for second in seconds]
        if self.handle_timeout_termination:
            self.second_timeouts[self.pos] = [second["truncated"] and not second["terminated"] for second in seconds]
        super().add(obs, next_obs, action, reward, done, infos)  # moves self.pos on

    # A NamedTuple cannot subclass SB3's ReplayBufferSamples; its first six fields are the same
    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> DoubleSampleReplayBufferSamples:  # type: ignore[override]
        # Sample randomly the env idx (one draw for both samples: they are of the same transition)
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))

        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]

        def dones(done: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
            # Only use dones that are not due to timeouts (timeouts stay 0 without handle_timeout_termination)
            return (done[batch_inds, env_indices] * (1 - timeouts[batch_inds, env_indices])).reshape(-1, 1)

        def observations(array: np.ndarray) -> th.Tensor:
            normalized = self._normalize_obs(array, env)
            assert isinstance(normalized, np.ndarray)  # no Dict spaces here
            return self.to_torch(normalized)

        return DoubleSampleReplayBufferSamples(
            observations=observations(self.observations[batch_inds, env_indices, :]),
            actions=self.to_torch(self.actions[batch_inds, env_indices, :]),
            next_observations=observations(next_obs),
            dones=self.to_torch(dones(self.dones, self.timeouts)),
            rewards=self.to_torch(self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)),
            discounts=None,
            second_next_observations=observations(self.second_next_observations[batch_inds, env_indices, :]),
            second_dones=self.to_torch(dones(self.second_dones, self.second_timeouts)),
            second_rewards=self.to_torch(
                self._normalize_reward(self.second_rewards[batch_inds, env_indices].reshape(-1, 1), env)
            ),
        )
