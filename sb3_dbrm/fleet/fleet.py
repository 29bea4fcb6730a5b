"""
K independent agents trained in lockstep in one process: each member is its SB3 algorithm, computed together.

At the thesis's settings an SB3 step costs about a millisecond, almost all of it per-operation overhead; a
fleet pays that overhead once for K members. Member k is exactly ``DQN`` / ``DoubleDQN`` / ``DBRM`` /
``PNormDBRM`` / ``DSBRM`` with the same hyperparameters (``tests/test_fleet.py`` and
``tests/test_fleet_dsbrm.py`` hold each update against the SB3 class's ``train()``): its own
seed, network initialization (SB3's, from ``th.manual_seed(seed)``), replay buffer, minibatch stream,
ε-greedy draws, gradient clipping by its own norm, Adam state and environment (and DSBRM's second samples, with
their own noise). What it shares with the others
is the clock: all members step, learn and are evaluated at the same timesteps.
"""

from sb3_dbrm.fleet.export import FleetExport
from sb3_dbrm.fleet.resume import CHECKPOINT_FILE, CHECKPOINT_VERSION
from sb3_dbrm.fleet.settings import (
    ALGORITHMS,
    DQN_RESIDUAL_EVERY,
    HEAD_KWARGS,
    Q_LEARNING,
    SUPPORTED_HYPERPARAMS,
    VARY_KEYS,
    make_member_env,
)


class Fleet(FleetExport):
    """
    K members of one algorithm on one environment, trained in lockstep: ``len(seeds)`` seeds of each variant.

    ``vary`` gives per-member values of :data:`VARY_KEYS` as lists of one length V (zipped: variant i takes
    the i-th value of every list); the fleet has V × len(seeds) members, variant-major (member
    ``i * len(seeds) + j`` is variant i with seed ``seeds[j]``). Hyperparameters are the SB3 class's keyword
    arguments, the thesis's settings (:mod:`sb3_dbrm.common.thesis`) where not given.

    Not supported (refused): learning-rate schedules, ``train_freq`` in episodes (members' episodes end at
    different steps), n-step returns, ``optimize_memory_usage``, custom replay buffers, optimizers other
    than Adam, non-flat observations, non-Discrete actions. Only DQN's target network uses ``tau``.

    DSBRM draws each transition's second sample at every step, for every member, from the state before the
    step and the commanded action, with its own noise (:meth:`~sb3_dbrm.fleet.envs.BatchedFleetEnv.sample_next`
    and :meth:`~sb3_dbrm.fleet.envs.BatchedFleetEnv.second_sample_noise`: the draws of DSBRM's env stack),
    so it needs a batched env (:data:`~sb3_dbrm.fleet.envs.BATCHED_ENV_IDS`) and trains online only.

    :param algo: ``"dqn"``, ``"double_dqn"``, ``"dbrm"``, ``"pnorm_dbrm"`` or ``"dsbrm"``
    :param env: a registered env id (CartPole-v1, Acrobot-v1, MountainCar-v0 and their ``sb3_dbrm/Noisy*``
        versions step as numpy batches; any other id steps K gymnasium envs in a loop)
    :param seeds: the seeds of each variant
    :param vary: per-variant values of ``noise_level``, ``p``, ``residual_weight``, ``learning_rate``
    :param noise_level: action noise of every member (unless varied)
    :param names: one name per member (TensorBoard folders, saved files); default ``member000``, ...
    :param device: ``"cpu"``, ``"cuda"`` or ``"auto"``
    :param max_episode_steps: the training episodes' time limit, replacing the env's registered one (``None``
        keeps it); evaluation episodes have their own cap (:class:`~sb3_dbrm.fleet.evaluation.FleetEvaluation`)
    :param backprop: compute the gradient by hand (:mod:`sb3_dbrm.fleet.backprop`) where the architecture
        allows (tanh or ReLU MLPs): the same gradient as autograd, which ``False`` uses, with less overhead
    :param best_checkpoint_freq: each member restores its best checkpoint at the end of an online run, checked every
        this many steps (Baselines deepq's ``checkpoint_freq``, as :class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`);
        ``None``: no restore
    :param hyperparams: the SB3 class's keyword arguments, on top of the thesis's settings
        (:data:`~sb3_dbrm.common.thesis.THESIS_HYPERPARAMS`, Q-learning's ``THESIS_DQN_HYPERPARAMS``), not of the
        class defaults: a key left out is the thesis's, as in the reproduction's specs
    """


__all__ = [
    "ALGORITHMS",
    "CHECKPOINT_FILE",
    "CHECKPOINT_VERSION",
    "DQN_RESIDUAL_EVERY",
    "HEAD_KWARGS",
    "Q_LEARNING",
    "SUPPORTED_HYPERPARAMS",
    "VARY_KEYS",
    "Fleet",
    "make_member_env",
]
