"""
The winners of fleet studies on seeds no trial used: ``heldout`` trains, ``heldout-report`` compares.

``python -m sb3_dbrm.zoo heldout --algo ALGO --env ENV [-conf FILE] --label NAME --out CSV`` trains the file's entry
for the env (``-conf``: the zoo's default file for the algorithm when not given) on the fleet, one member per
held-out seed (:data:`~sb3_dbrm.zoo.fleet_trials.HELD_OUT_SEEDS`, 1000 to 1019, unless ``--seeds``), for the entry's
``n_timesteps`` (or ``-n``), and evaluates each member at the end with the thesis's protocol (``--eval-episodes``
episodes, 100 by default, ε = 0.02). Its rows (one per seed: the final mean return) replace the CSV's rows of the
same label and env.

``python -m sb3_dbrm.zoo heldout-report CSV --compare A B [--out FILE]`` writes, per env, each arm's IQM with its
95% stratified-bootstrap CI and its mean with its bootstrap CI, and arm A against arm B: the IQM difference with its
CI, the probability of improvement P(A > B), a two-sided permutation test of the difference of means, and the
verdict (:func:`verdict`), beside rl-zoo3's published score of its tuned DQN (:data:`ZOO_DQN_SCORES`). The
statistics are :mod:`sb3_dbrm.reports.stats`' (rliable's definitions), as the project's claims use them.
"""

import argparse
import csv
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml
from torch import nn

from sb3_dbrm.experiments.speed import cpu_model
from sb3_dbrm.fleet import Fleet, FleetEvaluation
from sb3_dbrm.reports.stats import (
    iqm_ci,
    iqm_difference_ci,
    mean_ci,
    permutation_test,
    probability_of_improvement_ci,
)
from sb3_dbrm.zoo.fleet_trials import (
    EVAL_EPSILON,
    EVAL_MAX_EPISODE_STEPS,
    FLEET_SAMPLERS,
    HELD_OUT_SEEDS,
    TRIAL_SEED_START,
    UNSUPPORTED_ZOO_KEYS,
    fleet_hyperparams,
)
from sb3_dbrm.zoo.registry import ZOO_ALGOS, hyperparams_path
from sb3_dbrm.zoo.validation import ZooConfigError

# rl-zoo3's benchmark (its benchmark.md): the final mean return of its tuned DQN at the budgets of its dqn.yml
ZOO_DQN_SCORES = {"CartPole-v1": 500.0, "Acrobot-v1": -76.6, "MountainCar-v0": -100.8}
FIELDS = ["label", "algo", "env", "conf", "seed", "timesteps", "final_return", "train_seconds", "cpu"]
# Entry keys that are rl-zoo3's, not the constructor's
ZOO_ONLY_KEYS = ("n_timesteps", "n_envs", "monitor_kwargs", "env_kwargs")


def default_conf(algo: str) -> Path:
    """The file ``train`` reads for ``algo`` without ``-conf``: this project's, or rl-zoo3's own (its tuned DQN)."""
    if algo in ZOO_ALGOS:
        return hyperparams_path(algo)
    import rl_zoo3

    return Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"


def read_entry(conf: Path, env_id: str) -> dict[str, Any]:
    """
    The file's entry for the env, its strings evaluated as rl-zoo3 evaluates them (``policy_kwargs``).

    :param conf: a hyperparameter file
    :param env_id: the env id
    :return: the entry
    :raises ZooConfigError: for a missing file or entry, or what the fleet does not apply
    """
    if not conf.is_file():
        raise ZooConfigError(f"-conf {conf}: no such file")
    entries = yaml.safe_load(conf.read_text()) or {}
    if env_id not in entries:
        raise ZooConfigError(f"-conf {conf}: no entry for {env_id}; its entries: {', '.join(entries)}")
    entry = dict(entries[env_id])
    given = sorted(key for key in UNSUPPORTED_ZOO_KEYS if entry.get(key) not in (None, False, {}, []))
    if given or entry.get("n_envs", 1) != 1:
        raise ZooConfigError(f"-conf {conf}: {env_id}: the fleet steps one bare env per member (the entry has {given})")
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(entry.get(key), str):
            entry[key] = eval(entry[key], {"nn": nn, "dict": dict})  # as rl-zoo3 does
    if isinstance(entry.get("train_freq"), list):
        entry["train_freq"] = tuple(entry["train_freq"])
    return entry


def train_heldout(
    algo: str,
    env_id: str,
    conf: Path,
    seeds: Sequence[int] = HELD_OUT_SEEDS,
    n_timesteps: int | None = None,
    eval_episodes: int = 100,
    label: str | None = None,
    device: str = "auto",
) -> list[dict[str, Any]]:
    """
    Train the entry on ``seeds`` as one fleet and evaluate each member at the end (the thesis's protocol).

    :param algo: the fleet's algorithm
    :param env_id: the env id
    :param conf: the hyperparameter file
    :param seeds: the members' seeds
    :param n_timesteps: steps (default: the entry's ``n_timesteps``)
    :param eval_episodes: episodes of the final evaluation, per member
    :param label: the arm's name in the rows (default: the algorithm)
    :param device: the fleet's device
    :return: one row per seed (:data:`FIELDS`)
    """
    entry = read_entry(conf, env_id)
    steps = int(n_timesteps if n_timesteps is not None else entry.get("n_timesteps", 0))
    if steps < 1:
        raise ZooConfigError(f"-conf {conf}: {env_id} has no n_timesteps; give -n")
    noise_level = float((entry.get("env_kwargs") or {}).get("noise_level", 0.0))
    kwargs = fleet_hyperparams(algo, {k: v for k, v in entry.items() if k not in ZOO_ONLY_KEYS}, f"-conf {conf}: {env_id}")
    evaluation = FleetEvaluation(
        env_id, n_evals=2, n_episodes=eval_episodes, epsilon=EVAL_EPSILON, max_episode_steps=EVAL_MAX_EPISODE_STEPS
    )
    try:
        fleet = Fleet(algo, env_id, seeds=list(seeds), noise_level=noise_level, device=device, **kwargs)
    except (ValueError, TypeError) as error:
        raise ZooConfigError(f"-conf {conf}: {env_id}: {error}") from None
    start = time.perf_counter()
    try:
        fleet.learn(steps, evaluation=evaluation)
    finally:
        fleet.close()
    seconds = time.perf_counter() - start
    return [
        {
            "label": label or algo,
            "algo": algo,
            "env": env_id,
            "conf": conf.name,
            "seed": seed,
            "timesteps": steps,
            "final_return": float(evaluations[-1][1].mean),
            "train_seconds": round(seconds, 1),
            "cpu": cpu_model(),
        }
        for seed, evaluations in zip(seeds, evaluation.evaluations, strict=True)
    ]


def read_rows(path: Path) -> list[dict[str, str]]:
    """The CSV's rows (none for a missing file)."""
    if not path.is_file():
        return []
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Replace the CSV's rows of the same label and env by ``rows``."""
    replaced = {(str(row["label"]), str(row["env"])) for row in rows}
    kept = [row for row in read_rows(path) if (row["label"], row["env"]) not in replaced]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows([*kept, *rows])
    tmp.replace(path)


def _seeds(text: list[str]) -> list[int]:
    seeds: list[int] = []
    for item in text:
        low, sep, high = item.partition("-")
        try:
            seeds += list(range(int(low), int(high) + 1)) if sep else [int(item)]
        except ValueError:
            raise ZooConfigError(f"--seeds {item}: expected integers or ranges such as 1000-1019") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ZooConfigError(f"--seeds must be distinct non-negative integers (got {' '.join(text)})")
    return seeds


def main(argv: list[str]) -> int:
    """``heldout``: an entry trained on the held-out seeds on the fleet, one final return per seed."""
    parser = argparse.ArgumentParser(prog="sb3-dbrm-zoo heldout", description=main.__doc__)
    parser.add_argument("--algo", required=True, choices=list(FLEET_SAMPLERS))
    parser.add_argument("--env", required=True)
    parser.add_argument("-conf", "--conf-file", type=Path, help="hyperparameter file (default: train's for the algo)")
    parser.add_argument(
        "--seeds",
        nargs="+",
        default=[f"{HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}"],
        help=f"seeds or ranges (default {HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}, which no trial uses)",
    )
    parser.add_argument("-n", "--n-timesteps", type=int, help="steps (default: the entry's n_timesteps)")
    parser.add_argument("--eval-episodes", type=int, default=100, help="episodes of the final evaluation per seed")
    parser.add_argument("--label", help="the arm's name in the CSV (default: the algo)")
    parser.add_argument("--out", type=Path, required=True, help="the CSV (rows of the same label and env are replaced)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--num-threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args(argv)
    for flag, value in (("-n/--n-timesteps", args.n_timesteps), ("--eval-episodes", args.eval_episodes)):
        if value is not None and value < 1:
            raise ZooConfigError(f"{flag} must be an integer >= 1 (got {value})")
    seeds = _seeds(args.seeds)
    trial_seeds = [seed for seed in seeds if seed >= TRIAL_SEED_START]
    if trial_seeds:
        print(f"warning: seeds {trial_seeds[:5]}... are trial seeds (>= {TRIAL_SEED_START}), not held out")
    th.set_num_threads(args.num_threads)
    conf = args.conf_file or default_conf(args.algo)
    rows = train_heldout(args.algo, args.env, conf, seeds, args.n_timesteps, args.eval_episodes, args.label, args.device)
    write_rows(args.out, rows)
    returns = np.array([row["final_return"] for row in rows])
    print(
        f"{rows[0]['label']} on {args.env}: {len(rows)} seeds, {rows[0]['timesteps']} steps, final returns "
        f"mean {returns.mean():.2f}, {rows[0]['train_seconds']} s; written to {args.out}"
    )
    return 0


def verdict(difference: Any, a: str, b: str) -> str:
    """
    The comparison's verdict from the IQM difference's 95% CI: A above or below B when the CI excludes 0 (below: by
    how much), else no difference shown.

    :param difference: :func:`~sb3_dbrm.reports.stats.iqm_difference_ci` of A and B
    :param a: arm A's label
    :param b: arm B's label
    :return: the verdict
    """
    if difference.low > 0:
        return f"{a} above {b}"
    if difference.high < 0:
        return f"{a} below {b}, by {-difference.value:.1f} (IQM)"
    return "no difference shown (the CI covers 0)"


def report_lines(rows: list[dict[str, str]], a: str, b: str) -> list[str]:
    """
    The held-out comparison as Markdown: per env, a table of the arms and the comparison of A with B.

    :param rows: the CSV's rows
    :param a: arm A's label
    :param b: arm B's label
    :return: the lines
    """
    envs = list(dict.fromkeys(row["env"] for row in rows))
    lines = [
        "| env | arm | seeds | steps | IQM [95% CI] | mean [95% CI] | rl-zoo3 tuned DQN (published) |",
        "|---|---|---:|---:|---|---|---:|",
    ]
    comparisons = [
        "",
        f"| env | IQM({a}) − IQM({b}) [95% CI] | P({a} > {b}) [95% CI] | permutation test, difference of means | verdict |",
        "|---|---|---|---|---|",
    ]
    for env_id in envs:
        by_label: dict[str, np.ndarray] = {}
        for label in dict.fromkeys(row["label"] for row in rows if row["env"] == env_id):
            chosen = [row for row in rows if row["env"] == env_id and row["label"] == label]
            values = np.array([float(row["final_return"]) for row in chosen])
            by_label[label] = values
            published = ZOO_DQN_SCORES.get(env_id, math.nan)
            lines.append(
                f"| {env_id} | {label} | {len(values)} | {chosen[0]['timesteps']} | {iqm_ci(values)} | {mean_ci(values)} "
                f"| {published} |"
            )
        if a in by_label and b in by_label:
            difference = iqm_difference_ci(by_label[a], by_label[b])
            improvement = probability_of_improvement_ci(by_label[a], by_label[b])
            test = permutation_test(by_label[a], by_label[b])
            comparisons.append(
                f"| {env_id} | {difference} | {improvement} | {test.statistic:+.1f}, {test} | {verdict(difference, a, b)} |"
            )
    return [*lines, *comparisons]


def report_main(argv: list[str]) -> int:
    """``heldout-report``: the held-out returns of two arms compared per env."""
    parser = argparse.ArgumentParser(prog="sb3-dbrm-zoo heldout-report", description=report_main.__doc__)
    parser.add_argument("csv", type=Path, help="the CSV of heldout")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"), required=True, help="two labels: A against B")
    parser.add_argument("--out", type=Path, help="write the Markdown there too")
    args = parser.parse_args(argv)
    rows = read_rows(args.csv)
    if not rows:
        raise ZooConfigError(f"{args.csv}: no rows (run heldout first)")
    labels = {row["label"] for row in rows}
    missing = [label for label in args.compare if label not in labels]
    if missing:
        raise ZooConfigError(f"--compare: no rows labelled {', '.join(missing)}; the CSV has {', '.join(sorted(labels))}")
    text = "\n".join(report_lines(rows, *args.compare)) + "\n"
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0
