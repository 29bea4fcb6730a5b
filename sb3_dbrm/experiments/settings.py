"""
A reproduction's settings as its report states them: the analyses' beside the sweeps (the chain MDP, the bias term,
the residuals' drift), the sentences on how runs were evaluated (:func:`settings_text`), and what a factor sweep
changes from the on-policy sweep's runs (:func:`setting_changes`).
"""

import functools
import inspect
import json
from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import torch as th

from sb3_dbrm.experiments.configs import RunConfig, SweepSpec
from sb3_dbrm.experiments.profiles import hyperparameter
from sb3_dbrm.experiments.spec_checks import ALGORITHMS
from sb3_dbrm.reports.sections import steps_text

# The analyses beside the sweeps, as the report states them
CHAIN_UPDATES = 60  # full-batch updates of the chain MDP's tables (thesis Fig. 4.4)
DRIFT_ENV, DRIFT_RESTARTS, DRIFT_HORIZON = "Acrobot-v1", 20, 200  # thesis Fig. B.2: trajectories cut at 200 steps


def drift_run(run: RunConfig) -> bool:
    """Whether the drift analysis reads a run: the DBRM agents of :data:`DRIFT_ENV`, on- and off-policy."""
    return run.env_id == DRIFT_ENV and run.algo == "dbrm"


# The runs of its sweeps that an experiment's section reads, where not all of them: the section is complete, and
# written, once those are done
SECTION_RUNS: dict[str, Callable[[RunConfig], bool]] = {"drift": drift_run}
BIAS_STATES = 100  # states per final model at which the determinism check measures the bias term
# the smoke profile tests the pipeline, not the bias term's precision: fewer states
PROFILE_BIAS_STATES = {"smoke": 10}
BIAS_SAVE_EVERY = 20  # bias terms measured between two writes of bias_terms.csv


@functools.cache
def policy_defaults(algo: str, env_id: str) -> dict[str, Any]:
    """
    The keyword arguments an algorithm's ``MlpPolicy`` is built with when ``policy_kwargs`` leaves them out.

    :param algo: a key of :data:`ALGORITHMS`
    :param env_id: the env (its spaces)
    :return: the policy's constructor parameters (``net_arch``, ``activation_fn``, the Q-head options, ...)
    """
    env = gym.make(env_id)
    try:
        policy_class = ALGORITHMS[algo].policy_aliases["MlpPolicy"]
        with th.random.fork_rng(devices=[]):  # its initial weights draw from torch's generator: leave it as it was
            policy = policy_class(env.observation_space, env.action_space, lambda _: 1e-3)  # type: ignore[call-arg]
    finally:
        env.close()
    return policy._get_constructor_parameters()


def _setting_text(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, type):  # an activation: as the specs name it
        return value.__name__.lower()
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


def _settings(run: RunConfig) -> dict[str, Any]:
    """A run's training settings by name: algorithm, run length, time limit, hyperparameters (dicts' keys one by one)."""
    settings: dict[str, Any] = {
        "algorithm": ALGORITHMS[run.algo].__name__,
        "n_timesteps": run.n_timesteps,
        "max_episode_steps": run.max_episode_steps or gym.spec(run.env_id).max_episode_steps,
    }
    for key, value in run.hyperparams.items():
        if isinstance(value, dict):
            settings.update({f"{key}.{name}": item for name, item in value.items()})
        else:
            settings[key] = value
    return settings


def setting_changes(base: SweepSpec, variant: SweepSpec) -> dict[str, dict[str, list[tuple[str | None, str]]]]:
    """
    What a sweep changes from another's runs (a factor sweep from the thesis settings of the on-policy sweep).

    Each run is compared with the base run of its env and seed and of its algorithm, else of the algorithm it
    subclasses (Double DQN with DQN). A hyperparameter one of them leaves out is its algorithm's default, a policy
    option its policy's default (:func:`policy_defaults`: DBRM's is 64-64 tanh); another key of a dict, or a policy
    option the base's policy does not have (DQN's has no ``dueling``), has no before value.

    :param base: the sweep compared with
    :param variant: the sweep that changes something
    :return: per algorithm of ``variant``, per setting that differs, its distinct ``(before, after)`` values as text
    """
    changes: dict[str, dict[str, list[tuple[str | None, str]]]] = {}
    for run in variant.runs:
        candidates = [other for other in base.runs if (other.env_id, other.seed) == (run.env_id, run.seed)]
        same = [other for other in candidates if other.algo == run.algo]
        parents = [other for other in candidates if issubclass(ALGORITHMS[run.algo], ALGORITHMS[other.algo])]
        if not same + parents:
            continue
        reference = (same + parents)[0]
        before, after = _settings(reference), _settings(run)
        for key in dict.fromkeys([*after, *before]):
            values = []
            for settings, owner in ((before, reference), (after, run)):
                if key in settings:
                    values.append(settings[key])
                elif "." not in key and key in inspect.signature(ALGORITHMS[owner.algo]).parameters:
                    values.append(hyperparameter(owner, key))
                elif key.startswith("policy_kwargs."):  # the policy's own default, if it has the option
                    values.append(policy_defaults(owner.algo, owner.env_id).get(key.split(".", 1)[1]))
                else:
                    values.append(None)
            old, new = (_setting_text(value) for value in values)
            if old != new and new is not None:
                pairs = changes.setdefault(run.algo, {}).setdefault(key, [])
                if (old, new) not in pairs:
                    pairs.append((old, new))
        changes.setdefault(run.algo, {})
    return changes


def _choices(values: Iterable[Any]) -> str:
    """The distinct values, in order, as text: ``100`` or ``3 or 100``."""
    return " or ".join(dict.fromkeys(str(value) for value in values))


def settings_text(specs: Iterable[SweepSpec]) -> str:
    """
    The report's sentences on how runs were evaluated and their losses averaged, from the specs that ran.

    :param specs: the sweeps reported
    :return: the sentences (empty without runs)
    """
    runs = [run for spec in specs for run in spec.runs]
    if not runs:
        return ""
    windows = _choices(f"1/{run.n_evals - 1}" if run.n_evals > 2 else "all" for run in runs)
    caps = _choices(
        "uncapped" if run.eval_max_episode_steps is None else f"capped at {steps_text(run.eval_max_episode_steps)} steps"
        for run in runs
    )
    return (
        "losses are the means of the logged `train/loss` and `train/bellman_residual` between consecutive evaluations\n"
        f"(a window of {windows} of the run, where the thesis smoothed over 6 250 updates). Evaluation: "
        f"{_choices(run.eval_episodes for run in runs)} episodes\nat ε = {_choices(f'{run.eval_epsilon:g}' for run in runs)}, "
        f"undiscounted, {caps}, {_choices(run.n_evals for run in runs)} times per run (see the specs)."
    )
