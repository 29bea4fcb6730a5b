"""
The thesis's experiments as sweeps: the shipped specs, resized by a profile (``thesis``, ``quick``, ``smoke``), with the
thesis's stated settings or, in the ``deepq`` profiles (``deepq``, ``deepq_quick``, ``deepq_smoke``: the same sizes),
OpenAI Baselines deepq's (:mod:`sb3_dbrm.experiments.deepq_profile`).
"""

import inspect
import json
from collections.abc import Collection, Iterable
from dataclasses import replace
from importlib import resources
from typing import Any, cast

import yaml

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig, SweepSpec
from sb3_dbrm.experiments.deepq_profile import deepq_spec
from sb3_dbrm.experiments.spec import parse_spec
from sb3_dbrm.experiments.spec_checks import ALGORITHMS, SpecError
from sb3_dbrm.experiments.thesis_kwargs import thesis_settings

EXPERIMENTS = ("onpolicy", "noise", "offline", "chain", "pnorm", "drift", "factors")
SPEC_FILES = {
    "onpolicy": "onpolicy.yml",
    "noise": "mountaincar_noise.yml",
    # the noise sweep's other envs (beyond the thesis), with DSBRM as the third arm as on MountainCar
    "noise_envs": "noise_envs.yml",
    "offline": "offline.yml",
    "pnorm": "pnorm_offline.yml",
    # the factor study (beyond the thesis) runs five sweeps: β, timeouts terminal and hypotheses H1 to H3
    "factors": "factors_residual_weight.yml",
    "timeouts": "factors_timeouts.yml",
    "time_limit": "factors_time_limit.yml",
    "exploration": "factors_exploration.yml",
    "deepq_head": "factors_deepq_head.yml",
}
# What each experiment needs run first
NEEDS = {
    "noise": ("noise", "noise_envs"),
    "offline": ("onpolicy",),
    "drift": ("onpolicy", "offline"),
    "factors": ("onpolicy", "factors", "timeouts", "time_limit", "exploration", "deepq_head"),
}
FACTOR_SEEDS = [0, 1]


def experiment_sweeps(experiment: str) -> list[str]:
    """
    The sweeps an experiment's section reads (keys of :data:`SPEC_FILES`), in the order they run.

    :param experiment: one of :data:`EXPERIMENTS`
    :return: the sweeps (none for the tabular chain MDP)
    """
    return list(dict.fromkeys(name for name in (*NEEDS.get(experiment, ()), experiment) if name in SPEC_FILES))


QUICK_SEEDS = [0, 1, 2]
# The power rule's plan (docs/statistics.md, results/thesis/power_plan.csv), experiment by experiment as each is run
# to it: the sweeps' seeds in every profile with the thesis's sizes. The pilot's seeds 0-9 stay in.
PLANNED_SEEDS: dict[str, list[int]] = {"onpolicy": list(range(50))}
# Overrides of the shipped (thesis) specs, as dotted keys. "thesis" runs them as shipped (10 seeds, on-policy 30k
# (CartPole) / 60k steps, off-policy 1.875M transitions and gradient steps, p-norm 2.5M) but for the planned seeds.
PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "thesis": {name: {"grid.seed": seeds} for name, seeds in PLANNED_SEEDS.items()},
    # The thesis's run lengths with 3 seeds (about 1.5 hours on 2 cores): on-policy 30k (CartPole) / 60k steps,
    # off-policy on 60k-transition datasets, p-norm 60k gradient steps on a 30k exploration buffer;
    # the factor study on 2 seeds.
    "quick": {
        **{name: {"grid.seed": FACTOR_SEEDS} for name in ("factors", "timeouts", "time_limit", "exploration", "deepq_head")},
        "onpolicy": {"grid.seed": QUICK_SEEDS},
        # noise 0 included: DSBRM has no on-policy run to reuse (for DQN and DBRM these repeat the on-policy ones)
        "noise": {"grid.seed": QUICK_SEEDS, "grid.noise_level": [0.0, 0.2, 0.4]},
        "noise_envs": {
            "grid.seed": QUICK_SEEDS,
            "grid.env": ["CartPole-v1"],
            "n_timesteps": {"CartPole-v1": 30_000},
            "grid.noise_level": [0.0, 0.2, 0.4],
        },
        "offline": {"n_timesteps": 60_000, "grid.seed": QUICK_SEEDS, "dataset.n_steps": 60_000},
        "pnorm": {
            "n_timesteps": 60_000,
            "grid.seed": QUICK_SEEDS,
            "dataset.train_timesteps": 60_000,
            "dataset.n_steps": 30_000,
        },
    },
    # for tests: the whole pipeline in a few minutes
    "smoke": {
        name: {"n_timesteps": 300, "n_evals": 3, "eval_episodes": 3, "grid.seed": [0, 1], **cast(dict[str, Any], extra)}
        for name, extra in {
            "onpolicy": {"hyperparams.dqn.learning_starts": 100, "hyperparams.dbrm.learning_starts": 100},
            "factors": {"grid.env": ["MountainCar-v0"], "hyperparams.dbrm.learning_starts": 100},
            "timeouts": {"grid.env": ["MountainCar-v0"], "hyperparams.dbrm.learning_starts": 100},
            **{
                name: {"grid.env": ["MountainCar-v0"], **{f"hyperparams.{algo}.learning_starts": 100 for algo in algos}}
                for name, algos in {
                    "time_limit": ("dqn", "dbrm"),
                    "exploration": ("dqn", "dbrm"),
                    "deepq_head": ("double_dqn", "dbrm"),
                }.items()
            },
            # with its own noise-0 runs: the test of the noise section needs no on-policy sweep
            "noise": {
                "grid.noise_level": [0.0, 0.4],
                "hyperparams.dqn.learning_starts": 100,
                "hyperparams.dbrm.learning_starts": 100,
                "hyperparams.dsbrm.learning_starts": 100,
            },
            "noise_envs": {
                "grid.env": ["CartPole-v1"],
                "grid.noise_level": [0.0, 0.4],
                **{f"hyperparams.{algo}.learning_starts": 100 for algo in ("dqn", "dbrm", "dsbrm")},
            },
            "offline": {"dataset.n_steps": 300, "dataset.hyperparams.learning_starts": 100},
            "pnorm": {
                "grid.env": ["Acrobot-v1"],  # the env of the claim
                "dataset.n_steps": 300,
                "dataset.train_timesteps": 300,
                "dataset.hyperparams.learning_starts": 100,
            },
        }.items()
    },
}


# the deepq profiles: the sizes of the thesis's, quick and smoke, each run with deepq's settings
DEEPQ_PROFILES = {"deepq": "thesis", "deepq_quick": "quick", "deepq_smoke": "smoke"}
PROFILES.update({name: PROFILES[sizes] for name, sizes in DEEPQ_PROFILES.items()})
# The semi-gradient candidates of "the thesis's DBRM" (docs/candidates.md): a profile's runs with the gradient of DBRM
# and of the p-norm stopped at the target (residual_weight=0), what Baselines' deepq code computes when the online
# network replaces the target network and its tf.stop_gradient stays. Each is the profile it names (its base) but
# for that; its other runs (the Q-learning arms, DSBRM, the datasets' collectors) are the base's own.
SEMIGRADIENT_PROFILES = {
    "semigradient": "thesis",
    "semigradient_quick": "quick",
    "semigradient_smoke": "smoke",
    "deepq_semigradient": "deepq",
    "deepq_semigradient_quick": "deepq_quick",
    "deepq_semigradient_smoke": "deepq_smoke",
}
SEMIGRADIENT_ALGOS = ("dbrm", "pnorm_dbrm")
PROFILES.update({name: PROFILES[base] for name, base in SEMIGRADIENT_PROFILES.items()})
# the factor study varies the residual weight itself (and is not a claim of the thesis): not a candidate's experiment
SEMIGRADIENT_EXPERIMENTS = tuple(experiment for experiment in EXPERIMENTS if experiment != "factors")


def base_profile(profile: str) -> str:
    """
    The profile a semi-gradient candidate is a variant of (:data:`SEMIGRADIENT_PROFILES`), else the profile itself.

    :param profile: a key of :data:`PROFILES`
    :return: the base profile
    """
    return SEMIGRADIENT_PROFILES.get(profile, profile)


def profile_settings(profile: str) -> str:
    """
    The settings a profile's runs have: ``"thesis"`` (the thesis's stated ones, as the specs ship) or ``"deepq"``.

    :param profile: a key of :data:`PROFILES`
    :return: ``"thesis"`` or ``"deepq"``
    """
    return "deepq" if base_profile(profile) in DEEPQ_PROFILES else "thesis"


def profile_residual_weight(profile: str) -> float:
    """
    The residual weight β of a profile's DBRM and p-norm runs: 1 (DBRM as the thesis's text defines it), or 0 in
    the semi-gradient candidates.

    :param profile: a key of :data:`PROFILES`
    :return: β
    """
    return 0.0 if profile in SEMIGRADIENT_PROFILES else 1.0


def planned_text(profile: str) -> str:
    """
    Which experiments of a profile run to the power rule's plan (:data:`PLANNED_SEEDS`) and which keep the pilot's
    seeds, for the report's header; nothing for a profile whose sizes are not the thesis's.

    :param profile: a key of :data:`PROFILES`
    :return: a sentence, or ``""``
    """
    sizes = DEEPQ_PROFILES.get(base_profile(profile), base_profile(profile))
    if sizes != "thesis":
        return ""
    planned = ", ".join(f"{name} ({len(seeds)} seeds)" for name, seeds in PLANNED_SEEDS.items())
    return (
        f"Run to the power rule's plan (`docs/statistics.md`, amendment of 2026-12-24): {planned}; the other experiments"
        " keep the pilot's 10 seeds until their turn, and their verdicts stay a re-analysis."
    )


def profile_experiments(profile: str) -> tuple[str, ...]:
    """
    The experiments a profile runs (``all``): every one of :data:`EXPERIMENTS`, the factor study not in a
    semi-gradient candidate.

    :param profile: a key of :data:`PROFILES`
    :return: the experiments
    """
    return SEMIGRADIENT_EXPERIMENTS if profile in SEMIGRADIENT_PROFILES else EXPERIMENTS


def shipped_spec(experiment: str) -> dict[str, Any]:
    """The shipped spec of an experiment, as a mapping."""
    text = (resources.files("sb3_dbrm.experiments") / "specs" / SPEC_FILES[experiment]).read_text()
    return yaml.safe_load(text)


def profile_spec(experiment: str, profile: str) -> SweepSpec:
    """
    The experiment's spec resized by the profile.

    :param experiment: one of the sweep experiments (``onpolicy``, ``noise``, ``offline``, ``pnorm``)
    :param profile: a key of :data:`PROFILES` (its sizes, then, for a deepq profile, deepq's settings, and for a
        semi-gradient candidate the residual weight 0 of :func:`semigradient_spec`)
    :return: the parsed spec
    """
    raw = json.loads(json.dumps(shipped_spec(experiment)))  # a deep copy that also undoes YAML's shared anchors
    for dotted, value in PROFILES[profile].get(experiment, {}).items():
        *parents, last = dotted.split(".")
        node = raw
        for key in parents:
            if not isinstance(node.get(key), dict):
                node[key] = {}
            node = node[key]
        node[last] = value
    if profile_settings(profile) == "deepq":
        raw = deepq_spec(raw, experiment)
    if profile in SEMIGRADIENT_PROFILES:
        raw = semigradient_spec(raw)
    return parse_spec(raw)


def semigradient_spec(raw: dict[str, Any]) -> dict[str, Any]:
    """
    A spec whose DBRM and p-norm runs stop the gradient at the target (``residual_weight=0``), the rest unchanged.

    :param raw: the spec, as read from its YAML file (resized, with its profile's settings)
    :return: a new spec
    """
    raw = json.loads(json.dumps(raw))
    grid = raw.get("grid") or {}
    if "residual_weight" in grid:
        raise SpecError(f"sweep {raw.get('name')!r} varies the residual weight: not one of a semi-gradient profile's")
    algos = grid.get("algo", [])
    hyperparams = raw.setdefault("hyperparams", {})
    for algo in SEMIGRADIENT_ALGOS:
        if algo in (algos if isinstance(algos, list) else [algos]):
            hyperparams[algo] = {**(hyperparams.get(algo) or {}), "residual_weight": 0.0}
    return raw


def only_envs(spec: SweepSpec, envs: Collection[str] | None) -> SweepSpec:
    """
    A sweep cut down to the runs (and datasets) of some environments.

    :param spec: the sweep
    :param envs: environment ids (``None``: all)
    :return: the sweep with only those runs
    """
    if envs is None:
        return spec
    runs = [run for run in spec.runs if run.env_id in envs]
    return replace(spec, runs=runs, datasets=[dataset for dataset in spec.datasets if dataset.env_id in envs])


def experiment_envs(experiments: Iterable[str], profile: str) -> list[str]:
    """
    The environments the runs of some experiments train on, in the order of their specs.

    :param experiments: names from :data:`EXPERIMENTS`
    :param profile: the profile
    :return: the environment ids
    """
    names = [name for experiment in experiments for name in experiment_sweeps(experiment)]
    return list(dict.fromkeys(run.env_id for name in names for run in profile_spec(name, profile).runs))


def hyperparameter(run: RunConfig | DatasetConfig, key: str) -> Any:
    """
    A run's (or a dataset's collector's) hyperparameter: the spec's value, else what the run is built with where the
    spec leaves it out (the thesis's settings for DBRM and its subclasses, else the algorithm's default).

    :param run: the run or dataset
    :param key: the constructor's keyword
    :return: the value
    """
    settings = thesis_settings(ALGORITHMS[run.algo], run.hyperparams)
    if key in settings:
        return settings[key]
    return inspect.signature(ALGORITHMS[run.algo]).parameters[key].default
