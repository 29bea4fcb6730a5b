"""
The sweep spec: a YAML file describing a grid of runs, checked in full before anything runs.

See ``docs/experiments.md`` for the format. :func:`load_spec` returns the expanded grid as
:class:`~sb3_dbrm.experiments.configs.RunConfig` s (and the :class:`~sb3_dbrm.experiments.configs.DatasetConfig` s
that offline runs train on), or raises :class:`~sb3_dbrm.experiments.spec_checks.SpecError` naming the offending key
and its allowed values (:mod:`~sb3_dbrm.experiments.spec_checks` checks the values).
"""

import inspect
import itertools
import os
import re
from typing import Any

import yaml

from sb3_dbrm import DSBRM
from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig, SweepSpec
from sb3_dbrm.experiments.results import RESULT_COLUMNS
from sb3_dbrm.experiments.spec_checks import (
    ALGORITHMS,
    RESERVED_HYPERPARAMS,
    SpecError,
    as_mapping,
    check_env,
    check_hyperparams,
    check_keys,
    check_noise_wrapper,
    grid_values,
    is_int,
    positive_int,
    probability,
)

MODES = ("online", "offline")
DATASET_POLICIES = ("learning", "trained")
GRID_KEYS = ("algo", "env", "noise_level", "seed")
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
    raw = as_mapping(raw, "spec")
    check_keys(raw, TOP_LEVEL_DEFAULTS, "spec")
    spec = {**TOP_LEVEL_DEFAULTS, **raw}

    name = spec["name"] if spec["name"] is not None else default_name
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        hint = " (YAML reads a bare on/off/yes/no as a boolean: quote it)" if isinstance(name, bool) else ""
        raise SpecError(f"name: expected letters, digits, '_', '.' or '-', got {name!r}{hint}")
    mode = spec["mode"]
    if mode not in MODES:
        raise SpecError(f"mode: unknown mode {mode!r}; allowed values: {', '.join(MODES)}")
    n_evals = positive_int(spec["n_evals"], "n_evals", minimum=2)
    eval_episodes = positive_int(spec["eval_episodes"], "eval_episodes")
    eval_epsilon = probability(spec["eval_epsilon"], "eval_epsilon")
    eval_max_steps = spec["eval_max_episode_steps"]
    if eval_max_steps is not None:
        positive_int(eval_max_steps, "eval_max_episode_steps")
    replace_time_limit = spec["eval_replace_time_limit"]
    if not isinstance(replace_time_limit, bool):
        raise SpecError(f"eval_replace_time_limit: expected true or false, got {replace_time_limit!r}")
    if replace_time_limit and eval_max_steps is None:
        raise SpecError("eval_replace_time_limit: needs eval_max_episode_steps")
    max_steps = spec["max_episode_steps"]
    if max_steps is not None:
        positive_int(max_steps, "max_episode_steps")
        if mode == "offline":
            raise SpecError("max_episode_steps: only for mode: online (offline runs train on a dataset, not in episodes)")
    best_freq = spec["best_checkpoint_freq"]
    if best_freq is not None:
        positive_int(best_freq, "best_checkpoint_freq")
        if mode == "offline":
            raise SpecError(
                "best_checkpoint_freq: only for mode: online (it follows the training episodes' returns; a dataset's"
                " collector takes dataset.best_checkpoint_freq)"
            )

    # The grid
    if spec["grid"] is None:
        raise SpecError("grid: missing; it needs at least `algo` and `env`")
    grid = dict(as_mapping(spec["grid"], "grid"))
    for key in ("algo", "env"):
        if key not in grid:
            raise SpecError(f"grid.{key}: missing; the grid needs at least `algo` and `env`")
    grid.setdefault("noise_level", [0.0])
    grid.setdefault("seed", [0])
    values = {key: grid_values(grid, key) for key in grid}
    for algo in values["algo"]:
        if not isinstance(algo, str) or algo not in ALGORITHMS:
            raise SpecError(f"grid.algo: unknown algorithm {algo!r}; allowed values: {', '.join(ALGORITHMS)}")
        if mode == "offline" and issubclass(ALGORITHMS[algo], DSBRM):
            raise SpecError(f"grid.algo: {algo} needs a second next state per transition, which datasets lack; use online")
    for env_id in values["env"]:
        check_env(env_id, "grid.env")
    for level in values["noise_level"]:
        probability(level, "grid.noise_level")
    if any(level > 0 for level in values["noise_level"]):
        check_noise_wrapper()
    for seed in values["seed"]:
        if not is_int(seed) or seed < 0:
            raise SpecError(f"grid.seed: expected non-negative integers, got {seed!r}")
    extra_keys = [key for key in values if key not in GRID_KEYS]
    for key in extra_keys:
        if key in RESULT_COLUMNS:  # the results table has a column of that name (``loss``: the mean training loss)
            raise SpecError(
                f"grid.{key}: a column of the results table has this name, so the grid's value would be lost; "
                f"give {key!r} in `hyperparams` and write one spec per value (grid keys may not be any of: "
                f"{', '.join(RESULT_COLUMNS)})"
            )
        for algo in values["algo"]:
            if key not in inspect.signature(ALGORITHMS[algo].__init__).parameters or key in RESERVED_HYPERPARAMS:
                accepting = [name for name, cls in ALGORITHMS.items() if key in inspect.signature(cls.__init__).parameters]
                raise SpecError(
                    f"grid.{key}: not a hyperparameter of {algo}; allowed keys: {', '.join(GRID_KEYS)} or a hyperparameter "
                    f"of every algorithm in the grid ({key!r} is one of: {', '.join(accepting) or 'none'})"
                )
            for value in values[key]:
                check_hyperparams(algo, {key: value}, f"grid.{key}")

    # Hyperparameters, per algorithm
    hyperparams = dict(as_mapping(spec["hyperparams"] or {}, "hyperparams"))
    for algo, algo_hyperparams in hyperparams.items():
        if algo not in ALGORITHMS:
            raise SpecError(f"hyperparams: unknown algorithm {algo!r}; allowed keys: {', '.join(ALGORITHMS)}")
        hyperparams[algo] = check_hyperparams(algo, algo_hyperparams or {}, f"hyperparams.{algo}")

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
        timesteps = {env_id: positive_int(n_timesteps[env_id], f"n_timesteps.{env_id}") for env_id in values["env"]}
    else:
        timesteps = dict.fromkeys(values["env"], positive_int(n_timesteps, "n_timesteps"))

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
    section = as_mapping(section, "dataset")
    check_keys(section, DATASET_DEFAULTS, "dataset")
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
    positive_int(settings["n_steps"], "dataset.n_steps")
    positive_int(settings["train_timesteps"], "dataset.train_timesteps", minimum=0)
    probability(settings["random_action_prob"], "dataset.random_action_prob")
    if settings["best_checkpoint_freq"] is not None:
        positive_int(settings["best_checkpoint_freq"], "dataset.best_checkpoint_freq")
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
        settings["hyperparams"] = check_hyperparams(algo, settings["hyperparams"], "dataset.hyperparams")
    settings["random_action_prob"] = float(settings["random_action_prob"])
    return settings
