"""
The sweep spec: a YAML file describing a grid of runs, checked in full before anything runs.

See ``docs/experiments.md`` for the format. :func:`load_spec` returns the expanded grid as
:class:`RunConfig` s (and the :class:`DatasetConfig` s that offline runs train on), or raises
:class:`SpecError` naming the offending key and its allowed values.
"""

import collections.abc
import difflib
import hashlib
import inspect
import itertools
import json
import math
import os
import re
import types
import typing
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import yaml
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
MODES = ("online", "offline")
DATASET_POLICIES = ("learning", "trained")
GRID_KEYS = ("algo", "env", "noise_level", "seed")
# Set by the runner for every run, not by the spec
RESERVED_HYPERPARAMS = ("self", "env", "seed", "tensorboard_log", "verbose", "_init_setup_model")
TOP_LEVEL_DEFAULTS: dict[str, Any] = {
    "name": None,  # default: the spec file's stem
    "mode": "online",
    "n_timesteps": None,  # required
    "n_evals": 11,
    "eval_episodes": 100,
    "eval_epsilon": 0.02,
    "eval_max_episode_steps": 1_000,
    "eval_replace_time_limit": False,
    "max_episode_steps": None,  # the training episodes' time limit; default: the env's registered one
    # restore the best checkpoint at the end of training, checked every this many steps (Baselines deepq's
    # checkpoint_freq); default: no restore
    "best_checkpoint_freq": None,
    "grid": None,  # required
    "hyperparams": {},
    "dataset": None,  # required in offline mode
}
DATASET_DEFAULTS: dict[str, Any] = {
    "algo": "dqn",
    "policy": "learning",
    "n_steps": None,  # required
    "train_timesteps": 0,
    "random_action_prob": 0.0,
    "hyperparams": None,  # default: the spec's hyperparams for the dataset's algo
    "best_checkpoint_freq": None,  # the collector's restore at the end of its learning (as the runs')
}
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class SpecError(ValueError):
    """A spec that cannot run: the message names the key and what it allows."""


def _short(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def config_hash(config: dict[str, Any]) -> str:
    """
    A short, stable hash of a JSON-serializable configuration.

    :param config: the configuration
    :return: 8 hex digits
    """
    return hashlib.sha256(_short(config).encode()).hexdigest()[:8]


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]", "-", text)


@dataclass(frozen=True)
class DatasetConfig:
    """
    How to collect one off-policy dataset, in one (env, noise level, seed); shared by the runs that train on it.

    :param algo: the collecting algorithm
    :param policy: ``learning`` (record the agent's transitions while it learns, thesis Section 4.3) or
        ``trained`` (learn ``train_timesteps`` first, then record its greedy policy acting with
        ``random_action_prob``, thesis Appendix B.1)
    :param n_steps: transitions to collect
    :param train_timesteps: with ``trained``, the learning steps before collecting
    :param random_action_prob: with ``trained``, probability of a uniformly random action
    :param hyperparams: the collecting algorithm's keyword arguments
    :param env_id: environment id
    :param noise_level: probability that the environment ignores the action (0: deterministic)
    :param seed: seed of the collection
    :param best_checkpoint_freq: the collector restores its best checkpoint when its learning ends, checked every
        this many steps (:class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`); ``None``: no restore
    """

    algo: str
    policy: str
    n_steps: int
    train_timesteps: int
    random_action_prob: float
    hyperparams: dict[str, Any]
    env_id: str
    noise_level: float
    seed: int
    best_checkpoint_freq: int | None = None

    @property
    def dataset_id(self) -> str:
        """Folder name: readable (env, noise, seed) and a hash of the whole configuration."""
        return _safe(f"{self.env_id}_noise{self.noise_level!r}_seed{self.seed}_{config_hash(self.to_dict())}")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-serializable dict (``best_checkpoint_freq`` only when set)."""
        config = asdict(self)
        # datasets made before the key existed keep their ids and config.json
        if config["best_checkpoint_freq"] is None:
            del config["best_checkpoint_freq"]
        return config


@dataclass(frozen=True)
class RunConfig:
    """
    One run of the grid: an algorithm trained in one environment with one seed, evaluated by the thesis's protocol.

    :param sweep: the sweep's name
    :param mode: ``online`` (``learn()``) or ``offline`` (gradient steps on ``dataset``)
    :param algo: algorithm name, a key of :data:`ALGORITHMS`
    :param env_id: environment id
    :param noise_level: probability that the environment ignores the action (0: deterministic)
    :param seed: seed of the run (training and evaluation)
    :param n_timesteps: environment steps (online) or gradient steps (offline)
    :param hyperparams: the algorithm's keyword arguments (the spec's, with the grid's extra keys)
    :param extra: the grid's extra keys for this run (hyperparameters swept over, e.g. ``p``)
    :param max_episode_steps: the training episodes' time limit, replacing the env's registered one (``None``:
        keep it); evaluation episodes have their own cap, ``eval_max_episode_steps``
    :param n_evals: evaluations over the run
    :param eval_episodes: episodes per evaluation
    :param eval_epsilon: random-action probability during evaluation
    :param eval_max_episode_steps: cap on evaluation episodes
    :param eval_replace_time_limit: make the cap the evaluation env's only time limit
    :param dataset: the dataset of an offline run
    :param best_checkpoint_freq: an online run restores its best checkpoint at the end of training, checked every
        this many steps (:class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`, before the last evaluation); ``None``:
        no restore
    """

    sweep: str
    mode: str
    algo: str
    env_id: str
    noise_level: float
    seed: int
    n_timesteps: int
    hyperparams: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    n_evals: int = 11
    eval_episodes: int = 100
    eval_epsilon: float = 0.02
    eval_max_episode_steps: int | None = 1_000
    eval_replace_time_limit: bool = False
    dataset: DatasetConfig | None = None
    best_checkpoint_freq: int | None = None

    @property
    def run_id(self) -> str:
        """
        Folder name in the sweep's folder, readable: algorithm, env, noise level, seed and the extra grid keys.

        Unique within a sweep, not across sweeps (the on-policy and the offline sweeps both have a
        ``dbrm_Acrobot-v1_noise0.0_seed0``): a run is ``(sweep, run_id)``, the path of its folder.
        """
        parts = [self.algo, self.env_id, f"noise{self.noise_level!r}", f"seed{self.seed}"]
        parts += [f"{key}{value}" for key, value in self.extra.items()]
        return _safe("_".join(parts))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-serializable dict (``max_episode_steps`` and ``best_checkpoint_freq`` only when set)."""
        config = asdict(self)
        # the config.json of runs made before the keys existed, which the runner compares, has no such entries
        for key in ("max_episode_steps", "best_checkpoint_freq"):
            if config[key] is None:
                del config[key]
        if self.dataset is not None:
            config["dataset"] = self.dataset.to_dict()
        return config


@dataclass(frozen=True)
class SweepSpec:
    """
    A parsed and checked spec.

    :param name: the sweep's name (its folder)
    :param mode: ``online`` or ``offline``
    :param runs: the grid, one entry per run
    :param datasets: the datasets the offline runs need, each once
    :param raw: the spec as read
    """

    name: str
    mode: str
    runs: list[RunConfig]
    datasets: list[DatasetConfig]
    raw: dict[str, Any]


# ---- value checks ---------------------------------------------------------------------------------------------


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _positive_int(value: Any, key: str, minimum: int = 1) -> int:
    if not _is_int(value) or value < minimum:
        raise SpecError(f"{key}: expected an integer >= {minimum}, got {value!r}")
    return value


def _probability(value: Any, key: str) -> float:
    if not _is_number(value) or not 0.0 <= value <= 1.0:
        raise SpecError(f"{key}: expected a number in [0, 1], got {value!r}")
    return float(value)


def _mapping(value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SpecError(f"{key}: expected a mapping, got {value!r}")
    return value


def _check_keys(mapping: dict[str, Any], allowed: collections.abc.Iterable[str], key: str) -> None:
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
        return _is_int(value)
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
    if not isinstance(value, list) or not all(_is_int(width) and width > 0 for width in value):
        raise SpecError(f"{key}: expected a list of positive integers, got {value!r}")


def _check_policy_kwargs(algo: str, hyperparams: dict[str, Any], key: str) -> None:
    value = _mapping(hyperparams["policy_kwargs"], key)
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


def _check_hyperparams(algo: str, hyperparams: Any, key: str) -> dict[str, Any]:
    hyperparams = dict(_mapping(hyperparams, key))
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


def _check_env(env_id: Any, key: str) -> str:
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


def _check_noise_wrapper() -> None:
    try:
        from sb3_dbrm.wrappers import RandomActionWrapper  # noqa: F401
    except ImportError:
        raise SpecError(
            "grid.noise_level: levels > 0 need sb3_dbrm.wrappers.RandomActionWrapper, which this installation lacks"
        ) from None


def _grid_values(grid: dict[str, Any], key: str) -> list[Any]:
    values = grid[key]
    if not isinstance(values, list):
        values = [values]
    if not values:
        raise SpecError(f"grid.{key}: empty list; give at least one value")
    return values


# ---- parsing --------------------------------------------------------------------------------------------------


def load_spec(path: str | os.PathLike) -> SweepSpec:
    """
    Read and check a YAML spec, and expand its grid.

    :param path: the spec file
    :return: the parsed spec
    :raises SpecError: on any error, naming the key; nothing is written
    """
    path = os.fspath(path)
    try:
        with open(path) as file:
            raw = yaml.safe_load(file)
    except (OSError, yaml.YAMLError) as error:
        raise SpecError(f"{path}: cannot read the spec: {error}") from None
    try:
        return parse_spec(raw, default_name=os.path.splitext(os.path.basename(path))[0])
    except SpecError as error:
        raise SpecError(f"{path}: {error}") from None


def parse_spec(raw: Any, default_name: str = "sweep") -> SweepSpec:
    """
    Check a spec (the YAML's content) and expand its grid.

    :param raw: the spec as a mapping
    :param default_name: the name when the spec has none
    :return: the parsed spec
    :raises SpecError: on any error, naming the key
    """
    raw = _mapping(raw, "spec")
    _check_keys(raw, TOP_LEVEL_DEFAULTS, "spec")
    spec = {**TOP_LEVEL_DEFAULTS, **raw}

    name = spec["name"] if spec["name"] is not None else default_name
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        hint = " (YAML reads a bare on/off/yes/no as a boolean: quote it)" if isinstance(name, bool) else ""
        raise SpecError(f"name: expected letters, digits, '_', '.' or '-', got {name!r}{hint}")
    mode = spec["mode"]
    if mode not in MODES:
        raise SpecError(f"mode: unknown mode {mode!r}; allowed values: {', '.join(MODES)}")
    n_evals = _positive_int(spec["n_evals"], "n_evals", minimum=2)
    eval_episodes = _positive_int(spec["eval_episodes"], "eval_episodes")
    eval_epsilon = _probability(spec["eval_epsilon"], "eval_epsilon")
    eval_max_steps = spec["eval_max_episode_steps"]
    if eval_max_steps is not None:
        _positive_int(eval_max_steps, "eval_max_episode_steps")
    replace_time_limit = spec["eval_replace_time_limit"]
    if not isinstance(replace_time_limit, bool):
        raise SpecError(f"eval_replace_time_limit: expected true or false, got {replace_time_limit!r}")
    if replace_time_limit and eval_max_steps is None:
        raise SpecError("eval_replace_time_limit: needs eval_max_episode_steps")
    max_steps = spec["max_episode_steps"]
    if max_steps is not None:
        _positive_int(max_steps, "max_episode_steps")
        if mode == "offline":
            raise SpecError("max_episode_steps: only for mode: online (offline runs train on a dataset, not in episodes)")
    best_freq = spec["best_checkpoint_freq"]
    if best_freq is not None:
        _positive_int(best_freq, "best_checkpoint_freq")
        if mode == "offline":
            raise SpecError(
                "best_checkpoint_freq: only for mode: online (it follows the training episodes' returns; a dataset's"
                " collector takes dataset.best_checkpoint_freq)"
            )

    # The grid
    if spec["grid"] is None:
        raise SpecError("grid: missing; it needs at least `algo` and `env`")
    grid = dict(_mapping(spec["grid"], "grid"))
    for key in ("algo", "env"):
        if key not in grid:
            raise SpecError(f"grid.{key}: missing; the grid needs at least `algo` and `env`")
    grid.setdefault("noise_level", [0.0])
    grid.setdefault("seed", [0])
    values = {key: _grid_values(grid, key) for key in grid}
    for algo in values["algo"]:
        if not isinstance(algo, str) or algo not in ALGORITHMS:
            raise SpecError(f"grid.algo: unknown algorithm {algo!r}; allowed values: {', '.join(ALGORITHMS)}")
        if mode == "offline" and issubclass(ALGORITHMS[algo], DSBRM):
            raise SpecError(f"grid.algo: {algo} needs a second next state per transition, which datasets lack; use online")
    for env_id in values["env"]:
        _check_env(env_id, "grid.env")
    for level in values["noise_level"]:
        _probability(level, "grid.noise_level")
    if any(level > 0 for level in values["noise_level"]):
        _check_noise_wrapper()
    for seed in values["seed"]:
        if not _is_int(seed) or seed < 0:
            raise SpecError(f"grid.seed: expected non-negative integers, got {seed!r}")
    extra_keys = [key for key in values if key not in GRID_KEYS]
    for key in extra_keys:
        for algo in values["algo"]:
            if key not in inspect.signature(ALGORITHMS[algo].__init__).parameters or key in RESERVED_HYPERPARAMS:
                accepting = [name for name, cls in ALGORITHMS.items() if key in inspect.signature(cls.__init__).parameters]
                raise SpecError(
                    f"grid.{key}: not a hyperparameter of {algo}; allowed keys: {', '.join(GRID_KEYS)} or a hyperparameter "
                    f"of every algorithm in the grid ({key!r} is one of: {', '.join(accepting) or 'none'})"
                )
            for value in values[key]:
                _check_hyperparams(algo, {key: value}, f"grid.{key}")

    # Hyperparameters, per algorithm
    hyperparams = dict(_mapping(spec["hyperparams"] or {}, "hyperparams"))
    for algo, algo_hyperparams in hyperparams.items():
        if algo not in ALGORITHMS:
            raise SpecError(f"hyperparams: unknown algorithm {algo!r}; allowed keys: {', '.join(ALGORITHMS)}")
        hyperparams[algo] = _check_hyperparams(algo, algo_hyperparams or {}, f"hyperparams.{algo}")

    # Run lengths, per environment or for all
    n_timesteps = spec["n_timesteps"]
    if n_timesteps is None:
        raise SpecError("n_timesteps: missing; give an integer or a mapping {env id: integer}")
    if isinstance(n_timesteps, dict):
        for env_id in values["env"]:
            if env_id not in n_timesteps:
                raise SpecError(f"n_timesteps: no entry for {env_id!r}; keys needed: {', '.join(values['env'])}")
        for env_id in n_timesteps:
            if env_id not in values["env"]:
                raise SpecError(f"n_timesteps: {env_id!r} is not an env of the grid; keys allowed: {', '.join(values['env'])}")
        timesteps = {env_id: _positive_int(n_timesteps[env_id], f"n_timesteps.{env_id}") for env_id in values["env"]}
    else:
        timesteps = dict.fromkeys(values["env"], _positive_int(n_timesteps, "n_timesteps"))

    dataset_section = _parse_dataset(spec["dataset"], mode, hyperparams)

    runs: list[RunConfig] = []
    datasets: dict[str, DatasetConfig] = {}
    keys = list(values)
    for combination in itertools.product(*(values[key] for key in keys)):
        point = dict(zip(keys, combination, strict=True))
        algo, env_id = point["algo"], point["env"]
        extra = {key: point[key] for key in extra_keys}
        dataset = None
        if dataset_section is not None:
            dataset = DatasetConfig(
                **dataset_section, env_id=env_id, noise_level=float(point["noise_level"]), seed=point["seed"]
            )
            datasets.setdefault(dataset.dataset_id, dataset)
        runs.append(
            RunConfig(
                sweep=name,
                mode=mode,
                algo=algo,
                env_id=env_id,
                noise_level=float(point["noise_level"]),
                seed=point["seed"],
                n_timesteps=timesteps[env_id],
                hyperparams={**hyperparams.get(algo, {}), **extra},
                extra=extra,
                max_episode_steps=max_steps,
                n_evals=n_evals,
                eval_episodes=eval_episodes,
                eval_epsilon=eval_epsilon,
                eval_max_episode_steps=eval_max_steps,
                eval_replace_time_limit=replace_time_limit,
                dataset=dataset,
                best_checkpoint_freq=best_freq,
            )
        )
    run_ids = [run.run_id for run in runs]
    duplicates = sorted({run_id for run_id in run_ids if run_ids.count(run_id) > 1})
    if duplicates:
        raise SpecError(f"grid: repeated values give the same run twice: {', '.join(duplicates)}")
    return SweepSpec(name=name, mode=mode, runs=runs, datasets=list(datasets.values()), raw=raw)


def _parse_dataset(section: Any, mode: str, hyperparams: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The dataset section's settings (without env, noise level and seed, which come from each run)."""
    if mode == "online":
        if section is not None:
            raise SpecError("dataset: only for mode: offline")
        return None
    if section is None:
        raise SpecError("dataset: missing; mode: offline needs a dataset section (at least n_steps)")
    section = _mapping(section, "dataset")
    _check_keys(section, DATASET_DEFAULTS, "dataset")
    settings = {**DATASET_DEFAULTS, **section}
    algo = settings["algo"]
    if not isinstance(algo, str) or algo not in ALGORITHMS:
        raise SpecError(f"dataset.algo: unknown algorithm {algo!r}; allowed values: {', '.join(ALGORITHMS)}")
    if settings["policy"] not in DATASET_POLICIES:
        raise SpecError(
            f"dataset.policy: unknown policy {settings['policy']!r}; allowed values: {', '.join(DATASET_POLICIES)}"
        )
    if settings["n_steps"] is None:
        raise SpecError("dataset.n_steps: missing; give the number of transitions to collect")
    _positive_int(settings["n_steps"], "dataset.n_steps")
    _positive_int(settings["train_timesteps"], "dataset.train_timesteps", minimum=0)
    _probability(settings["random_action_prob"], "dataset.random_action_prob")
    if settings["best_checkpoint_freq"] is not None:
        _positive_int(settings["best_checkpoint_freq"], "dataset.best_checkpoint_freq")
    if settings["policy"] == "learning" and (settings["train_timesteps"] or settings["random_action_prob"]):
        raise SpecError(
            "dataset: train_timesteps and random_action_prob are for policy: trained "
            "(policy: learning records the agent's own ε-greedy transitions while it learns)"
        )
    if settings["policy"] == "trained" and settings["train_timesteps"] == 0:
        raise SpecError("dataset.train_timesteps: policy: trained needs train_timesteps >= 1")
    if settings["hyperparams"] is None:
        settings["hyperparams"] = hyperparams.get(algo, {})
    else:
        settings["hyperparams"] = _check_hyperparams(algo, settings["hyperparams"], "dataset.hyperparams")
    settings["random_action_prob"] = float(settings["random_action_prob"])
    return settings
