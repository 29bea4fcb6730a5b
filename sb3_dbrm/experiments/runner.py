"""
The sweep runner: a sweep's grid (or several sweeps' together) run in parallel, resumably.

Each run works in its own folder under a lock and marks itself done last, so a finished run is never
redone, a sweep killed and restarted with the same command redoes only its unfinished runs, and runners
sharing an output folder split the runs between them. Offline sweeps collect their datasets first (each
once, shared by the runs that train on it); each fleet or run starts training as soon as its datasets are
collected, while others are still being collected. See ``docs/experiments.md``.
"""

import heapq
import itertools
import json
import os
import time
from collections.abc import Callable, Iterable
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_dbrm.experiments.configs import DatasetConfig, RunConfig, SweepSpec
from sb3_dbrm.experiments.executors import EXECUTORS, task_pool
from sb3_dbrm.experiments.fleet_datasets import DatasetGroup, execute_dataset_fleet, fleet_collects, group_datasets
from sb3_dbrm.experiments.fleet_runs import execute_fleet, fleet_supports, group_runs
from sb3_dbrm.experiments.results import RESULTS_FILE, collect_results, write_csv
from sb3_dbrm.experiments.runs import Outcome, dataset_folder, execute_dataset, execute_run, run_folder
from sb3_dbrm.experiments.spec_checks import SpecError
from sb3_dbrm.experiments.storage import CONFIG_FILE, atomic_write_bytes, is_done, read_json
from sb3_dbrm.experiments.tasks import Result, Task, needs, task_order, waits_for

if TYPE_CHECKING:
    from rich.progress import Progress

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
        task_pool(executor if n_tasks else "process", min(workers, max(n_tasks, 1)), address) as pool,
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
