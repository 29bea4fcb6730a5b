"""Off-policy training from a fixed dataset (thesis Section 4.3): gradient steps only, no environment interaction."""

import os
import time
from collections import deque
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import configure_logger, polyak_update

from sb3_dbrm.callbacks import BellmanResidualCallback
from sb3_dbrm.dbrm import DBRM
from sb3_dbrm.offline.dataset import TransitionDataset, to_replay_buffer

SelfDQN = TypeVar("SelfDQN", bound=DQN)


def _has_residual_callback(callback: BaseCallback) -> bool:
    if isinstance(callback, BellmanResidualCallback):
        return True
    return isinstance(callback, CallbackList) and any(_has_residual_callback(child) for child in callback.callbacks)


def train_offline(
    model: SelfDQN,
    dataset: TransitionDataset | str | os.PathLike,
    gradient_steps: int,
    callback: MaybeCallback | Sequence[BaseCallback] = None,
    log_interval: int = 1_000,
    tb_log_name: str | None = None,
    progress_bar: bool = False,
) -> SelfDQN:
    """
    Train a DQN-family model (DQN, DBRM, PNormDBRM) on a fixed dataset, never stepping its environment.

    The dataset becomes the model's replay buffer (sized to it); each iteration is one gradient step on a
    minibatch of ``model.batch_size`` sampled from it, ``model.train(1)``. In this mode a "timestep" is a
    gradient step: ``model.num_timesteps`` counts them, and callbacks (``ThesisEvalCallback``,
    ``CheckpointCallback``, ...) are called once per gradient step and read their frequencies in gradient
    steps, as they would read environment steps in ``learn()`` with ``train_freq=1``. Learning-rate schedules
    run over ``gradient_steps``.

    DQN's target network is updated every ``model.target_update_interval`` gradient steps (polyak with
    ``model.tau``), as ``learn()`` does every ``target_update_interval`` environment steps. ``learning_starts``
    plays no role (the data is all there) and the exploration rate is not used.

    Logging: every ``log_interval`` gradient steps (and at the end), the same scalars for the three
    algorithms: ``train/loss`` (mean over the interval: DQN's Huber loss, DBRM's residual objective),
    ``train/bellman_residual`` and ``train/q_mean`` (mean δ² with the online network on both sides, and
    mean Q(s, a); for DQN from a :class:`~sb3_dbrm.callbacks.BellmanResidualCallback` added unless one is
    passed), ``train/n_updates``, ``train/learning_rate``, to the model's logger (TensorBoard when the model
    has a ``tensorboard_log``).

    :param model: the model; its environment only gave its spaces, it is not stepped nor reset
    :param dataset: a :class:`~sb3_dbrm.offline.TransitionDataset` or the path of a saved one; its spaces
        must match the model's
    :param gradient_steps: number of gradient steps
    :param callback: callback(s) called after every gradient step
    :param log_interval: gradient steps between log dumps
    :param tb_log_name: name of the TensorBoard run (default: ``<Algorithm>_offline``)
    :param progress_bar: display a progress bar over the gradient steps
    :return: the trained model
    """
    if not isinstance(model, DQN):
        raise TypeError(f"train_offline needs a DQN-family model (DQN, DBRM, PNormDBRM), got {type(model).__name__}")
    if gradient_steps < 1:
        raise ValueError(f"`gradient_steps` must be >= 1 (got {gradient_steps})")
    if log_interval < 1:
        raise ValueError(f"`log_interval` must be >= 1 (got {log_interval})")
    if not isinstance(dataset, TransitionDataset):
        dataset = TransitionDataset.load(dataset)
    model.replay_buffer = to_replay_buffer(model, dataset)  # checks the spaces
    has_target = not isinstance(model, DBRM)

    # What learn()'s _setup_learn does, without touching the environment
    model.start_time = time.time_ns()
    model.num_timesteps = 0
    model._num_timesteps_at_start = 0
    model._total_timesteps = gradient_steps
    model._episode_num = 0
    model.ep_info_buffer = deque(maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(maxlen=model._stats_window_size)
    if not model._custom_logger:
        model._logger = configure_logger(
            model.verbose, model.tensorboard_log, tb_log_name or f"{type(model).__name__}_offline"
        )
    given = [] if callback is None else list(callback) if isinstance(callback, Sequence) else [callback]
    # a plain function is one callback, as SB3's learn() takes it
    callbacks = [child if isinstance(child, BaseCallback) else ConvertCallback(child) for child in given]
    if has_target and not any(_has_residual_callback(child) for child in callbacks):
        callbacks.append(BellmanResidualCallback())
    total_timesteps = gradient_steps  # read by SB3's progress bar
    callback = model._init_callback(callbacks, progress_bar)
    # No warm-up: the data is all there (BellmanResidualCallback waits for learning_starts)
    learning_starts, model.learning_starts = model.learning_starts, 0
    try:
        callback.on_training_start(locals(), globals())
        losses: list[float] = []
        for _ in range(total_timesteps):
            model._update_current_progress_remaining(model.num_timesteps, total_timesteps)
            model.train(gradient_steps=1, batch_size=model.batch_size)
            model.num_timesteps += 1
            if has_target:
                # DQN records each call's loss: take it out (else an evaluation's dump would write this one
                # step's value) and log the interval's mean in _dump_logs
                losses.append(float(model.logger.name_to_value.pop("train/loss")))
                model.logger.name_to_excluded.pop("train/loss", None)
                if model.num_timesteps % model.target_update_interval == 0:
                    polyak_update(model.q_net.parameters(), model.q_net_target.parameters(), model.tau)
                    polyak_update(model.batch_norm_stats, model.batch_norm_stats_target, 1.0)
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if model.num_timesteps % log_interval == 0:
                _dump_logs(model, losses)
        if model.num_timesteps % log_interval != 0:
            _dump_logs(model, losses)
        callback.on_training_end()
    finally:
        model.learning_starts = learning_starts
    return model


def _dump_logs(model: DQN, losses: list[float]) -> None:
    """Record the interval's training statistics under the same names for every algorithm, and dump them."""
    if isinstance(model, DBRM):
        model.record_train_stats()  # train/loss, train/bellman_residual, train/q_mean, train/n_updates
    else:
        if losses:
            model.logger.record("train/loss", float(np.mean(losses)))
        model.logger.record("train/n_updates", model._n_updates)
    losses.clear()
    time_elapsed = max((time.time_ns() - model.start_time) / 1e9, 1e-9)
    model.logger.record("time/gradient_steps_per_second", int(model.num_timesteps / time_elapsed))
    model.logger.dump(step=model.num_timesteps)
