"""
The algorithms a spec may name (:data:`ALGORITHMS`) and the checks of a spec's values: numbers, mappings, environments
and each algorithm's hyperparameters, raising :class:`SpecError` with the key and what it allows.
"""

import collections.abc
import difflib
import inspect
import math
import types
import typing
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3 import DQN
from torch import nn

from sb3_dbrm import DBRM, DSBRM, DoubleDQN, PNormDBRM  # importing sb3_dbrm registers its environments
from sb3_dbrm.common.checks import check_dqn_params
from sb3_dbrm.common.heads import HEAD_INITS, NETWORK_OPTIONS, TRUNK_INITS

ALGORITHMS: dict[str, type[DQN]] = {
    "dqn": DQN,
    "dbrm": DBRM,
    "pnorm_dbrm": PNormDBRM,
    "dsbrm": DSBRM,
    "double_dqn": DoubleDQN,
}
# policy_kwargs of the Q-head (sb3_dbrm.common.heads): SB3's DQN takes them through QHeadPolicy, which the SB3
# engine then builds; the other algorithms' MlpPolicy takes them itself
HEAD_KWARGS = NETWORK_OPTIONS
# Set by the runner for every run, not by the spec
RESERVED_HYPERPARAMS = ("self", "env", "seed", "tensorboard_log", "verbose", "_init_setup_model")


class SpecError(ValueError):
    """A spec that cannot run: the message names the key and what it allows."""


def is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def positive_int(value: Any, key: str, minimum: int = 1) -> int:
    if not is_int(value) or value < minimum:
        raise SpecError(f"{key}: expected an integer >= {minimum}, got {value!r}")
    return value


def probability(value: Any, key: str) -> float:
    if not _is_number(value) or not 0.0 <= value <= 1.0:
        raise SpecError(f"{key}: expected a number in [0, 1], got {value!r}")
    return float(value)


def as_mapping(value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SpecError(f"{key}: expected a mapping, got {value!r}")
    return value


def check_keys(mapping: dict[str, Any], allowed: collections.abc.Iterable[str], key: str) -> None:
    allowed = list(allowed)
    for name in mapping:
        if name not in allowed:
            raise SpecError(f"{key}: unknown key {name!r}; allowed keys: {', '.join(allowed)}")


def _matches(value: Any, annotation: Any) -> bool:
    """Whether a YAML value fits a parameter's annotation; unknown annotation kinds accept anything."""
    if annotation is inspect.Parameter.empty or annotation is Any or isinstance(annotation, (str, typing.ForwardRef)):
        return True
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, arm) for arm in typing.get_args(annotation))
    if annotation is None or annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is int:
        return is_int(value)
    if annotation is float:
        return _is_number(value)
    if annotation is str:
        return isinstance(value, str)
    if origin in (tuple, list):
        args = [arg for arg in typing.get_args(annotation) if arg is not Ellipsis]
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and Ellipsis not in typing.get_args(annotation):
            return len(value) == len(args) and all(_matches(item, arg) for item, arg in zip(value, args, strict=True))
        return not args or all(_matches(item, args[0]) for item in value)
    if origin is dict or annotation is dict:
        return isinstance(value, dict)
    if origin is type or origin is collections.abc.Callable:
        return False  # a class or a function cannot come from YAML
    if isinstance(annotation, type):
        return isinstance(value, annotation)
    return True


def activation_from_name(name: str) -> type[nn.Module]:
    """
    ``torch.nn`` activation class from its name: ``tanh``, ``Tanh`` or ``nn.Tanh``.

    :param name: the name
    :return: the class
    """
    wanted = name.removeprefix("nn.").lower()
    for attribute in dir(nn.modules.activation):
        candidate = getattr(nn.modules.activation, attribute)
        if isinstance(candidate, type) and issubclass(candidate, nn.Module) and attribute.lower() == wanted:
            return candidate
    raise KeyError(name)


def _check_activation(value: Any, key: str) -> None:
    try:
        activation_from_name(str(value))
    except KeyError:
        names = sorted(name for name in nn.modules.activation.__all__)
        raise SpecError(f"{key}: unknown activation {value!r}; allowed values: {', '.join(names)}") from None


def _check_widths(value: Any, key: str) -> None:
    if not isinstance(value, list) or not all(is_int(width) and width > 0 for width in value):
        raise SpecError(f"{key}: expected a list of positive integers, got {value!r}")


def _check_policy_kwargs(algo: str, hyperparams: dict[str, Any], key: str) -> None:
    value = as_mapping(hyperparams["policy_kwargs"], key)
    for name in ("net_arch", "head_net_arch"):
        if name in value:
            _check_widths(value[name], f"{key}.{name}")
    for name in ("activation_fn", "head_activation_fn"):
        if name in value:
            _check_activation(value[name], f"{key}.{name}")
    if "dueling" in value and not isinstance(value["dueling"], bool):
        raise SpecError(f"{key}.dueling: expected true or false, got {value['dueling']!r}")
    if "head_init" in value and value["head_init"] not in HEAD_INITS:
        allowed = ", ".join(HEAD_INITS)
        raise SpecError(f"{key}.head_init: unknown initialization {value['head_init']!r}; allowed values: {allowed}")
    if "trunk_init" in value and value["trunk_init"] not in TRUNK_INITS:
        allowed = ", ".join(TRUNK_INITS)
        raise SpecError(f"{key}.trunk_init: unknown initialization {value['trunk_init']!r}; allowed values: {allowed}")
    head = [name for name in HEAD_KWARGS if name in value]
    if algo == "dqn" and head and hyperparams.get("policy", "MlpPolicy") != "MlpPolicy":
        raise SpecError(
            f"{key}.{head[0]}: for dqn the Q-head options need policy MlpPolicy (the runner builds QHeadPolicy),"
            f" got policy {hyperparams['policy']!r}"
        )


def check_hyperparams(algo: str, hyperparams: Any, key: str) -> dict[str, Any]:
    hyperparams = dict(as_mapping(hyperparams, key))
    parameters = inspect.signature(ALGORITHMS[algo].__init__).parameters
    allowed = [name for name in parameters if name not in RESERVED_HYPERPARAMS]
    for name, value in hyperparams.items():
        if name not in allowed:
            raise SpecError(f"{key}: unknown hyperparameter {name!r} for {algo}; allowed keys: {', '.join(allowed)}")
        if name == "policy_kwargs":
            _check_policy_kwargs(algo, hyperparams, f"{key}.policy_kwargs")
        elif name == "policy":
            if not isinstance(value, str):
                raise SpecError(f"{key}.policy: expected a policy name such as MlpPolicy, got {value!r}")
        elif not _matches(value, parameters[name].annotation):
            annotation = parameters[name].annotation
            expected = getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")
            raise SpecError(f"{key}.{name}: expected {expected}, got {value!r} ({type(value).__name__})")
    _check_values(algo, hyperparams, key)
    return hyperparams


def _check_values(algo: str, hyperparams: dict[str, Any], key: str) -> None:
    """The values' ranges, by the rules the constructors apply (DQN's too), and the constructor's own checks."""
    kwargs = dict(hyperparams)
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    try:
        check_dqn_params(kwargs)
        # without an env nor networks: only the constructor's checks run (DBRM's tau, PNormDBRM's p, ...)
        # (SB3 builds an algorithm without an env, as its own load() does, though its annotation of env says otherwise)
        ALGORITHMS[algo](kwargs.pop("policy", "MlpPolicy"), env=None, verbose=0, _init_setup_model=False, **kwargs)  # type: ignore[arg-type]
    except (ValueError, TypeError, AssertionError) as error:
        raise SpecError(f"{key}: {error}") from None


def check_env(env_id: Any, key: str) -> str:
    if not isinstance(env_id, str):
        raise SpecError(f"{key}: expected an environment id (a string), got {env_id!r}")
    registered = sorted(gym.envs.registry)
    if env_id not in gym.envs.registry:
        close = difflib.get_close_matches(env_id, registered, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise SpecError(f"{key}: unknown environment {env_id!r}{hint}; allowed values: {', '.join(registered)}")
    try:
        env = gym.make(env_id)
    except Exception as error:
        raise SpecError(f"{key}: cannot make {env_id!r}: {error}") from None
    try:
        if not isinstance(env.action_space, spaces.Discrete):
            raise SpecError(
                f"{key}: {env_id} has action space {env.action_space}; DQN-family algorithms need Discrete actions"
            )
    finally:
        env.close()
    return env_id


def check_noise_wrapper() -> None:
    try:
        from sb3_dbrm.wrappers import RandomActionWrapper  # noqa: F401
    except ImportError:
        raise SpecError(
            "grid.noise_level: levels > 0 need sb3_dbrm.wrappers.RandomActionWrapper, which this installation lacks"
        ) from None


def grid_values(grid: dict[str, Any], key: str) -> list[Any]:
    values = grid[key]
    if not isinstance(values, list):
        values = [values]
    if not values:
        raise SpecError(f"grid.{key}: empty list; give at least one value")
    return values
