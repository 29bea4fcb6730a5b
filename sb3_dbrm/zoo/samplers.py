"""
Optuna search spaces for DBRM and PNormDBRM (``train -optimize``), and for DQN on the fleet engine.

rl-zoo3's DQN sampler cannot be reused: it samples ``target_update_interval``, which DBRM rejects
(there is no target network), and ``gamma``, which is left out here because the discount is part of
the problem the residual L_D(f; f) is defined on, not of the learner.

Beyond the thesis, two knobs are searched: the residual weight β (``residual_weight``; 1 is the thesis's full
residual gradient, 0 the semi-gradient without a target network, which the factor study found to keep DBRM
exploring), and ``subsample_steps`` as in rl-zoo3's DQN sampler (``gradient_steps = max(train_freq //
subsample_steps, 1)``; 1 keeps the thesis's one update per environment step).
"""

from itertools import pairwise
from typing import Any

import optuna
from torch import nn

NET_ARCHS = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}
ACTIVATION_FNS = {"tanh": nn.Tanh, "relu": nn.ReLU}
# batch sizes 2**4 to 2**8; the thesis's 32 is 2**5
BATCH_SIZE_POW_RANGE = (4, 8)


def convert_dbrm_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn a trial's parameters into constructor keyword arguments (also used by ``--trial-id`` to reload a trial).

    :param sampled_params: the trial's ``params``, as suggested by :func:`sample_dbrm_params` (or
        :func:`sample_pnorm_dbrm_params`, :func:`sample_dqn_params`)
    :return: hyperparameters for DBRM or PNormDBRM (or DQN)
    """
    hyperparams = dict(sampled_params)
    hyperparams["batch_size"] = 2 ** hyperparams.pop("batch_size_pow")
    hyperparams["gradient_steps"] = max(hyperparams["train_freq"] // hyperparams.pop("subsample_steps", 1), 1)
    hyperparams["policy_kwargs"] = {
        "net_arch": NET_ARCHS[hyperparams.pop("net_arch")],
        "activation_fn": ACTIVATION_FNS[hyperparams.pop("activation_fn")],
    }
    return hyperparams


# The parameters every space here samples, with the same ranges (DBRM, PNormDBRM, DSBRM and the fleet's DQN)
SHARED_PARAMS = (
    "learning_rate",
    "batch_size_pow",
    "net_arch",
    "activation_fn",
    "train_freq",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "subsample_steps",
)
# The target network's period for DQN: from 1 (the online network as target) to 10 000 steps, log scale
TARGET_UPDATE_INTERVAL_RANGE = (1, 10_000)


def _suggest_shared(trial: optuna.Trial) -> dict[str, Any]:
    params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 2e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", *BATCH_SIZE_POW_RANGE),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCHS)),
        "activation_fn": trial.suggest_categorical("activation_fn", list(ACTIVATION_FNS)),
        "train_freq": trial.suggest_int("train_freq", 1, 10),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 1.0),
        "exploration_initial_eps": trial.suggest_float("exploration_initial_eps", 0.05, 1.0),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "subsample_steps": trial.suggest_categorical("subsample_steps", [1, 2, 4, 8]),
    }
    trial.set_user_attr("batch_size", 2 ** params["batch_size_pow"])
    return params


def _suggest_dbrm(trial: optuna.Trial) -> dict[str, Any]:
    params = _suggest_shared(trial)
    params["residual_weight"] = trial.suggest_float("residual_weight", 0.0, 1.0)
    return params


def costliest_sample() -> dict[str, Any]:
    """
    The corner of the shared space whose trials cost the most a step: the largest network (tanh, PyTorch's costlier
    activation on a CPU), the largest batch, one update every step (the most any sample makes).

    :return: constructor keyword arguments
    """
    widest = max(NET_ARCHS.values(), key=lambda arch: sum(a * b for a, b in pairwise(arch)) + sum(arch))
    return {
        "policy_kwargs": {"net_arch": widest, "activation_fn": nn.Tanh},
        "batch_size": 2 ** BATCH_SIZE_POW_RANGE[1],
        "train_freq": 1,
        "gradient_steps": 1,
    }


def sample_dbrm_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for DBRM hyperparams: learning rate, batch size, network, train frequency, updates per step,
    exploration and residual weight β.

    :param trial: the Optuna trial
    :param n_actions: size of a continuous action space (unused: DBRM's actions are discrete)
    :param n_envs: number of parallel environments (unused)
    :param additional_args: rl-zoo3's extra sampler arguments (unused)
    :return: hyperparameters for DBRM
    """
    return convert_dbrm_params(_suggest_dbrm(trial))


def sample_pnorm_dbrm_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for PNormDBRM hyperparams: DBRM's, plus the norm's exponent p from 2 (DBRM) to 16.

    :param trial: the Optuna trial
    :param n_actions: size of a continuous action space (unused: the actions are discrete)
    :param n_envs: number of parallel environments (unused)
    :param additional_args: rl-zoo3's extra sampler arguments (unused)
    :return: hyperparameters for PNormDBRM
    """
    params = _suggest_dbrm(trial)
    # The thesis tried p = 6 and p = 10 (Eq. 4.1)
    params["p"] = trial.suggest_float("p", 2.0, 16.0)
    return convert_dbrm_params(params)


def sample_dqn_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for DQN hyperparams on the fleet engine: DBRM's shared space (:data:`SHARED_PARAMS`) and the target
    network's period (``target_update_interval``, :data:`TARGET_UPDATE_INTERVAL_RANGE`, log scale) instead of β.

    rl-zoo3's own DQN sampler, which ``--engine sb3`` keeps, samples other ranges (and γ, the buffer, learning
    starts), so a DBRM study and a DQN study would not search the same space.

    :param trial: the Optuna trial
    :param n_actions: size of a continuous action space (unused: DQN's actions are discrete)
    :param n_envs: number of parallel environments (unused)
    :param additional_args: rl-zoo3's extra sampler arguments (unused)
    :return: hyperparameters for DQN (or Double DQN)
    """
    params = _suggest_shared(trial)
    params["target_update_interval"] = trial.suggest_int("target_update_interval", *TARGET_UPDATE_INTERVAL_RANGE, log=True)
    return convert_dbrm_params(params)
