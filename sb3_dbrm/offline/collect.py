"""Collect a dataset of transitions by running an agent: learning with its own ε-greedy, or a fixed policy."""

import os
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_dbrm.offline.dataset import TransitionDataset


class _Transitions:
    """Preallocated arrays filled one transition at a time from a single-env VecEnv's outputs."""

    def __init__(self, n_steps: int, observation_space: spaces.Space, action_space: spaces.Discrete) -> None:
        shape = (n_steps, *observation_space.shape)  # type: ignore[misc]
        self.observations = np.zeros(shape, dtype=observation_space.dtype)
        self.next_observations = np.zeros(shape, dtype=observation_space.dtype)
        self.actions = np.zeros(n_steps, dtype=np.int64)
        self.rewards = np.zeros(n_steps, dtype=np.float32)
        self.terminated = np.zeros(n_steps, dtype=bool)
        self.truncated = np.zeros(n_steps, dtype=bool)
        self.size = 0
        self.n_episodes = 0

    def add(self, obs: np.ndarray, action: Any, reward: float, new_obs: np.ndarray, done: bool, info: dict[str, Any]) -> None:
        i = self.size
        self.observations[i] = obs
        # A VecEnv resets a finished episode at once: its true last observation is in the info
        self.next_observations[i] = info["terminal_observation"] if done and "terminal_observation" in info else new_obs
        self.actions[i] = int(np.asarray(action).reshape(()))
        self.rewards[i] = reward
        self.truncated[i] = done and bool(info.get("TimeLimit.truncated", False))
        self.terminated[i] = done and not self.truncated[i]
        self.n_episodes += int(done)
        self.size += 1

    @property
    def full(self) -> bool:
        return self.size == len(self.observations)


class _RecordTransitions(BaseCallback):
    """Record each transition of a learning agent, as its replay buffer would see it."""

    def __init__(self, transitions: _Transitions) -> None:
        super().__init__()
        self.transitions = transitions

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        # _last_obs is still the observation the action was taken in: the model updates it after the callbacks
        self.transitions.add(
            self.model._last_obs[0],  # type: ignore[index]
            self.locals["buffer_actions"][0],
            float(self.locals["rewards"][0]),
            self.locals["new_obs"][0],
            bool(dones[0]),
            infos[0],
        )
        return not self.transitions.full


def _env_id(env: VecEnv) -> str | None:
    spec = env.get_attr("spec")[0]
    return None if spec is None else spec.id


def collect_dataset(
    model: OffPolicyAlgorithm,
    n_steps: int,
    learn: bool = False,
    random_action_prob: float = 0.0,
    seed: int | None = None,
    path: str | os.PathLike | None = None,
    metadata: dict[str, Any] | None = None,
    callback: BaseCallback | None = None,
) -> TransitionDataset:
    """
    Run an agent in its environment for ``n_steps`` steps and keep every transition.

    Two ways to collect, both in the model's (single) environment:

    - ``learn=True``: the model learns for ``n_steps`` steps (``model.learn``) and the dataset is every
      transition it collected, with its own exploration (DQN's ε-greedy schedule). The thesis's off-policy
      datasets (Section 4.3) are 1.875 million steps of DQN collected this way.
    - ``learn=False``: the model's current greedy policy acts, replaced by a uniformly random action with
      probability ``random_action_prob``; nothing is learned. The thesis's "exploration buffer" (Appendix
      B.1) is a trained on-policy model acting with ``random_action_prob=0.6``.

    :param model: an off-policy model with a Discrete action space and one environment (not VecNormalize)
    :param n_steps: transitions to collect
    :param learn: learn while collecting (see above)
    :param random_action_prob: with ``learn=False``, probability of a uniformly random action at each step
    :param seed: seeds the environment and the random actions (``learn=True``: the environment only,
        the model's exploration follows its own seed)
    :param path: if given, the dataset is also saved there (``.npz``, atomically)
    :param metadata: extra entries for the dataset's metadata (JSON-serializable)
    :param callback: with ``learn=True``, a callback of the learning (after the recording one), e.g.
        :class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`
    :return: the dataset; its metadata records how it was made
    """
    env = model.get_env()
    if env is None:
        raise ValueError("collect_dataset needs a model with an environment")
    if env.num_envs != 1:
        raise ValueError(f"collect_dataset needs a single environment, the model has {env.num_envs}")
    if model._vec_normalize_env is not None:
        raise NotImplementedError("collect_dataset does not support VecNormalize")
    if not isinstance(model.action_space, spaces.Discrete):
        raise TypeError(f"collect_dataset needs a Discrete action space, got {model.action_space}")
    if n_steps < 1:
        raise ValueError(f"`n_steps` must be >= 1 (got {n_steps})")
    if not 0.0 <= random_action_prob <= 1.0:
        raise ValueError(f"`random_action_prob` must be in [0, 1] (got {random_action_prob})")
    if learn and random_action_prob != 0.0:
        raise ValueError("With learn=True the model explores with its own schedule: leave `random_action_prob` at 0")

    transitions = _Transitions(n_steps, model.observation_space, model.action_space)
    settings: dict[str, Any] = {
        "env_id": _env_id(env),
        "collector": type(model).__name__,
        "learn": learn,
        "n_steps": n_steps,
        "seed": seed,
    }
    if learn:
        if seed is not None:
            env.seed(seed)
        settings["exploration"] = {
            "initial_eps": getattr(model, "exploration_initial_eps", None),
            "final_eps": getattr(model, "exploration_final_eps", None),
            "fraction": getattr(model, "exploration_fraction", None),
        }
        recording: BaseCallback = _RecordTransitions(transitions)
        model.learn(n_steps, callback=recording if callback is None else [recording, callback])
    else:
        settings["random_action_prob"] = random_action_prob
        _act(model, env, transitions, random_action_prob, seed)

    from sb3_dbrm import __version__

    dataset = TransitionDataset(
        observations=transitions.observations[: transitions.size],
        actions=transitions.actions[: transitions.size],
        rewards=transitions.rewards[: transitions.size],
        next_observations=transitions.next_observations[: transitions.size],
        terminated=transitions.terminated[: transitions.size],
        truncated=transitions.truncated[: transitions.size],
        observation_space=model.observation_space,
        action_space=model.action_space,
        metadata={**settings, "n_episodes": transitions.n_episodes, "sb3_dbrm_version": __version__, **(metadata or {})},
    )
    if path is not None:
        dataset.save(path)
    return dataset


def _act(
    model: OffPolicyAlgorithm, env: VecEnv, transitions: _Transitions, random_action_prob: float, seed: int | None
) -> None:
    """Fill ``transitions`` with the greedy policy acting, a uniformly random action with probability p."""
    action_space = model.action_space
    assert isinstance(action_space, spaces.Discrete)
    rng = np.random.default_rng(seed)
    if seed is not None:
        env.seed(seed)
    obs = env.reset()
    while not transitions.full:
        assert not isinstance(obs, tuple)  # SB3's VecEnvs return arrays or dicts of arrays
        action, _ = model.predict(obs, deterministic=True)
        if rng.random() < random_action_prob:
            action = np.array([rng.integers(action_space.start, action_space.start + action_space.n)])
        new_obs, rewards, dones, infos = env.step(action)
        transitions.add(obs[0], action[0], float(rewards[0]), new_obs[0], bool(dones[0]), infos[0])  # type: ignore[index]
        obs = new_obs
