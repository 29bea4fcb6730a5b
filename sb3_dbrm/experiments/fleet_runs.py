"""
The sweep's runs on the fleet engine: the grid's runs that can share a fleet train together in one process.

Runs share a fleet when they differ only in their seed and in the fleet's per-member keys (noise level, ``p``,
``residual_weight``, ``learning_rate``): same sweep, mode, algorithm, environment, run length, training
episodes' time limit, evaluation protocol and other hyperparameters. A group whose runs form a full grid of
variants × seeds is one fleet; otherwise each variant is a fleet of its seeds. Every run keeps its own folder,
written as :mod:`sb3_dbrm.experiments.runs` writes it (config, TensorBoard, evaluations, model, tidy results,
done marker last), so reports, resumption and ``--engine sb3`` read and mix them alike. A fleet holds the locks
of all its runs' folders while it trains and checkpoints under ``<root>/<sweep>/.fleets/<group>``: a killed
sweep restarted with the same command resumes each fleet from its last checkpoint, which is deleted once
every run of the fleet is marked done. DSBRM's runs go to fleets on the envs that step as numpy batches
(:data:`~sb3_dbrm.fleet.envs.BATCHED_ENV_IDS`), whose fleets draw its second samples; on others they train alone.
"""

import hashlib
import json
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th

from sb3_dbrm import DSBRM
from sb3_dbrm.common.diagnostics import value_calibration
from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig
from sb3_dbrm.experiments.results import tidy_rows, write_csv
from sb3_dbrm.experiments.runs import Outcome, load_dataset, make_env, model_kwargs, run_folder
from sb3_dbrm.experiments.storage import (
    CONFIG_FILE,
    DONE_FILE,
    atomic_save_model,
    atomic_write_bytes,
    atomic_write_json,
    is_done,
    task_lock,
    wipe,
)
from sb3_dbrm.fleet import Fleet, FleetEvaluation
from sb3_dbrm.fleet.envs import BATCHED_ENV_IDS
from sb3_dbrm.fleet.fleet import ALGORITHMS as FLEET_ALGORITHMS
from sb3_dbrm.fleet.fleet import CHECKPOINT_FILE, SUPPORTED_HYPERPARAMS, VARY_KEYS

FLEETS_FOLDER = ".fleets"
# checkpoints per run: a killed fleet loses at most a tenth of its work
CHECKPOINTS_PER_RUN = 10


@dataclass(frozen=True)
class FleetGroup:
    """
    Runs trained as one fleet: ``variants`` × ``seeds``, variant-major, in ``runs``' order.

    :param runs: the runs, member k being ``runs[k]``
    :param vary: per-variant values of the varied keys
    :param seeds: the seeds of each variant
    """

    runs: tuple[RunConfig, ...]
    vary: dict[str, list[Any]]
    seeds: tuple[int, ...]

    @property
    def group_id(self) -> str:
        """A stable name for the group's checkpoint folder."""
        text = json.dumps(sorted(run.run_id for run in self.runs))
        return f"{self.runs[0].algo}_{hashlib.sha256(text.encode()).hexdigest()[:12]}"

    def checkpoint_dir(self, root: str | os.PathLike) -> Path:
        """The folder of the fleet's checkpoint under the output root."""
        return Path(root) / self.runs[0].sweep / FLEETS_FOLDER / self.group_id


def fleet_supports(run: RunConfig) -> bool:
    """Whether the fleet engine can train this run (otherwise the sweep trains it as one SB3 model)."""
    if run.algo not in FLEET_ALGORITHMS:
        return False
    if issubclass(FLEET_ALGORITHMS[run.algo], DSBRM) and run.env_id not in BATCHED_ENV_IDS:
        return False  # its second samples come from a batched fleet env's sample_next
    policy, kwargs = model_kwargs(run.hyperparams)
    if policy != "MlpPolicy" or set(kwargs) - set(SUPPORTED_HYPERPARAMS):
        return False
    return not callable(kwargs.get("learning_rate"))


def _shared_key(run: RunConfig) -> str:
    """Everything that members of one fleet share (not the seed, not the varied keys)."""
    hyperparams = {key: value for key, value in run.hyperparams.items() if key not in VARY_KEYS}
    described = {
        "sweep": run.sweep,
        "mode": run.mode,
        "algo": run.algo,
        "env": run.env_id,
        "n_timesteps": run.n_timesteps,
        "max_episode_steps": run.max_episode_steps,
        "best_checkpoint_freq": run.best_checkpoint_freq,
        "hyperparams": hyperparams,
        "eval": (run.n_evals, run.eval_episodes, run.eval_epsilon, run.eval_max_episode_steps, run.eval_replace_time_limit),
    }
    return json.dumps(described, sort_keys=True, default=repr)


def _variant(run: RunConfig) -> tuple[tuple[str, Any], ...]:
    values = {"noise_level": run.noise_level}
    values.update({key: run.hyperparams[key] for key in VARY_KEYS if key in run.hyperparams})
    return tuple(sorted(values.items()))


def group_runs(runs: list[RunConfig]) -> list[FleetGroup]:
    """
    Split runs into fleets (see the module's docstring).

    :param runs: runs the fleet engine supports
    :return: the groups, in the runs' first-appearance order
    """
    by_key: dict[str, list[RunConfig]] = {}
    for run in runs:
        by_key.setdefault(_shared_key(run), []).append(run)
    groups = []
    for members in by_key.values():
        variants = list(dict.fromkeys(_variant(run) for run in members))
        seeds = list(dict.fromkeys(run.seed for run in members))
        index = {(_variant(run), run.seed): run for run in members}
        if len(index) == len(variants) * len(seeds) == len(members):
            parts = [(variants, seeds)]
        else:  # not a full grid: one fleet per variant
            parts = [([variant], [run.seed for run in members if _variant(run) == variant]) for variant in variants]
        for part_variants, part_seeds in parts:
            ordered = tuple(index[(variant, seed)] for variant in part_variants for seed in part_seeds)
            keys = [key for key, _ in part_variants[0]]
            vary = {key: [dict(variant)[key] for variant in part_variants] for key in keys}
            # a key with one value is shared, not varied
            vary = {key: values for key, values in vary.items() if len(set(map(repr, values))) > 1}
            groups.append(FleetGroup(ordered, vary, tuple(part_seeds)))
    return groups


def execute_fleet(group: FleetGroup, root: str) -> list[Outcome]:
    """
    Train a group's runs as one fleet, unless finished or held elsewhere; each run's folder marked done last.

    :param group: the runs
    :param root: the output root
    :return: one outcome per run
    """
    start = time.perf_counter()
    th.set_num_threads(1)

    def work(done: list[bool]) -> list[Outcome]:
        if any(done):  # another engine finished some meanwhile: run the others alone
            return [
                outcome
                for sub in group_runs([run for run, finished in zip(group.runs, done, strict=True) if not finished])
                for outcome in _execute_held(sub, root, time.perf_counter())
            ]
        return _execute_held(group, root, start)

    return with_held_folders("run", [run.run_id for run in group.runs], [run_folder(root, run) for run in group.runs], work)


def with_held_folders(
    kind: str, task_ids: list[str], folders: list[Path], work: Callable[[list[bool]], list[Outcome]]
) -> list[Outcome]:
    """
    Hold the lock of every folder of a fleet's tasks and call ``work`` with which are done, the locks held.

    :param kind: ``run`` or ``dataset``
    :param task_ids: the tasks' ids, one per folder
    :param folders: the tasks' folders
    :param work: called with one "done" flag per folder unless some folder is held by another runner (every
        task "busy") or all are done (every task "skipped")
    :return: one outcome per task
    """
    with ExitStack() as stack:
        held = [stack.enter_context(task_lock(folder)) for folder in folders]
        if not all(held):
            return [Outcome(kind, task_id, "busy") for task_id in task_ids]
        done = [is_done(folder) for folder in folders]
        if all(done):
            return [Outcome(kind, task_id, "skipped") for task_id in task_ids]
        return work(done)


def _execute_held(group: FleetGroup, root: str, start: float) -> list[Outcome]:
    folders = [run_folder(root, run) for run in group.runs]
    checkpoint_dir = group.checkpoint_dir(root)
    if not (checkpoint_dir / CHECKPOINT_FILE).exists():
        for folder, run in zip(folders, group.runs, strict=True):
            wipe(folder)  # what a killed attempt left
            atomic_write_json(folder / CONFIG_FILE, run.to_dict())
    try:
        summaries, earlier = _train_fleet(group, root, folders, checkpoint_dir)
    except Exception as error:
        for folder in folders:
            atomic_write_bytes(folder / "error.txt", traceback.format_exc().encode())
        message = f"{type(error).__name__}: {error}"
        return [Outcome("run", run.run_id, "failed", time.perf_counter() - start, error=message) for run in group.runs]
    # this attempt's wall clock and the earlier attempts' up to the checkpoint it resumed from
    fleet_seconds = time.perf_counter() - start + earlier
    # each run's share of the fleet's wall clock, so that a sweep's runs sum to the time it took, not K times it
    seconds = fleet_seconds / len(group.runs)
    outcomes = []
    for folder, run, summary in zip(folders, group.runs, summaries, strict=True):
        marker = {"summary": summary, "seconds": seconds, "host": socket.gethostname(), "pid": os.getpid()}
        marker.update(finished_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"), engine="fleet", fleet=group.group_id)
        marker["fleet_seconds"] = fleet_seconds
        atomic_write_json(folder / DONE_FILE, marker)
        outcomes.append(Outcome("run", run.run_id, "done", seconds, summary))
    # every run is marked done: the checkpoint (buffers included, up to hundreds of MB) has no more use
    shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return outcomes


def _train_fleet(
    group: FleetGroup, root: str, folders: list[Path], checkpoint_dir: Path
) -> tuple[list[dict[str, Any]], float]:
    first = group.runs[0]
    _, kwargs = model_kwargs({key: value for key, value in first.hyperparams.items() if key not in group.vary})
    fleet = Fleet(
        first.algo,
        first.env_id,
        seeds=list(group.seeds),
        vary=dict(group.vary) or None,
        noise_level=0.0 if "noise_level" in group.vary else first.noise_level,
        names=[run.run_id for run in group.runs],
        device="cpu",
        max_episode_steps=first.max_episode_steps,
        best_checkpoint_freq=first.best_checkpoint_freq if first.mode == "online" else None,
        **kwargs,
    )
    evaluation = FleetEvaluation(
        first.env_id,
        n_evals=first.n_evals,
        n_episodes=first.eval_episodes,
        epsilon=first.eval_epsilon,
        max_episode_steps=first.eval_max_episode_steps,
        replace_time_limit=first.eval_replace_time_limit,
        log_paths=[folder / "evaluations.npz" for folder in folders],
    )
    common: dict[str, Any] = dict(
        evaluation=evaluation,
        tensorboard_log=[folder / "tb" for folder in folders],
        checkpoint_dir=checkpoint_dir,
        checkpoint_interval=max(1, first.n_timesteps // CHECKPOINTS_PER_RUN),
    )
    diagnostics: list[dict[str, float]] = [{} for _ in group.runs]
    if first.mode == "online":
        fleet.learn(first.n_timesteps, log_interval=1_000, **common)
        for member, gap in enumerate(fleet.replay_action_gaps()):
            diagnostics[member]["action_gap"] = float(gap)
    else:
        configs: list[DatasetConfig] = []
        for run in group.runs:
            assert run.dataset is not None  # an offline run names its dataset
            configs.append(run.dataset)
        ids = [config.dataset_id for config in configs]
        loaded = {config.dataset_id: load_dataset(config, root) for config in configs}
        # one shared dataset is stored once, not once per member
        datasets = next(iter(loaded.values())) if len(loaded) == 1 else [loaded[dataset_id] for dataset_id in ids]
        log_interval = max(1, min(1_000, first.n_timesteps // (first.n_evals - 1)))
        fleet.learn_offline(datasets, first.n_timesteps, log_interval=log_interval, **common)
    summaries = []
    for member, (run, folder) in enumerate(zip(group.runs, folders, strict=True)):
        model = fleet.member(member)
        atomic_save_model(model, folder / "model.zip")
        # mc0 in the training episodes' env, as the SB3 engine measures it
        calibration_env = make_env(run.env_id, run.noise_level, run.max_episode_steps)
        calibration = value_calibration(model, calibration_env, n_episodes=10, seed=10_000 * run.seed)
        diagnostics[member].update(q0=calibration.q0, mc0=calibration.mc0)
        terminations = fleet.terminations[member] if run.mode == "online" else None
        rows = tidy_rows(run, evaluation.evaluations[member], fleet.logs.frame(member), terminations, diagnostics[member])
        write_csv(rows, folder / "results.csv")
        summaries.append({key: rows[-1][key] for key in ("timestep", "mc_return", "ci_low", "ci_high")})
    fleet.close()
    return summaries, fleet.seconds_before
