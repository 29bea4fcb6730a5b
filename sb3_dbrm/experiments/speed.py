"""
This machine's speed now, against the rates the planned compute was measured at.

The planned compute (:mod:`sb3_dbrm.experiments.reproduce`) counts steps at rates measured once, on one day; the same
2-core machine has run 2 to 6 times slower on other days (a shared host), and other jobs slow it further. Before a
long reproduction, :func:`measure_speed` times what most of its work is, a fleet's DBRM update (K = 8, CartPole,
the thesis settings, one torch thread, about two seconds), and the plan divides its times by the ratio of that
rate to the one measured with the planned rates.
"""

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.offline.dataset import TransitionDataset

# the fleet measured: its size and env, and the offline rate measured with the planned rates
# (reproduce.FLEET_OFFLINE_RATE[8], member-updates per second)
SPEED_MEMBERS = 8
SPEED_ENV = "CartPole-v1"


@dataclass(frozen=True)
class Speed:
    """
    A fleet's update rate measured now against the reference one.

    :param rate: member-updates per second measured now
    :param reference: member-updates per second of the same fleet when the planned rates were measured
    """

    rate: float
    reference: float

    @property
    def factor(self) -> float:
        """How fast this machine runs now, relative to then (0.5: twice as slow)."""
        return self.rate / self.reference


def random_dataset(env_id: str, n: int, seed: int = 0) -> TransitionDataset:
    """
    n random transitions in the env's spaces: for timing updates, whose cost does not depend on the data.

    :param env_id: a registered env with a Box observation space and Discrete actions
    :param n: transitions
    :param seed: seed of the draws
    :return: the dataset
    """
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    space, action_space = env.observation_space, env.action_space
    env.close()
    assert isinstance(space, spaces.Box) and isinstance(action_space, spaces.Discrete)
    low, high = np.maximum(space.low, -1), np.minimum(space.high, 1)
    observations = rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)
    next_observations = rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)
    terminated = rng.random(n) < 0.01
    return TransitionDataset(
        observations,
        rng.integers(action_space.n, size=n),
        -np.ones(n, dtype=np.float32),
        next_observations,
        terminated,
        np.zeros(n, dtype=bool),
        space,
        action_space,
    )


def measure_speed(reference: float, steps: int = 300) -> Speed:
    """
    Time ``steps`` offline updates of a DBRM fleet of :data:`SPEED_MEMBERS` on random CartPole transitions.

    :param reference: the same fleet's rate when the planned rates were measured (member-updates per second)
    :param steps: updates timed (after 20 of warm-up)
    :return: the rate now, against ``reference``
    """
    from sb3_dbrm.fleet import Fleet

    if reference <= 0:
        raise ValueError(f"`reference` must be > 0 (got {reference})")
    threads = th.get_num_threads()
    th.set_num_threads(1)  # as each task of a reproduction runs
    try:
        fleet = Fleet("dbrm", SPEED_ENV, seeds=range(SPEED_MEMBERS), device="cpu", **THESIS_HYPERPARAMS)
        dataset = random_dataset(SPEED_ENV, 5_000)
        fleet.learn_offline(dataset, 20, log_interval=20)  # warm-up
        start = time.perf_counter()
        fleet.learn_offline(dataset, steps, log_interval=steps)
        rate = SPEED_MEMBERS * steps / (time.perf_counter() - start)
        fleet.close()
    finally:
        th.set_num_threads(threads)
    return Speed(rate, reference)
