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


Modules: :mod:`~sb3_dbrm.fleet.envs.base` (the :class:`FleetEnv` interface and its argument checks),
:mod:`~sb3_dbrm.fleet.envs.noise` (:class:`ActionNoise`, the wrapper's exact noise),
:mod:`~sb3_dbrm.fleet.envs.batched` (:class:`BatchedFleetEnv`, the numpy fleets' shared part), one module per
environment (:mod:`~sb3_dbrm.fleet.envs.cartpole`, :mod:`~sb3_dbrm.fleet.envs.acrobot`,
:mod:`~sb3_dbrm.fleet.envs.mountain_car`), :mod:`~sb3_dbrm.fleet.envs.sync` (:class:`SyncFleetEnv`, any other id)
and :mod:`~sb3_dbrm.fleet.envs.make` (:func:`make_fleet_env`).
"""

from sb3_dbrm.fleet.envs.acrobot import AcrobotFleetEnv
from sb3_dbrm.fleet.envs.base import FleetEnv
from sb3_dbrm.fleet.envs.batched import BatchedFleetEnv
from sb3_dbrm.fleet.envs.cartpole import CartPoleFleetEnv
from sb3_dbrm.fleet.envs.make import BATCHED_ENV_IDS, make_fleet_env, time_step
from sb3_dbrm.fleet.envs.mountain_car import MountainCarFleetEnv
from sb3_dbrm.fleet.envs.noise import NOISE_STREAM, SECOND_SAMPLE_NOISE_STREAM, ActionNoise
from sb3_dbrm.fleet.envs.sync import SyncFleetEnv

__all__ = [
    "BATCHED_ENV_IDS",
    "NOISE_STREAM",
    "SECOND_SAMPLE_NOISE_STREAM",
    "AcrobotFleetEnv",
    "ActionNoise",
    "BatchedFleetEnv",
    "CartPoleFleetEnv",
    "FleetEnv",
    "MountainCarFleetEnv",
    "SyncFleetEnv",
    "make_fleet_env",
    "time_step",
]
