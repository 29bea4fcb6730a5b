"""
The sweep runner's tasks (a run, a dataset, or a fleet of either) and the order it starts them in; and its schedule
simulated (:func:`schedule`), by which the plan counts the time a reproduction takes.
"""

import heapq
from dataclasses import dataclass

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig
from sb3_dbrm.experiments.fleet_datasets import DatasetGroup, learned_source
from sb3_dbrm.experiments.fleet_runs import FleetGroup
from sb3_dbrm.experiments.runs import Outcome

# a task's function gives one outcome (a run, a dataset) or several (a fleet's runs)
Result = Outcome | list[Outcome]
Task = RunConfig | DatasetConfig | FleetGroup | DatasetGroup


def needs(run: RunConfig, dataset_ids: set[str]) -> bool:
    """Whether a run trains on one of these datasets."""
    return run.dataset is not None and run.dataset.dataset_id in dataset_ids


def task_size(task: Task) -> int:
    """
    A task's work, in steps: the runner starts the largest of the tasks ready first.

    :param task: a run, a dataset, or a fleet of either
    :return: its runs' training steps, or its datasets' transitions and learning steps
    """
    if isinstance(task, FleetGroup):
        return sum(run.n_timesteps for run in task.runs)
    if isinstance(task, DatasetGroup):
        return sum(task_size(dataset) for dataset in task.datasets)
    if isinstance(task, DatasetConfig):
        return task.n_steps + (task.train_timesteps if task.policy == "trained" else 0)
    return task.n_timesteps


def task_order(task: Task, number: int) -> tuple[int, int, int]:
    """
    The runner's order among the tasks ready to start: collections first (they release the trainings), then the
    largest first (so that the small ones fill the workers' gaps at the end), then the order they became ready.

    :param task: a run, a dataset, or a fleet of either
    :param number: the task's number in the order it was made ready
    :return: a key to sort by
    """
    return (0 if isinstance(task, DatasetGroup | DatasetConfig) else 1, -task_size(task), number)


def waits_for(group: DatasetGroup, dataset_ids: set[str]) -> set[str]:
    """
    The datasets among ``dataset_ids`` that a collection fleet starts from: the :func:`learned_source` of its
    ``trained`` datasets, whose collectors it reuses once they are collected instead of learning them again.

    :param group: the collection fleet
    :param dataset_ids: the datasets still to collect
    :return: the ids it waits for
    """
    sources = (learned_source(dataset) for dataset in group.datasets)
    return {source.dataset_id for source in sources if source is not None and source.dataset_id in dataset_ids}


@dataclass(frozen=True)
class PlannedTask:
    """
    One task of the runner as the plan counts it.

    :param seconds: its expected wall time
    :param order: its place among the tasks ready at once (:func:`task_order`)
    :param needs: the datasets it waits for (those no planned task collects are there already)
    :param settles: the datasets it collects
    """

    seconds: float
    order: tuple[int, int, int]
    needs: frozenset[str] = frozenset()
    settles: frozenset[str] = frozenset()


def schedule(tasks: list[PlannedTask], workers: int) -> list[float]:
    """
    The sweep runner's schedule, simulated: when each task ends. A task is ready once the datasets it needs are
    collected; whenever a worker is free it takes the first ready task by ``order``
    (:func:`~sb3_dbrm.experiments.runner.run_sweeps`).

    :param tasks: the tasks, of one sweep or of several run together
    :param workers: parallel tasks
    :return: each task's end, in seconds from the first one's start
    """
    settled_by = [task.settles for task in tasks]
    unsettled: set[str] = set().union(*settled_by)
    waiting = list(range(len(tasks)))
    ready: list[tuple[tuple[int, int, int], int]] = []
    ends = [0.0] * len(tasks)

    def release() -> None:
        for index in [index for index in waiting if not tasks[index].needs & unsettled]:
            waiting.remove(index)
            heapq.heappush(ready, (tasks[index].order, index))

    release()
    running: list[tuple[float, int]] = []  # (end, task)
    now = 0.0
    while ready or running:
        while ready and len(running) < workers:
            _, index = heapq.heappop(ready)
            ends[index] = now + tasks[index].seconds
            heapq.heappush(running, (ends[index], index))
        now, index = heapq.heappop(running)
        unsettled -= settled_by[index]
        release()
    return ends
