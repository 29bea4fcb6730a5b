"""
The rules for the DQN family's hyperparameters, in one place, for the constructors and the config loaders alike.

DBRM and PNormDBRM check their arguments with :func:`check_dqn_params` before SB3 sees them; the sweep spec
loader and the rl-zoo3 bridge run the same function on the values they read, for DQN too, so that a value is
refused with the same message wherever it comes from. What is clearly meant is accepted and converted to the
plain Python type (``np.int64(6)`` is the integer 6, ``np.float32(0.5)`` the float 0.5); what is ambiguous is
refused (``True`` is not a number, the string ``"0.3"`` is not a number).
"""

import argparse
import math
import numbers
import os
from collections.abc import Callable
from typing import Any


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an integer (Python's or NumPy's), and not a boolean."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (Python's or NumPy's, integers included), and not a boolean."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _got(value: Any) -> str:
    return f"got {value!r}" + ("" if value is None or is_real(value) else f", a {type(value).__name__}")


def integer(name: str, value: Any, minimum: int | None = None, also: tuple[int, ...] = ()) -> int:
    """
    ``value`` as an ``int``, or a ``ValueError`` naming the parameter, the value and what is allowed.

    :param name: the parameter's name
    :param value: the value given
    :param minimum: the smallest value allowed (``None``: no bound)
    :param also: values allowed below ``minimum`` (``-1`` for ``gradient_steps``)
    :return: the value as a plain ``int``
    """
    if is_integer(value) and (value in also or minimum is None or value >= minimum):
        return int(value)
    allowed = "an integer" if minimum is None else f"an integer >= {minimum}"
    allowed += "".join(f" or {extra}" for extra in also)
    raise ValueError(f"`{name}` must be {allowed} ({_got(value)})")


def real(
    name: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """
    ``value`` as a ``float`` in the interval from ``low`` to ``high``, or a ``ValueError`` naming the parameter.

    NaN is never allowed; infinity only as a closed bound (``high=math.inf, high_open=False``).

    :param name: the parameter's name
    :param value: the value given
    :param low: lower bound
    :param high: upper bound
    :param low_open: exclude ``low`` itself
    :param high_open: exclude ``high`` itself
    :return: the value as a plain ``float``
    """
    if is_real(value):
        number = float(value)
        above = number > low if low_open else number >= low
        below = number < high if high_open else number <= high
        if above and below:  # False for NaN
            return number
    if low == -math.inf and high == math.inf:
        allowed = "a number"
    elif high == math.inf:
        allowed = f"a {'finite ' if high_open else ''}number {'>' if low_open else '>='} {low:g}"
    elif low == -math.inf:
        allowed = f"a number {'<' if high_open else '<='} {high:g}"
    else:
        allowed = f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    raise ValueError(f"`{name}` must be {allowed} ({_got(value)})")


def probability(name: str, value: Any) -> float:
    """``value`` as a ``float`` in [0, 1] (see :func:`real`)."""
    return real(name, value, 0.0, 1.0)


def choice(name: str, value: Any, choices: tuple[Any, ...]) -> Any:
    """
    ``value`` if it is one of ``choices``, else a ``ValueError`` naming them.

    :param name: the parameter's name
    :param value: the value given
    :param choices: the allowed values
    :return: the value
    """
    if isinstance(value, str) and value in choices:
        return value
    raise ValueError(f"`{name}` must be one of {', '.join(map(repr, choices))} ({_got(value)})")


def boolean(name: str, value: Any) -> bool:
    """``value`` if it is ``True`` or ``False`` (NumPy's too), else a ``ValueError``."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise ValueError(f"`{name}` must be True or False ({_got(value)})")


def _learning_rate(name: str, value: Any) -> float | Callable[[float], float]:
    if callable(value):  # a schedule
        return value
    try:
        return real(name, value, 0.0, math.inf, low_open=True, high_open=True)
    except ValueError:
        raise ValueError(
            f"`{name}` must be a finite number > 0 or a schedule (a function of the progress remaining) ({_got(value)})"
        ) from None


def _train_freq(name: str, value: Any) -> int | tuple[int, str]:
    if is_integer(value) and value >= 1:
        return int(value)
    pair = isinstance(value, (tuple, list)) and len(value) == 2
    if pair and is_integer(value[0]) and value[0] >= 1 and value[1] in ("step", "episode"):
        return (int(value[0]), value[1])
    raise ValueError(f"`{name}` must be an integer >= 1 or a pair (integer >= 1, 'step' or 'episode') ({_got(value)})")


def _seed(name: str, value: Any) -> int | None:
    # NumPy's global seed is an unsigned 32-bit integer
    if value is None or (is_integer(value) and 0 <= value < 2**32):
        return None if value is None else int(value)
    raise ValueError(f"`{name}` must be None or an integer in [0, 2**32 - 1] ({_got(value)})")


def _mapping_or_none(name: str, value: Any) -> dict[str, Any] | None:
    if value is None or isinstance(value, dict):
        return value
    raise ValueError(f"`{name}` must be None or a dict of keyword arguments ({_got(value)})")


# DQN's constructor parameters, each with its rule (the checked value is what the constructor receives)
DQN_RULES: dict[str, Callable[[str, Any], Any]] = {
    "learning_rate": _learning_rate,
    "buffer_size": lambda name, value: integer(name, value, minimum=1),
    "learning_starts": lambda name, value: integer(name, value, minimum=0),
    "batch_size": lambda name, value: integer(name, value, minimum=1),
    "tau": lambda name, value: real(name, value, 0.0, 1.0),
    "gamma": probability,
    "train_freq": _train_freq,
    # 0: no gradient step (SB3 allows it), -1: as many as environment steps
    "gradient_steps": lambda name, value: integer(name, value, minimum=0, also=(-1,)),
    "replay_buffer_kwargs": _mapping_or_none,
    "optimize_memory_usage": boolean,
    "n_steps": lambda name, value: integer(name, value, minimum=1),
    "target_update_interval": lambda name, value: integer(name, value, minimum=1),
    "exploration_fraction": probability,
    "exploration_initial_eps": probability,
    "exploration_final_eps": probability,
    # inf is allowed: no clipping
    "max_grad_norm": lambda name, value: real(name, value, 0.0, math.inf, low_open=True),
    "stats_window_size": lambda name, value: integer(name, value, minimum=1),
    "policy_kwargs": _mapping_or_none,
    "verbose": lambda name, value: integer(name, value, minimum=0),
    "seed": _seed,
}


def check_dqn_params(params: dict[str, Any]) -> dict[str, Any]:
    """
    Check DQN-family constructor arguments against :data:`DQN_RULES`; other keys pass unchanged.

    :param params: keyword arguments of ``DQN``, ``DBRM`` or ``PNormDBRM``
    :return: the same arguments, NumPy numbers converted to Python's
    :raises ValueError: naming the first parameter refused, its value and what is allowed (or the pair of values
        that SB3 cannot take together)
    """
    checked = {name: DQN_RULES[name](name, value) if name in DQN_RULES else value for name, value in params.items()}
    # SB3's ReplayBuffer refuses the pair only when it is built (after rl-zoo3 has made its run folder)
    timeouts = (checked.get("replay_buffer_kwargs") or {}).get("handle_timeout_termination", True)
    if checked.get("optimize_memory_usage") and checked.get("replay_buffer_class") is None and timeouts:
        raise ValueError(
            "`optimize_memory_usage=True` needs replay_buffer_kwargs=dict(handle_timeout_termination=False): "
            "SB3's ReplayBuffer cannot do both"
        )
    return checked


def int_at_least(minimum: int) -> Callable[[str], int]:
    """
    An ``argparse`` type: an integer >= ``minimum``, else a usage error (exit status 2) naming the flag and the value.

    :param minimum: the smallest value allowed
    :return: the converter
    """

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    convert.__name__ = f"integer >= {minimum}"
    return convert


def output_folder(text: str) -> str:
    """
    An ``argparse`` type: a folder to write into, existing or not, but not a file nor under one.

    :param text: the path
    :return: the path unchanged
    """
    path = os.path.abspath(text)
    while not os.path.exists(path) and os.path.dirname(path) != path:
        path = os.path.dirname(path)
    if not os.path.isdir(path):
        where = "is" if path == os.path.abspath(text) else f"is under {path}, which is"
        raise argparse.ArgumentTypeError(f"{text} {where} a file, not a folder")
    if not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"{text}: {path} is not writable")
    return text
