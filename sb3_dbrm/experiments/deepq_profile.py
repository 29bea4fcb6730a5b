"""
The ``deepq`` profiles' specs: each shipped spec with OpenAI Baselines ``deepq.learn``'s settings
(:mod:`sb3_dbrm.common.deepq`; ``docs/deepq.md`` cites each).

Every algorithm's hyperparameters get deepq's (its ε schedule, its network, time-limit ends stored as terminal, the
gradient clipping), the Q-learning arm is Double DQN (deepq's ``double_q=True``) in the grid and as the datasets'
collector, and every online run, and every collector while it learns, restores its best checkpoint at the end
(deepq's ``checkpoint_freq``). Three factor sweeps of the factor study vary what deepq already does (its ε schedule,
its head, timeouts terminal); under deepq they take that one thing away instead, back to the thesis's text (or SB3's
default), so that each factor sweep still differs from the on-policy runs in one thing.
"""

import copy
from typing import Any

from sb3_dbrm.common.deepq import DEEPQ_CHANGES, DEEPQ_CHECKPOINT_FREQ, DEEPQ_POLICY_KWARGS, DEEPQ_Q_LEARNING
from sb3_dbrm.common.heads import BASELINES_Q_HEAD
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS


def spec_value(value: Any) -> Any:
    """A keyword argument as a spec writes it: an activation class by its name (``nn.Tanh`` is ``tanh``)."""
    if isinstance(value, type):
        return value.__name__.lower()
    if isinstance(value, dict):
        return {key: spec_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [spec_value(item) for item in value]
    return value


# deepq's changes to the thesis's settings, as the specs write them
SPEC_CHANGES: dict[str, Any] = spec_value(DEEPQ_CHANGES)
# the factor sweeps (keys of profiles.SPEC_FILES) whose factor deepq has: what each sets back instead
LEAVE_ONE_OUT: dict[str, dict[str, Any]] = {
    # the thesis's text: ε from 0.1 to 0.02 over the whole run
    "exploration": {
        key: THESIS_HYPERPARAMS[key] for key in ("exploration_fraction", "exploration_initial_eps", "exploration_final_eps")
    },
    # deepq's trunk (64-64 tanh, orthogonal) with SB3's single linear layer to the Q-values
    "deepq_head": {
        "policy_kwargs": spec_value({key: value for key, value in DEEPQ_POLICY_KWARGS.items() if key not in BASELINES_Q_HEAD})
    },
    # time-limit ends bootstrapped (SB3's default) rather than terminal
    "timeouts": {"replay_buffer_kwargs": {"handle_timeout_termination": True}},
}
# the factor of each factor sweep (by its spec's name) under deepq, for the factor study's report
FACTOR_LABELS = {
    "factors_time_limit": "H1 (time limit)",
    "factors_exploration": "H2 (thesis's ε schedule)",
    "factors_deepq_head": "H3 (no deepq head)",
    "factors_residual_weight": "β",
    "factors_timeouts": "timeouts bootstrapped",
}
BASE_LABEL = "deepq settings"


def _algo(algo: str) -> str:
    return DEEPQ_Q_LEARNING if algo == "dqn" else algo


def _hyperparams(by_algo: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """Each algorithm's hyperparameters with deepq's changes (and ``extra``), DQN's given to Double DQN."""
    changed: dict[str, Any] = {}
    for algo, hyperparams in by_algo.items():
        merged = {**changed.get(_algo(algo), {}), **(hyperparams or {}), **copy.deepcopy(SPEC_CHANGES), **extra}
        changed[_algo(algo)] = merged
    return changed


def deepq_spec(raw: dict[str, Any], sweep: str) -> dict[str, Any]:
    """
    A shipped spec (resized by a profile) with deepq's settings.

    :param raw: the spec, as read from its YAML file
    :param sweep: its key in :data:`~sb3_dbrm.experiments.profiles.SPEC_FILES`
    :return: a new spec
    """
    raw = copy.deepcopy(raw)
    extra = copy.deepcopy(LEAVE_ONE_OUT.get(sweep, {}))
    grid = raw.get("grid") or {}
    if "algo" in grid:
        algos = grid["algo"] if isinstance(grid["algo"], list) else [grid["algo"]]
        grid["algo"] = list(dict.fromkeys(_algo(algo) for algo in algos))
    raw["hyperparams"] = _hyperparams(raw.get("hyperparams") or {}, extra)
    for algo in grid.get("algo", []):  # an algorithm the spec gives no hyperparameters gets deepq's too
        raw["hyperparams"].setdefault(algo, {**copy.deepcopy(SPEC_CHANGES), **extra})
    if raw.get("mode", "online") == "online":
        raw["best_checkpoint_freq"] = DEEPQ_CHECKPOINT_FREQ
    dataset = raw.get("dataset")
    if dataset is not None:
        dataset["algo"] = _algo(dataset.get("algo", "dqn"))
        if dataset.get("hyperparams") is not None:
            dataset["hyperparams"] = {**dataset["hyperparams"], **copy.deepcopy(SPEC_CHANGES)}
        dataset["best_checkpoint_freq"] = DEEPQ_CHECKPOINT_FREQ
    return raw
