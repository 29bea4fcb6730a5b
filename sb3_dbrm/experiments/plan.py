"""
The planned compute of a reproduction: the work left in each sweep and its expected wall time at the measured
rates (printed by :mod:`~sb3_dbrm.experiments.plan_table`).
"""

import os
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, replace
from pathlib import Path

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig, SweepSpec
from sb3_dbrm.experiments.fleet_datasets import (
    DatasetGroup,
    fleet_collects,
    fleet_source,
    group_datasets,
    learned_source,
)
from sb3_dbrm.experiments.fleet_runs import FleetGroup, fleet_supports, group_runs
from sb3_dbrm.experiments.profiles import experiment_sweeps, hyperparameter, only_envs, profile_spec
from sb3_dbrm.experiments.rates import (
    FLEET_ACTING_RATE,
    FLEET_OFFLINE_RATE,
    FLEET_ONLINE_RATE,
    SB3_OFFLINE_RATE,
    SB3_ONLINE_RATE,
    fleet_rate,
)
from sb3_dbrm.experiments.record import Record
from sb3_dbrm.experiments.runs import dataset_folder, run_folder
from sb3_dbrm.experiments.storage import is_done
from sb3_dbrm.experiments.tasks import PlannedTask, schedule, task_order, waits_for
from sb3_dbrm.fleet.progress import read_progress


def online_updates(run: RunConfig | DatasetConfig, n_steps: int) -> int:
    """
    The gradient steps an online learner makes in ``n_steps`` env steps: after ``learning_starts``, ``gradient_steps``
    every ``train_freq`` steps (``train_freq`` in episodes counted as steps).

    :param run: the run, or the dataset whose collector learns
    :param n_steps: env steps
    :return: gradient steps
    """
    train_freq = hyperparameter(run, "train_freq")
    every = int(train_freq[0] if isinstance(train_freq, list | tuple) else train_freq)
    gradient_steps = int(hyperparameter(run, "gradient_steps"))
    per_update = every if gradient_steps < 0 else gradient_steps  # -1: as many as env steps collected
    return max(0, n_steps - int(hyperparameter(run, "learning_starts"))) // every * per_update


@dataclass(frozen=True)
class SweepPlan:
    """
    What is left of one sweep and how long it should take.

    :param experiment: the first experiment (of those asked) that needs the sweep
    :param sweep: the sweep's name (its folder)
    :param n_runs: its runs
    :param n_done: its runs finished before
    :param agent_steps: env steps left, of its unfinished runs and of the datasets they need collected
    :param gradient_steps: gradient steps left, online and offline, datasets' collectors included
    :param n_datasets: datasets to collect
    :param seconds: the expected wall time at the measured rates, of the sweep alone
    :param fleet_datasets: ids of the datasets it collects on the fleet engine
    :param resumed: fleets (collections and trainings) that resume from a checkpoint: the steps and time are what is
        left of them
    :param tasks: the runner's tasks, for :func:`schedule`
    :param done_after: when its last task ends, all sweeps of the invocation running together (:func:`plan`);
        ``seconds`` until then
    """

    experiment: str
    sweep: str
    n_runs: int
    n_done: int
    agent_steps: int
    gradient_steps: int
    n_datasets: int
    seconds: float
    fleet_datasets: tuple[str, ...] = ()
    resumed: int = 0
    tasks: tuple["PlannedTask", ...] = ()
    done_after: float | None = None

    @property
    def finish(self) -> float:
        """When its last task ends: with the invocation's other sweeps if planned with them, else alone."""
        return self.seconds if self.done_after is None else self.done_after


def _collection_progress(
    groups: list[DatasetGroup], root: str | os.PathLike, learning_steps: Callable[[DatasetConfig], int]
) -> tuple[dict[str, int], dict[str, int], int]:
    """
    The steps that the collection fleets' checkpoints hold (``progress.json``).

    :param groups: the collection fleets
    :param root: the output root
    :param learning_steps: a dataset's learning steps (0 for a collector that starts from another's)
    :return: learning steps done and acting steps done, by dataset id, and the number of fleets that resume
    """
    learned: dict[str, int] = {}
    acted: dict[str, int] = {}
    resumed = 0
    for group in groups:
        progress, first = read_progress(group.checkpoint_dir(root)), group.datasets[0]
        acting = progress is not None and progress.phase == "acting"
        if progress is None or progress.total != (first.n_steps if acting else learning_steps(first)):
            continue  # none, or another collection's (which the fleet refuses to resume)
        resumed += 1
        for dataset in group.datasets:
            learning = learning_steps(dataset)
            learned[dataset.dataset_id] = learning if acting else min(progress.done, learning)
            acted[dataset.dataset_id] = min(progress.done, dataset.n_steps) if acting else 0
    return learned, acted, resumed


def _training_progress(run_groups: list[FleetGroup], root: str | os.PathLike) -> tuple[dict[str, int], int]:
    """
    The steps that the training fleets' checkpoints hold (``progress.json``).

    :param run_groups: the training fleets
    :param root: the output root
    :return: steps done by run id, and the number of fleets that resume
    """
    trained: dict[str, int] = {}
    resumed = 0
    for group in run_groups:
        progress = read_progress(group.checkpoint_dir(root))
        if progress is not None and progress.total == group.runs[0].n_timesteps:
            resumed += 1
            trained.update((run.run_id, min(progress.done, run.n_timesteps)) for run in group.runs)
    return trained, resumed


def plan_sweep(
    experiment: str,
    spec: SweepSpec,
    root: str | os.PathLike,
    workers: int,
    engine: str,
    recorded: Iterable[str] = (),
    collected_before: Iterable[str] = (),
    speed: float = 1.0,
    online_speed: float | None = None,
) -> SweepPlan:
    """
    The work left in a sweep, and its wall time at the rates measured on this machine (an estimate).

    The sweep runner's tasks share ``min(workers, CPUs)`` cores, one each: the datasets first, and each fleet or
    single run as soon as its datasets are done (:func:`schedule`; the plan's ``seconds`` are the sweep's alone,
    :func:`plan` schedules the sweeps of an invocation together, as they run). Evaluations and diagnostics are not
    counted, nor the load of other jobs. On the fleet engine the datasets that differ only in seed are collected
    as one fleet (its learning at the fleet's online rate, its acting at :data:`FLEET_ACTING_RATE`); on the SB3
    engine each dataset is one model, and collecting without learning is counted at the learning rate. A fleet of
    ``trained`` datasets whose collectors' learning is already recorded by fleet-collected ``learning`` datasets
    (done, or collected before it: :func:`~sb3_dbrm.experiments.fleet_datasets.learned_source`) only acts.

    :param experiment: the experiment it is planned for
    :param spec: the sweep
    :param root: the output root (``OUT/runs``): finished runs and datasets there are not counted
    :param workers: parallel tasks
    :param engine: ``fleet`` or ``sb3``
    :param recorded: the run ids finished in the output folder's record (``results.csv``), not counted either
    :param collected_before: ids of the datasets that earlier sweeps collect on the fleet engine
    :param speed: this machine's speed now relative to the measured rates' (:class:`~sb3_dbrm.experiments.speed.Speed`'s
        factor): the times of offline training are divided by it
    :param online_speed: the same for online learning and collecting (``Speed.online_factor``; ``None``: ``speed``)
    :return: the plan
    """
    recorded, before = set(recorded), set(collected_before)
    online_speed = speed if online_speed is None else online_speed
    pending = [run for run in spec.runs if run.run_id not in recorded and not is_done(run_folder(root, run))]
    needed = {run.dataset.dataset_id: run.dataset for run in pending if run.dataset is not None}
    datasets = [dataset for dataset in needed.values() if not is_done(dataset_folder(root, dataset))]
    agent_steps = gradient_steps = 0
    by_fleet = [dataset for dataset in datasets if engine == "fleet" and fleet_collects(dataset)]
    groups = group_datasets(by_fleet, spec.name)

    def has_source(dataset: DatasetConfig) -> bool:
        source = learned_source(dataset)
        return source is not None and (source.dataset_id in before or fleet_source(dataset, root) is not None)

    # the datasets whose fleet starts from the collectors of the same learning: no learning of their own
    reused = {d.dataset_id for group in groups if all(map(has_source, group.datasets)) for d in group.datasets}

    def learning_steps(dataset: DatasetConfig) -> int:
        if dataset.dataset_id in reused:
            return 0
        return dataset.n_steps if dataset.policy == "learning" else dataset.train_timesteps

    # what the fleets' checkpoints hold: a collection or a fleet started before resumes there
    learned, acted, resumed = _collection_progress(groups, root, learning_steps)
    steps_of: dict[str, int] = {}  # each dataset's agent-steps, learning and acting
    for dataset in datasets:
        learning = learning_steps(dataset)
        steps = steps_of[dataset.dataset_id] = learning if dataset.policy == "learning" else learning + dataset.n_steps
        done_learning = learned.get(dataset.dataset_id, 0)
        agent_steps += steps - done_learning - acted.get(dataset.dataset_id, 0)
        gradient_steps += online_updates(dataset, learning) - online_updates(dataset, done_learning)
    # the runner's tasks: the collections (fleets, then single datasets), each with the datasets it settles
    tasks: list[PlannedTask] = []
    for group in groups:
        first, k = group.datasets[0], len(group.datasets)
        learning = learning_steps(first) - learned.get(first.dataset_id, 0)
        acting = 0 if first.policy == "learning" else first.n_steps - acted.get(first.dataset_id, 0)
        group_seconds = k * learning / fleet_rate(FLEET_ONLINE_RATE, k) + k * acting / FLEET_ACTING_RATE
        ids = frozenset(dataset.dataset_id for dataset in group.datasets)
        sources = frozenset(waits_for(group, before))  # an earlier sweep's collection that its collectors start from
        tasks.append(PlannedTask(group_seconds / online_speed, task_order(group, len(tasks)), sources, ids))
    for dataset in datasets:
        if dataset not in by_fleet:
            dataset_seconds = steps_of[dataset.dataset_id] / SB3_ONLINE_RATE[dataset.algo] / online_speed
            tasks.append(
                PlannedTask(dataset_seconds, task_order(dataset, len(tasks)), settles=frozenset([dataset.dataset_id]))
            )
    fleets = [run for run in pending if engine == "fleet" and fleet_supports(run)]
    run_groups = group_runs(fleets)
    trained, resumed_fleets = _training_progress(run_groups, root)
    resumed += resumed_fleets
    for run in pending:
        online, done = run.mode == "online", trained.get(run.run_id, 0)
        agent_steps += run.n_timesteps - done if online else 0
        left = online_updates(run, run.n_timesteps) - online_updates(run, done) if online else run.n_timesteps - done
        gradient_steps += left
    # the trainings, fleets and single runs, each with the datasets it waits for
    for run_group in run_groups:
        online = run_group.runs[0].mode == "online"
        rates = FLEET_ONLINE_RATE if online else FLEET_OFFLINE_RATE
        left = sum(run.n_timesteps - trained.get(run.run_id, 0) for run in run_group.runs)
        group_seconds = left / fleet_rate(rates, len(run_group.runs)) / (online_speed if online else speed)
        needs = frozenset(run.dataset.dataset_id for run in run_group.runs if run.dataset)
        tasks.append(PlannedTask(group_seconds, task_order(run_group, len(tasks)), needs))
    for run in pending:
        if run not in fleets:
            online = run.mode == "online"
            run_seconds = run.n_timesteps / (SB3_ONLINE_RATE if online else SB3_OFFLINE_RATE)[run.algo]
            needs = frozenset([run.dataset.dataset_id] if run.dataset else [])
            tasks.append(PlannedTask(run_seconds / (online_speed if online else speed), task_order(run, len(tasks)), needs))
    seconds = max(schedule(tasks, max(1, min(workers, os.cpu_count() or 1))), default=0.0)
    n_done = len(spec.runs) - len(pending)
    fleet_ids = tuple(dataset.dataset_id for dataset in by_fleet)
    return SweepPlan(
        experiment,
        spec.name,
        len(spec.runs),
        n_done,
        agent_steps,
        gradient_steps,
        len(datasets),
        seconds,
        fleet_ids,
        resumed,
        tuple(tasks),
    )


def plan(
    experiments: list[str],
    profile: str,
    out: str | os.PathLike,
    workers: int,
    engine: str,
    speed: float = 1.0,
    online_speed: float | None = None,
    envs: Collection[str] | None = None,
) -> list[SweepPlan]:
    """
    What the reproduction will run: each sweep of the experiments once, under the first experiment that needs it.

    :param experiments: names from :data:`EXPERIMENTS`
    :param profile: the profile
    :param out: the output folder (runs under ``out/runs``)
    :param workers: parallel tasks
    :param engine: ``fleet`` or ``sb3``
    :param speed: this machine's speed now relative to the measured rates' (offline training's times are divided by it)
    :param online_speed: the same for online learning and collecting (``None``: ``speed``)
    :param envs: plan only the runs of these environments (``None``: all), as ``--env`` trains
    :return: one plan per sweep, in the order they run
    """
    first: dict[str, str] = {}
    for experiment in experiments:
        for name in experiment_sweeps(experiment):
            first.setdefault(name, experiment)
    root, record = Path(out) / "runs", Record.read(out)
    plans: list[SweepPlan] = []
    for name, experiment in first.items():
        spec = only_envs(profile_spec(name, profile), envs)
        before = [dataset for earlier in plans for dataset in earlier.fleet_datasets]
        finished = record.finished(spec)
        plans.append(plan_sweep(experiment, spec, root, workers, engine, finished, before, speed, online_speed))
    # the sweeps run together on one pool (Reproduction.train_sweeps): each done when its last task ends
    tasks = [task for sweep_plan in plans for task in sweep_plan.tasks]
    ends = iter(schedule(tasks, max(1, min(workers, os.cpu_count() or 1))))
    return [replace(p, done_after=max((next(ends) for _ in p.tasks), default=0.0)) for p in plans]
