"""
``python -m sb3_dbrm run SPEC``: run a sweep's grid in parallel, resumably.

Each run works in its own folder under a lock and marks itself done last, so a finished run is never
redone, a sweep killed and restarted with the same command redoes only its unfinished runs, and runners
sharing an output folder split the runs between them. Offline sweeps collect their datasets first (each
once, shared by the runs that train on it); each fleet or run starts training as soon as its datasets are
collected, while others are still being collected. See ``docs/experiments.md``.
"""

import argparse
import heapq
import itertools
import json
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_dbrm.common.checks import int_at_least, output_folder
from sb3_dbrm.experiments.fleet_datasets import (
    DatasetGroup,
    execute_dataset_fleet,
    fleet_collects,
    group_datasets,
    learned_source,
)
from sb3_dbrm.experiments.fleet_runs import FleetGroup, execute_fleet, fleet_supports, group_runs
from sb3_dbrm.experiments.pool import process_pool
from sb3_dbrm.experiments.results import RESULTS_FILE, collect_results, write_csv
from sb3_dbrm.experiments.runs import Outcome, dataset_folder, execute_dataset, execute_run, run_folder
from sb3_dbrm.experiments.spec import DatasetConfig, RunConfig, SpecError, SweepSpec, load_spec
from sb3_dbrm.experiments.storage import CONFIG_FILE, atomic_write_bytes, is_done, read_json

if TYPE_CHECKING:
    from rich.progress import Progress

EXECUTORS = ("process", "ray")
ENGINES = ("fleet", "sb3")
DEFAULT_ENGINE = "fleet"


@dataclass(frozen=True)
class SweepReport:
    """
    What a sweep did.

    :param outcomes: one per task run now (runs finished before are counted in ``n_skipped``)
    :param n_skipped: runs already finished before this sweep started
    :param results_path: the sweep's tidy results (all its finished runs)
    :param seconds: wall clock from the start of the call that ran it to its last task's end (0 if none ran)
    """

    outcomes: list[Outcome]
    n_skipped: int
    results_path: Path
    seconds: float = 0.0

    @property
    def failed(self) -> list[Outcome]:
        """The tasks that failed."""
        return [outcome for outcome in self.outcomes if outcome.status == "failed"]


def check_existing_runs(spec: SweepSpec, root: str | os.PathLike) -> None:
    """
    Refuse a spec whose finished runs in ``root`` were made with a different configuration.

    :param spec: the spec
    :param root: the output root
    :raises SpecError: naming the run and the keys that differ
    """
    for run in spec.runs:
        folder = run_folder(root, run)
        if not is_done(folder) or not (folder / CONFIG_FILE).exists():
            continue
        existing = read_json(folder / CONFIG_FILE)
        wanted = json.loads(json.dumps(run.to_dict(), default=str))
        if existing != wanted:
            changed = sorted(key for key in set(existing) | set(wanted) if existing.get(key) != wanted.get(key))
            raise SpecError(
                f"{folder} is a finished run made with another configuration (differs in: {', '.join(changed)}); "
                "give the sweep another name or use another --out"
            )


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


# a task's function gives one outcome (a run, a dataset) or several (a fleet's runs)
Result = Outcome | list[Outcome]
Task = RunConfig | DatasetConfig | FleetGroup | DatasetGroup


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
def _executor(executor: str, workers: int, address: str | None) -> Iterator[Pool]:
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


def _describe(outcome: Outcome) -> str:
    text = f"{outcome.status:<7} {outcome.kind} {outcome.task_id}"
    if outcome.status == "done" and outcome.kind == "run":
        summary = outcome.summary
        text += f": return {summary['mc_return']:.1f} [{summary['ci_low']:.1f}, {summary['ci_high']:.1f}]"
        text += f" at {summary['timestep']} steps"
    elif outcome.status == "done":
        text += f": {outcome.summary['n_steps']} transitions, {outcome.summary['n_episodes']} episodes"
    elif outcome.status == "busy":
        text += ": another runner holds it"
    elif outcome.status == "failed":
        text += f": {outcome.error}"
    if outcome.seconds:
        text += f" ({outcome.seconds:.1f}s)"
    return text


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


@dataclass
class _Sweep:
    """A sweep's share of a :func:`run_sweeps` call: its pending work, the fleets and runs waiting, what came back."""

    spec: SweepSpec
    pending_runs: list[RunConfig]
    pending_datasets: list[DatasetConfig]
    waiting: list[tuple[tuple[RunConfig, ...], bool]]  # (runs, whether they train as a fleet), not yet ready
    outcomes: list[Outcome]
    n_tasks: int
    seconds: float = 0.0


def run_sweep(
    spec: SweepSpec,
    root: str | os.PathLike,
    workers: int = 1,
    executor: str = "process",
    address: str | None = None,
    progress: bool = True,
    engine: str = DEFAULT_ENGINE,
    display: "Progress | None" = None,
    on_outcome: Callable[[Outcome], None] | None = None,
) -> SweepReport:
    """
    Run the spec's unfinished runs (and the datasets they need), then write the sweep's tidy results.

    :param spec: the parsed spec (:func:`~sb3_dbrm.experiments.spec.load_spec`)
    :param root: the output root; the sweep writes to ``<root>/<name>`` (and ``<root>/datasets``)
    :param workers: parallel tasks (local processes; with Ray, the CPUs of a local Ray instance)
    :param executor: ``process`` (a local process pool) or ``ray``
    :param address: with Ray, the cluster's address (``auto`` or ``HOST:PORT``); ``None`` starts a local instance
    :param progress: show a progress bar over the tasks and one line per finished task
    :param engine: ``fleet`` (the runs that can share a fleet train together, and the datasets that differ only in
        their seed are collected together, one fleet per task) or ``sb3`` (one SB3 model per run or dataset and
        task); runs and datasets the fleet does not support are SB3 models either way
    :param display: a started ``rich`` progress display to show this sweep's bar and lines in, and to take the bar
        out of when done (the caller's, with bars of its own); ``None``: a display of its own, shown if ``progress``
    :param on_outcome: called with each task's outcome (a fleet's: one per run) as it comes
    :return: the report
    """
    callback = None if on_outcome is None else (lambda _, outcome: on_outcome(outcome))
    (report,) = run_sweeps([spec], root, workers, executor, address, progress, engine, display, callback)
    return report


def run_sweeps(
    specs: list[SweepSpec],
    root: str | os.PathLike,
    workers: int = 1,
    executor: str = "process",
    address: str | None = None,
    progress: bool = True,
    engine: str = DEFAULT_ENGINE,
    display: "Progress | None" = None,
    on_outcome: Callable[[str, Outcome], None] | None = None,
    on_task: Callable[[str], None] | None = None,
) -> list[SweepReport]:
    """
    Run several sweeps' unfinished runs (and the datasets they need) on one pool of workers, then write each
    sweep's tidy results.

    The sweeps' tasks share the workers: a worker that one sweep's last fleet leaves idle takes the next sweep's
    work. A task starts once the datasets it needs are collected (a dataset needed by several sweeps is collected
    once, by the first); a collection fleet whose collectors start where another collection's end (its
    :func:`~sb3_dbrm.experiments.fleet_datasets.learned_source`) waits for that one instead of learning the same
    again. Of the tasks ready, collections start first, then the largest (:func:`task_order`).

    :param specs: the parsed specs, with distinct names
    :param root: the output root; each sweep writes to ``<root>/<name>`` (and ``<root>/datasets``)
    :param workers: parallel tasks (local processes; with Ray, the CPUs of a local Ray instance)
    :param executor: ``process`` (a local process pool) or ``ray``
    :param address: with Ray, the cluster's address (``auto`` or ``HOST:PORT``); ``None`` starts a local instance,
        else every ready task is handed to the cluster at once
    :param progress: show a progress bar per sweep over its tasks and one line per finished task
    :param engine: ``fleet`` or ``sb3`` (:func:`run_sweep`)
    :param display: a started ``rich`` progress display to show the sweeps' bars and lines in, and to take the bars
        out of when done; ``None``: a display of its own, shown if ``progress``
    :param on_outcome: called with the sweep's name and each task's outcome (a fleet's: one per run) as it comes
    :param on_task: called with the sweep's name once a task's outcomes are all in (a fleet's runs at once), before
        the next task starts
    :return: one report per spec, in order; a report's ``seconds`` is the wall clock until its sweep's last task ended
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if executor not in EXECUTORS:
        raise ValueError(f"`executor` must be one of {EXECUTORS} (got {executor!r})")
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1 (got {workers})")
    if engine not in ENGINES:
        raise ValueError(f"`engine` must be one of {ENGINES} (got {engine!r})")
    names = [spec.name for spec in specs]
    if len(set(names)) < len(names):
        raise ValueError(f"`specs` must have distinct names (got {names})")
    for spec in specs:
        check_existing_runs(spec, root)
    root = os.path.abspath(root)  # workers (and Ray nodes) may run elsewhere
    console = display.console if display is not None else Console(stderr=True, quiet=not progress, soft_wrap=True)
    import yaml

    sweeps: list[_Sweep] = []
    claimed: set[str] = set()  # datasets an earlier sweep of the call collects
    for spec in specs:
        sweep_folder = Path(root) / spec.name
        sweep_folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(sweep_folder / "spec.yml", yaml.safe_dump(spec.raw, sort_keys=False).encode())
        pending_runs = [run for run in spec.runs if not is_done(run_folder(root, run))]
        needed = {run.dataset.dataset_id: run.dataset for run in pending_runs if run.dataset is not None}
        pending_datasets = [
            dataset for key, dataset in needed.items() if key not in claimed and not is_done(dataset_folder(root, dataset))
        ]
        claimed.update(dataset.dataset_id for dataset in pending_datasets)
        fleet_runs = [run for run in pending_runs if engine == "fleet" and fleet_supports(run)]
        waiting = [(group.runs, True) for group in group_runs(fleet_runs)]
        waiting += [((run,), False) for run in pending_runs if run not in fleet_runs]
        n_tasks = len(pending_runs) + len(pending_datasets)
        sweeps.append(_Sweep(spec, pending_runs, pending_datasets, waiting, [], n_tasks))
        n_skipped = len(spec.runs) - len(pending_runs)
        console.print(
            f"sweep {spec.name}: {len(spec.runs)} runs, {n_skipped} finished before, {len(pending_runs)} to run"
            + (f", {len(pending_datasets)} datasets to collect" if pending_datasets else "")
            + f" ({engine} engine, {executor}, {workers} workers) -> {sweep_folder}"
        )
    n_tasks = sum(sweep.n_tasks for sweep in sweeps)
    # tasks running at once: the workers' number, so that the runner, not the pool's queue, picks the next one
    # (a Ray cluster's own CPUs decide there)
    limit = n_tasks if executor == "ray" and address is not None else workers
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    start = time.perf_counter()
    with (
        # nothing to run: no pool (nor Ray) to start
        _executor(executor if n_tasks else "process", min(workers, max(n_tasks, 1)), address) as pool,
        (
            Progress(*columns, console=console, transient=False, disable=not progress)
            if display is None
            else nullcontext(display)
        ) as bar,
    ):
        bars = [bar.add_task(sweep.spec.name, total=sweep.n_tasks) for sweep in sweeps]
        n_outcomes = 0

        def record(index: int, items: Iterable[Outcome]) -> None:
            nonlocal n_outcomes
            sweep = sweeps[index]
            for outcome in items:
                sweep.outcomes.append(outcome)
                sweep.seconds = time.perf_counter() - start
                n_outcomes += 1
                bar.advance(bars[index])
                bar.console.print(f"[{n_outcomes}/{n_tasks}] {_describe(outcome)}")
                if on_outcome is not None:
                    on_outcome(sweep.spec.name, outcome)

        ready: list[tuple[tuple[int, int, int], int, Callable[[Any, str], Result], Task]] = []
        numbers = itertools.count()
        owner: dict[int, int] = {}  # id() of a task running -> its sweep

        def make_ready(index: int, function: Callable[[Any, str], Result], task: Task) -> None:
            heapq.heappush(ready, (task_order(task, next(numbers)), index, function, task))

        # the collections first: the runs that share a dataset then start together instead of waiting on its lock;
        # on the fleet engine the datasets that differ only in their seed are collected as one fleet
        unsettled = set(claimed)
        held: list[tuple[int, DatasetGroup, set[str]]] = []  # collection fleets waiting for their collectors' source
        for index, sweep in enumerate(sweeps):
            fleet_datasets = [d for d in sweep.pending_datasets if engine == "fleet" and fleet_collects(d)]
            for group in group_datasets(fleet_datasets, sweep.spec.name):
                sources = waits_for(group, unsettled)
                if sources:
                    held.append((index, group, sources))
                else:
                    make_ready(index, execute_dataset_fleet, group)
            for dataset in sweep.pending_datasets:
                if dataset not in fleet_datasets:
                    make_ready(index, execute_dataset, dataset)
        failed: set[str] = set()

        def release() -> None:
            """Make ready the collections, fleets and runs whose datasets are settled (those of failed ones fail)."""
            still_held = []
            for index, group, sources in held:
                if sources & unsettled:
                    still_held.append((index, group, sources))
                else:  # its source collected (or failed: it then learns its collectors itself)
                    make_ready(index, execute_dataset_fleet, group)
            held[:] = still_held
            for index, sweep in enumerate(sweeps):
                ready_runs: list[tuple[tuple[RunConfig, ...], bool]] = []
                still: list[tuple[tuple[RunConfig, ...], bool]] = []
                for entry in sweep.waiting:
                    (still if any(needs(run, unsettled) for run in entry[0]) else ready_runs).append(entry)
                sweep.waiting[:] = still
                for run in (run for runs, _ in ready_runs for run in runs if needs(run, failed)):
                    assert run.dataset is not None
                    error = f"its dataset {run.dataset.dataset_id} failed"
                    record(index, [Outcome("run", run.run_id, "failed", error=error)])
                fleets = [run for runs, fleet in ready_runs if fleet for run in runs if not needs(run, failed)]
                for fleet_group in group_runs(fleets):
                    make_ready(index, execute_fleet, fleet_group)
                for runs, fleet in ready_runs:
                    if not fleet and not needs(runs[0], failed):
                        make_ready(index, execute_run, runs[0])

        def submit() -> None:
            """Start the first tasks ready, up to the limit of tasks running at once."""
            while ready and len(owner) < limit:
                _, index, function, task = heapq.heappop(ready)
                owner[id(task)] = index
                pool.submit(function, task, root)

        release()  # the runs that need no dataset to be collected
        submit()
        for task, item in pool.completed():
            items = item if isinstance(item, list) else [item]
            index = owner.pop(id(task))
            record(index, items)
            if on_task is not None:
                on_task(sweeps[index].spec.name)
            for outcome in items:
                if outcome.kind == "dataset":
                    unsettled.discard(outcome.task_id)
                    if outcome.status == "failed":
                        failed.add(outcome.task_id)
            if held or any(sweep.waiting for sweep in sweeps):
                release()
            submit()
        if display is not None:  # the caller's display goes on without these sweeps' bars
            for bar_task in bars:
                bar.remove_task(bar_task)

    reports = []
    for sweep in sweeps:
        spec = sweep.spec
        results_path = Path(root) / spec.name / RESULTS_FILE
        write_csv(collect_results(Path(root) / spec.name, [run.run_id for run in spec.runs]), results_path)
        counts = {status: sum(o.status == status for o in sweep.outcomes) for status in ("done", "skipped", "busy", "failed")}
        n_skipped = len(spec.runs) - len(sweep.pending_runs)
        console.print(
            f"sweep {spec.name}: {counts['done']} done, {counts['skipped'] + n_skipped} finished before, "
            f"{counts['busy']} held by another runner, {counts['failed']} failed; results in {results_path}"
        )
        reports.append(SweepReport(sweep.outcomes, n_skipped, results_path, sweep.seconds))
    return reports


def main(argv: list[str] | None = None) -> int:
    """
    Command line: ``python -m sb3_dbrm run SPEC [--out DIR] [--workers N] [--executor process|ray] [--address A]``.

    :param argv: arguments (without the command)
    :return: exit status: 0 when every run finished, 1 when some failed, 2 for a bad spec or arguments
    """
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dbrm run",
        description="Run a sweep's grid of runs in parallel, resumably (see docs/experiments.md).",
    )
    parser.add_argument("spec", help="the sweep's YAML spec")
    parser.add_argument("--out", type=output_folder, default="results", help="output root (default: results)")
    parser.add_argument(
        "--workers", type=int_at_least(1), default=os.cpu_count() or 1, help="parallel runs (default: CPU count)"
    )
    parser.add_argument("--executor", choices=EXECUTORS, default="process", help="local process pool (default) or Ray")
    parser.add_argument("--address", default=None, help="Ray cluster address, auto or HOST:PORT (default: a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar nor per-run lines")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help=f"fleet: runs that can share a fleet train in lockstep in one process; sb3: one model per run "
        f"(default: {DEFAULT_ENGINE})",
    )
    args = parser.parse_args(argv)
    if args.address is not None and args.executor != "ray":
        parser.error("--address is for --executor ray")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            print("error: --executor ray needs Ray: pip install 'sb3-dbrm[ray]'", file=sys.stderr)
            return 2
    try:
        spec = load_spec(args.spec)
        report = run_sweep(
            spec, args.out, args.workers, args.executor, args.address, progress=not args.no_progress, engine=args.engine
        )
    except SpecError as error:  # raised before anything is written
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 1 if report.failed else 0
