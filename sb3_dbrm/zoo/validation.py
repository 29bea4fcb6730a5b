"""
Checks of a hyperparameter entry against the algorithm's constructor, run before anything trains or is written.

An entry (a YAML file's entry for one env id, with ``-params`` merged in) may hold the constructor's
parameters and the keys rl-zoo3's ``ExperimentManager`` consumes itself (:data:`ZOO_KEYS`). Values are
checked against the constructor's annotations where those are simple (numbers, strings, booleans,
tuples, dicts, classes, callables, unions of these); anything more complex is left to the constructor.
"""

import collections.abc
import difflib
import inspect
import math
import types
import typing
from typing import Any

import gymnasium as gym
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_dbrm.common import checks
from sb3_dbrm.common.checks import check_dqn_params


class ZooConfigError(ValueError):
    """A command line or hyperparameter entry the zoo command refuses, before it starts anything."""


# Keys that rl-zoo3's ExperimentManager consumes itself, with the values it takes; they never reach the constructor
ZOO_KEYS: dict[str, Any] = {
    "n_timesteps": float,
    "n_envs": int,
    "normalize": bool | str | dict,
    "env_wrapper": str | list | dict | None,
    "vec_env_wrapper": str | list | dict | None,
    "callback": str | list | dict | None,
    "frame_stack": int,
    "env_kwargs": dict,
    "monitor_kwargs": dict | str,
    "noise_type": str,
    "noise_std": float,
}

# The ranges of those that are numbers
ZOO_RANGES: dict[str, Any] = {
    "n_timesteps": lambda name, value: checks.real(name, value, 1.0, math.inf, high_open=True),
    "n_envs": lambda name, value: checks.integer(name, value, minimum=1),
    "frame_stack": lambda name, value: checks.integer(name, value, minimum=1),
    "noise_std": lambda name, value: checks.real(name, value, 0.0, math.inf, high_open=True),
}

# Constructor parameters that the zoo command sets from its own flags
MANAGED_PARAMS = {
    "env": "the --env flag",
    "seed": "the --seed flag",
    "device": "the --device flag",
    "verbose": "the --verbose flag",
    "tensorboard_log": "the -tb flag",
    "_init_setup_model": "the zoo command",
}

# Values rl-zoo3 converts before the constructor sees them: checked after that conversion
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")
CONVERTED_KEYS = (*SCHEDULE_KEYS, "policy", "policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs", "train_freq")


def constructor_params(algo_class: type[BaseAlgorithm]) -> dict[str, inspect.Parameter]:
    """
    The parameters a hyperparameter entry may set, with their annotations.

    :param algo_class: the algorithm
    :return: its constructor's parameters, less ``self`` and those the zoo command sets itself
    """
    parameters = inspect.signature(algo_class.__init__).parameters
    return {name: param for name, param in parameters.items() if name != "self" and name not in MANAGED_PARAMS}


def type_name(annotation: Any) -> str:
    """
    A readable name for an annotation, for error messages.

    :param annotation: a type or typing construct
    :return: e.g. ``int``, ``float | Callable[[float], float]``
    """
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return " | ".join(type_name(arg) for arg in typing.get_args(annotation))
    if annotation is type(None):
        return "None"
    if isinstance(annotation, type) and not typing.get_args(annotation):
        return annotation.__name__
    return str(annotation).replace("typing.", "").replace("collections.abc.", "")


def accepts(annotation: Any, value: Any) -> bool:
    """
    Whether a value fits an annotation, as far as a simple check can tell.

    :param annotation: the parameter's annotation
    :param value: the value given
    :return: ``False`` only where the value surely does not fit; ``True`` for annotations too complex to check
    """
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is Any or annotation is inspect.Parameter.empty:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(accepts(arg, value) for arg in args)
    if annotation is type(None):
        return value is None
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is type:
        base = args[0] if args else object
        return isinstance(value, type) and (not isinstance(base, type) or issubclass(value, base))
    if annotation is collections.abc.Callable or origin is collections.abc.Callable:
        return callable(value)
    if origin is typing.Literal:
        return value in args
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if not args or args[-1] is Ellipsis:
            return all(accepts(args[0], item) for item in value) if args else True
        return len(value) == len(args) and all(accepts(arg, item) for arg, item in zip(args, value, strict=True))
    if origin is not None:
        # list[...], dict[...]: the container only
        return not isinstance(origin, type) or isinstance(value, origin)
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True


def _type_error(where: str, key: str, value: Any, annotation: Any) -> ZooConfigError:
    message = f"{where}: {key}={value!r} is a {type(value).__name__}, but {key} takes {type_name(annotation)}"
    if isinstance(value, str) and _is_number(value) and accepts(annotation, 1.0):
        message += f" (YAML reads a number without a dot, like 5e-4, as a string: write !!float {value})"
    return ZooConfigError(message)


def check_entry(
    algo: str,
    algo_class: type[BaseAlgorithm],
    hyperparams: dict[str, Any],
    where: str,
    n_timesteps_given: bool = False,
) -> None:
    """
    Check a hyperparameter entry as read from its file: keys, required keys, and the types of the values
    that rl-zoo3 passes on to the constructor unchanged.

    :param algo: the algorithm's name in rl-zoo3
    :param algo_class: the algorithm
    :param hyperparams: the entry, with ``-params`` merged in
    :param where: where the entry comes from, for error messages
    :param n_timesteps_given: whether ``-n`` sets the run length (else the entry must)
    :raises ZooConfigError: naming the key, the value and what is allowed
    """
    params = constructor_params(algo_class)
    allowed = sorted({*params, *ZOO_KEYS})
    for key, value in hyperparams.items():
        if key in MANAGED_PARAMS:
            raise ZooConfigError(f"{where}: {key} is set by {MANAGED_PARAMS[key]}, not by a hyperparameter entry")
        if key not in params and key not in ZOO_KEYS:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ZooConfigError(f"{where}: unknown hyperparameter {key!r}{hint} for {algo}; allowed: {', '.join(allowed)}")
        if key in ZOO_KEYS:
            annotation = ZOO_KEYS[key]
        elif key in params and key not in CONVERTED_KEYS:
            annotation = params[key].annotation
        else:
            continue
        if not accepts(annotation, value):
            raise _type_error(where, key, value, annotation)

        if key in ZOO_RANGES:
            try:
                ZOO_RANGES[key](key, value)
            except ValueError as error:
                raise ZooConfigError(f"{where}: {error}") from None

    required = [name for name, param in params.items() if param.default is inspect.Parameter.empty]
    missing = [name for name in required if name not in hyperparams]
    if missing:
        raise ZooConfigError(f"{where}: missing {', '.join(missing)}")
    if "n_timesteps" not in hyperparams and not n_timesteps_given:
        raise ZooConfigError(f"{where}: missing n_timesteps (give it in the entry or with -n)")

    for key in SCHEDULE_KEYS:
        value = hyperparams.get(key)
        if isinstance(value, str) and not _is_linear_schedule(value):
            raise ZooConfigError(
                f"{where}: {key}={value!r} is neither a number nor a linear schedule 'lin_<initial value>'"
                + (f" (YAML reads a number without a dot as a string: write !!float {value})" if _is_number(value) else "")
            )

    policy = hyperparams.get("policy")
    aliases = sorted(getattr(algo_class, "policy_aliases", {}))
    if isinstance(policy, str) and "." not in policy and aliases and policy not in aliases:
        raise ZooConfigError(
            f"{where}: unknown policy {policy!r} for {algo}; one of {', '.join(aliases)} or a class's dotted path"
        )


def check_constructor_args(algo: str, algo_class: type[BaseAlgorithm], hyperparams: dict[str, Any], where: str) -> None:
    """
    Check the hyperparameters as rl-zoo3 will pass them to the constructor (schedules built, strings evaluated).

    For DQN and its subclasses (DBRM, PNormDBRM) the constructor also runs, without an env and
    without building the networks, so that its own checks (DBRM's ``tau`` and
    ``target_update_interval``, PNormDBRM's ``p``) speak before anything is written.

    :param algo: the algorithm's name in rl-zoo3
    :param algo_class: the algorithm
    :param hyperparams: keyword arguments for the constructor
    :param where: where the entry comes from, for error messages
    :raises ZooConfigError: naming the key, the value and what is allowed, or the constructor's message
    """
    params = constructor_params(algo_class)
    for key in CONVERTED_KEYS:
        if key in hyperparams and key in params and not accepts(params[key].annotation, hyperparams[key]):
            raise _type_error(where, key, hyperparams[key], params[key].annotation)
    if issubclass(algo_class, DQN):
        kwargs = {key: value for key, value in hyperparams.items() if key not in ZOO_KEYS}
        try:
            # the rules DBRM's constructor applies, for DQN too (which would take gamma=2)
            check_dqn_params(kwargs)
            # SB3 builds an algorithm without an env (its own load() does), though its annotation of env says otherwise
            algo_class(env=None, verbose=0, _init_setup_model=False, **kwargs)  # type: ignore[arg-type]
        except (ValueError, TypeError, AssertionError) as error:
            raise ZooConfigError(f"{where}: {algo} rejects these hyperparameters: {error}") from error


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_linear_schedule(text: str) -> bool:
    # rl-zoo3 reads "lin_0.001" as a schedule from 0.001 to 0
    parts = text.split("_")
    return len(parts) == 2 and _is_number(parts[1])


# Flags of rl-zoo3's train (ExperimentManager attributes) with the smallest value each takes, and values that mean "unset"
FLAG_MINIMUMS: dict[str, tuple[str, int, tuple[int, ...]]] = {
    "n_timesteps": ("-n/--n-timesteps", 1, (-1, 0)),  # -1 (train's default) and 0 (the manager's): the entry's n_timesteps
    "n_eval_episodes": ("--eval-episodes", 1, ()),
    "n_eval_envs": ("--n-eval-envs", 1, ()),
    "n_trials": ("--n-trials", 1, ()),
    "max_total_trials": ("--max-total-trials", 1, ()),
    "n_jobs": ("--n-jobs", 1, ()),
    "n_startup_trials": ("--n-startup-trials", 0, ()),
    "n_evaluations": ("--n-evaluations", 1, ()),
}


def check_flags(values: dict[str, Any]) -> None:
    """
    Refuse flags of rl-zoo3's ``train`` whose values it would ignore or trip on later (``-n -5`` is ignored by it).

    :param values: attribute name (see :data:`FLAG_MINIMUMS`) -> value; ``None`` is unset
    :raises ZooConfigError: naming the flag, the value and what is allowed
    """
    for name, value in values.items():
        flag, minimum, unset = FLAG_MINIMUMS[name]
        if value is None or value in unset:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            raise ZooConfigError(f"{flag} must be an integer >= {minimum} (got {value!r})")


def check_env_kwargs(env_id: str, env_kwargs: dict[str, Any], where: str) -> None:
    """
    Make the env once with its keyword arguments, so that one it does not take is refused before anything is written.

    :param env_id: the env id
    :param env_kwargs: its keyword arguments
    :param where: the flag or entry they come from, for the message
    :raises ZooConfigError: naming the env, the arguments and the env's complaint
    """
    try:
        gym.make(env_id, **env_kwargs).close()
    except Exception as error:
        raise ZooConfigError(f"{where}: {env_id} does not take {env_kwargs}: {type(error).__name__}: {error}") from None
