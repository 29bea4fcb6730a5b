"""
Where the sweep runner's tasks run: one after the other in this process, in a pool of worker processes, or as Ray
tasks; each pool takes ``function(task, root)`` calls and gives back their outcomes as they finish.
"""

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig
from sb3_dbrm.experiments.fleet_datasets import DatasetGroup
from sb3_dbrm.experiments.fleet_runs import FleetGroup
from sb3_dbrm.experiments.pool import process_pool
from sb3_dbrm.experiments.runs import Outcome
from sb3_dbrm.experiments.tasks import Result, Task

EXECUTORS = ("process", "ray")


def _lost(task: RunConfig | DatasetConfig | FleetGroup | DatasetGroup, error: Exception) -> Outcome | list[Outcome]:
    """The outcome of a task whose worker process died."""
    if isinstance(task, DatasetGroup):
        message = f"worker lost: {type(error).__name__}: {error}"
        return [Outcome("dataset", dataset.dataset_id, "failed", error=message) for dataset in task.datasets]
    if isinstance(task, FleetGroup):
        return [
            Outcome("run", run.run_id, "failed", error=f"worker lost: {type(error).__name__}: {error}") for run in task.runs
        ]
    if isinstance(task, RunConfig):
        return Outcome("run", task.run_id, "failed", error=f"worker lost: {type(error).__name__}: {error}")
    return Outcome("dataset", task.dataset_id, "failed", error=f"worker lost: {type(error).__name__}: {error}")


class _SerialPool:
    """Tasks run one after the other in this process, in the order submitted (tasks may be added meanwhile)."""

    def __init__(self) -> None:
        self.queue: deque[tuple[Callable[[Any, str], Result], Task, str]] = deque()

    def submit(self, function: Callable[[Any, str], Result], task: Task, root: str) -> None:
        self.queue.append((function, task, root))

    def completed(self) -> Iterator[tuple[Task, Result]]:
        """Each task with its result as it finishes, until none is left."""
        while self.queue:
            function, task, root = self.queue.popleft()
            yield task, function(task, root)


class _PendingPool:
    """Tasks running elsewhere (worker processes, Ray), each result taken as it finishes; tasks may be added meanwhile."""

    def __init__(self) -> None:
        self.pending: dict[Any, Task] = {}

    def _finished(self) -> Iterable[Any]:
        """Wait for one or more pending handles to finish, and return them."""
        raise NotImplementedError

    def _result(self, handle: Any) -> Result:
        raise NotImplementedError

    def completed(self) -> Iterator[tuple[Task, Result]]:
        """Each task with its result as it finishes, until none is left (tasks submitted meanwhile included)."""
        while self.pending:
            for handle in self._finished():
                task = self.pending.pop(handle)
                try:
                    result = self._result(handle)
                except Exception as error:  # the worker died (a task's own errors come back as outcomes)
                    result = _lost(task, error)
                yield task, result


class _ProcessPool(_PendingPool):
    """Tasks run by a process pool as its workers free up, in the order submitted."""

    def __init__(self, pool: ProcessPoolExecutor) -> None:
        super().__init__()
        self.pool = pool

    def submit(self, function: Callable[[Any, str], Result], task: Task, root: str) -> None:
        self.pending[self.pool.submit(function, task, root)] = task

    def _finished(self) -> Iterable[Future]:
        return wait(list(self.pending), return_when=FIRST_COMPLETED).done

    def _result(self, handle: Future) -> Result:
        return handle.result()


class _RayPool(_PendingPool):
    """Tasks run as Ray tasks of one CPU each."""

    def __init__(self) -> None:
        super().__init__()
        self.remotes: dict[Callable[[Any, str], Result], Any] = {}

    def submit(self, function: Callable[[Any, str], Result], task: Task, root: str) -> None:
        import ray

        remote = self.remotes.setdefault(function, ray.remote(num_cpus=1)(function))
        self.pending[remote.remote(task, root)] = task

    def _finished(self) -> Iterable[Any]:
        import ray

        ready, _ = ray.wait(list(self.pending), num_returns=1)
        return ready

    def _result(self, handle: Any) -> Result:
        import ray

        return ray.get(handle)


Pool = _SerialPool | _ProcessPool | _RayPool


@contextmanager
def task_pool(executor: str, workers: int, address: str | None) -> Iterator[Pool]:
    """A pool to submit ``function(task, root)`` calls to and take their outcomes from as they finish."""
    if executor == "ray":
        import ray

        started_here = not ray.is_initialized()
        if started_here:
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        try:
            yield _RayPool()
        finally:
            if started_here:
                ray.shutdown()
    elif workers == 1:
        yield _SerialPool()
    else:
        with process_pool(workers) as pool:  # one pool for every task
            yield _ProcessPool(pool)
