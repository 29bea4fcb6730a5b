"""
``python -m sb3_dbrm run SPEC``: run a sweep's grid in parallel, resumably.

Each run works in its own folder under a lock and marks itself done last, so a finished run is never
redone, a sweep killed and restarted with the same command redoes only its unfinished runs, and runners
sharing an output folder split the runs between them. Offline sweeps collect their datasets first (each
once, shared by the runs that train on it); each fleet or run starts training as soon as its datasets are
collected, while others are still being collected. See ``docs/experiments.md``.
"""

import argparse
import json
import os
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_dbrm.common.checks import int_at_least, output_folder
from sb3_dbrm.experiments.fleet_datasets import DatasetGroup, execute_dataset_fleet, fleet_collects, group_datasets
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
    """

    outcomes: list[Outcome]
    n_skipped: int
    results_path: Path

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

    def completed(self) -> Iterator[Result]:
        """Each task's result as it finishes, until none is left."""
        while self.queue:
            function, task, root = self.queue.popleft()
            yield function(task, root)


class _PendingPool:
    """Tasks running elsewhere (worker processes, Ray), each result taken as it finishes; tasks may be added meanwhile."""

    def __init__(self) -> None:
        self.pending: dict[Any, Task] = {}

    def _finished(self) -> Iterable[Any]:
        """Wait for one or more pending handles to finish, and return them."""
        raise NotImplementedError

    def _result(self, handle: Any) -> Result:
        raise NotImplementedError

    def completed(self) -> Iterator[Result]:
        """Each task's result as it finishes, until none is left (tasks submitted meanwhile included)."""
        while self.pending:
            for handle in self._finished():
                task = self.pending.pop(handle)
                try:
                    yield self._result(handle)
                except Exception as error:  # the worker died (a task's own errors come back as outcomes)
                    yield _lost(task, error)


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
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    if executor not in EXECUTORS:
        raise ValueError(f"`executor` must be one of {EXECUTORS} (got {executor!r})")
    if workers < 1:
        raise ValueError(f"`workers` must be >= 1 (got {workers})")
    if engine not in ENGINES:
        raise ValueError(f"`engine` must be one of {ENGINES} (got {engine!r})")
    check_existing_runs(spec, root)
    root = os.path.abspath(root)  # workers (and Ray nodes) may run elsewhere
    sweep_folder = Path(root) / spec.name
    sweep_folder.mkdir(parents=True, exist_ok=True)
    import yaml

    atomic_write_bytes(sweep_folder / "spec.yml", yaml.safe_dump(spec.raw, sort_keys=False).encode())

    pending_runs: list[RunConfig] = [run for run in spec.runs if not is_done(run_folder(root, run))]
    n_skipped = len(spec.runs) - len(pending_runs)
    needed = {run.dataset.dataset_id: run.dataset for run in pending_runs if run.dataset is not None}
    pending_datasets = [dataset for dataset in needed.values() if not is_done(dataset_folder(root, dataset))]

    console = display.console if display is not None else Console(stderr=True, quiet=not progress, soft_wrap=True)
    console.print(
        f"sweep {spec.name}: {len(spec.runs)} runs, {n_skipped} finished before, {len(pending_runs)} to run"
        + (f", {len(pending_datasets)} datasets to collect" if pending_datasets else "")
        + f" ({engine} engine, {executor}, {workers} workers) -> {sweep_folder}"
    )
    outcomes: list[Outcome] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    n_tasks = len(pending_runs) + len(pending_datasets)
    with (
        # nothing to run: no pool (nor Ray) to start
        _executor(executor if n_tasks else "process", min(workers, max(n_tasks, 1)), address) as pool,
        (
            Progress(*columns, console=console, transient=False, disable=not progress)
            if display is None
            else nullcontext(display)
        ) as bar,
    ):
        task = bar.add_task(spec.name, total=n_tasks)

        def record(stream: Iterable[Outcome | list[Outcome]]) -> None:
            for item in stream:
                for outcome in item if isinstance(item, list) else [item]:
                    outcomes.append(outcome)
                    bar.advance(task)
                    bar.console.print(f"[{len(outcomes)}/{n_tasks}] {_describe(outcome)}")
                    if on_outcome is not None:
                        on_outcome(outcome)

        # Datasets first: the runs that share one then start together instead of waiting on its lock
        # on the fleet engine the datasets that differ only in their seed are collected as one fleet
        fleet_datasets = [dataset for dataset in pending_datasets if engine == "fleet" and fleet_collects(dataset)]
        for group in group_datasets(fleet_datasets, spec.name):
            pool.submit(execute_dataset_fleet, group, root)
        for dataset in pending_datasets:
            if dataset not in fleet_datasets:
                pool.submit(execute_dataset, dataset, root)
        # each fleet (each single run) starts once its datasets are collected, while others still are
        unsettled = {dataset.dataset_id for dataset in pending_datasets}
        failed: set[str] = set()
        fleet_runs = [run for run in pending_runs if engine == "fleet" and fleet_supports(run)]
        # (runs, whether they train as a fleet), each entry submitted once all its datasets are settled
        waiting: list[tuple[tuple[RunConfig, ...], bool]] = [(group.runs, True) for group in group_runs(fleet_runs)]
        waiting += [((run,), False) for run in pending_runs if run not in fleet_runs]

        def release() -> None:
            """Submit the waiting fleets and runs whose datasets are all settled (those of failed ones fail)."""
            ready, still = [], []
            for entry in waiting:
                (still if any(needs(run, unsettled) for run in entry[0]) else ready).append(entry)
            waiting[:] = still
            for run in (run for runs, _ in ready for run in runs if needs(run, failed)):
                assert run.dataset is not None
                record([Outcome("run", run.run_id, "failed", error=f"its dataset {run.dataset.dataset_id} failed")])
            # the fleets first: the largest tasks, so that the single runs fill the workers' gaps after them
            fleets = [run for runs, fleet in ready if fleet for run in runs if not needs(run, failed)]
            for group in group_runs(fleets):
                pool.submit(execute_fleet, group, root)
            for runs, fleet in ready:
                if not fleet and not needs(runs[0], failed):
                    pool.submit(execute_run, runs[0], root)

        release()  # the runs that need no dataset to be collected
        for item in pool.completed():
            record([item])
            for outcome in item if isinstance(item, list) else [item]:
                if outcome.kind == "dataset":
                    unsettled.discard(outcome.task_id)
                    if outcome.status == "failed":
                        failed.add(outcome.task_id)
            if waiting:
                release()
        if display is not None:  # the caller's display goes on without this sweep's bar
            bar.remove_task(task)

    results_path = sweep_folder / RESULTS_FILE
    write_csv(collect_results(sweep_folder, [run.run_id for run in spec.runs]), results_path)
    counts = {status: sum(o.status == status for o in outcomes) for status in ("done", "skipped", "busy", "failed")}
    console.print(
        f"sweep {spec.name}: {counts['done']} done, {counts['skipped'] + n_skipped} finished before, "
        f"{counts['busy']} held by another runner, {counts['failed']} failed; results in {results_path}"
    )
    return SweepReport(outcomes, n_skipped, results_path)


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
