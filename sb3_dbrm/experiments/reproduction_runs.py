"""
The runs of a reproduction: its sweeps trained together on one pool of workers, their finished runs' rows, counts
and minutes read from their folders or from the output folder's record, the record written as each task ends,
and a progress bar per experiment. :class:`~sb3_dbrm.experiments.reproduction.Reproduction` adds the sections.
"""

import time
from collections.abc import Collection, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd
from rich.progress import Progress, TaskID

from sb3_dbrm.envs.chain import LEARNING_RATE as CHAIN_LEARNING_RATE
from sb3_dbrm.experiments.configs import SweepSpec
from sb3_dbrm.experiments.profiles import experiment_sweeps, only_envs, profile_spec
from sb3_dbrm.experiments.record import Record, same_evaluations, write_record
from sb3_dbrm.experiments.results import collect_results
from sb3_dbrm.experiments.runner import DEFAULT_ENGINE, SweepReport, run_sweeps
from sb3_dbrm.experiments.runs import Outcome, dataset_folder, run_folder
from sb3_dbrm.experiments.settings import CHAIN_UPDATES
from sb3_dbrm.experiments.storage import DONE_FILE, is_done, read_json


def _describe_spec(spec: SweepSpec, raw: dict[str, Any]) -> str:
    seeds = raw["grid"].get("seed", [0])
    text = f"{len(spec.runs)} runs, seeds {seeds}, n_timesteps {raw['n_timesteps']}"
    if raw.get("dataset"):
        text += f", dataset {raw['dataset'].get('n_steps')} transitions"
    return text


def _seconds(folder: Path) -> float:
    """The wall-clock seconds a finished run or dataset recorded (its share of its fleet's)."""
    return float(read_json(folder / DONE_FILE).get("seconds", 0.0))


class ReproductionRuns:
    """
    The runs of the experiments of one profile in one folder: its sweeps trained, and their finished runs read.

    :param out: the output folder (``REPORT.md`` and the figures; sweeps under ``out/runs``)
    :param profile: ``quick``, ``thesis`` or ``smoke``
    :param workers: parallel runs
    :param executor: ``process`` or ``ray``
    :param address: Ray cluster address
    :param engine: ``fleet`` or ``sb3``
    :param train: run the sweeps' unfinished runs; ``False`` reports on the runs finished so far, training nothing
    :param envs: train only the runs of these environments (``None``: all); the report covers every run finished

    The runs finished are those done under ``out/runs`` and those of the output folder's record
    (:mod:`~sb3_dbrm.experiments.record`: ``results.csv`` and the files beside it, committed where the run folders
    are not), which are not trained again unless a section needs a model that is gone.
    """

    def __init__(
        self,
        out: Path,
        profile: str,
        workers: int,
        executor: str = "process",
        address: str | None = None,
        engine: str = DEFAULT_ENGINE,
        train: bool = True,
        envs: Collection[str] | None = None,
    ):
        self.out, self.profile, self.workers, self.executor, self.address = out, profile, workers, executor, address
        self.engine, self.train = engine, train
        self.envs = None if envs is None else set(envs)
        self.root = out / "runs"
        self.done: dict[str, tuple[int, int]] = {}  # sweep -> (finished runs, runs)
        self.finished: dict[str, set[str]] = {}  # sweep -> the run ids finished (in folders or in the record)
        # a started rich display with a bar per experiment (runs done of its runs), which the sweeps advance
        self.display: Progress | None = None
        self.bars: dict[str, TaskID] = {}
        self.frames: dict[str, pd.DataFrame] = {}
        self.descriptions: dict[str, str] = {}
        self.seconds: dict[str, float] = {}
        self.run_seconds: dict[str, float] = {}
        self.specs: dict[str, SweepSpec] = {}
        self.chain_updates, self.chain_lr = CHAIN_UPDATES, CHAIN_LEARNING_RATE
        self.record = Record.read(out)
        self.reports: dict[str, SweepReport] = {}  # the sweeps trained by this invocation
        self.recorded: dict[str, set[str]] = {}  # sweep -> the run ids taken from the record, not from folders
        self.run_seconds_by_run: dict[tuple[str, str], float] = {}
        self.bias: pd.DataFrame | None = None
        self.drift_frame: pd.DataFrame | None = None
        # runs trained again for their models whose evaluations differ from the recorded ones (sweep, run_id)
        self.mismatches: list[tuple[str, str]] = []

    def sweep(self, name: str) -> pd.DataFrame:
        """
        Run (or resume) a sweep, unless only reporting or trained already (:meth:`train_sweeps`), and return the
        tidy results of its finished runs.

        :param name: a key of :data:`SPEC_FILES`
        :return: the rows of its finished runs (of this profile's spec only)
        """
        if name not in self.descriptions:
            spec = self._prepare(name)
            if self.train and name not in self.reports:
                self.train_sweeps([name])
            self._collect(name)
            n_done = self.done[name][0]
            from_record = f" ({len(self.recorded[name])} from results.csv)" if self.recorded[name] else ""
            if self.train:
                reused = f"{self.reports[name].n_skipped + len(self.recorded[name])} runs reused{from_record}"
            else:
                self.seconds[name] = 0.0
                reused = f"report only, {n_done} runs done{from_record}"
            self.descriptions[name] = _describe_spec(spec, spec.raw) + f"; {reused}"
        return self.frames[name]

    def _prepare(self, name: str) -> SweepSpec:
        """A sweep's spec, and which of its runs are taken from the record (finished there, not in a folder)."""
        if name not in self.specs:
            spec = self.specs[name] = profile_spec(name, self.profile)
            in_folders = {run.run_id for run in spec.runs if is_done(run_folder(self.root, run))}
            self.recorded[name] = self.record.finished(spec) - in_folders
        return self.specs[name]

    def train_sweeps(self, names: Iterable[str]) -> None:
        """
        Run the unfinished runs of several sweeps together, on one pool of workers
        (:func:`~sb3_dbrm.experiments.runner.run_sweeps`), writing the record as each task ends and once more at
        the end; fail loudly if any failed.

        A sweep's minutes are then the wall clock from the start until its last task ended.

        :param names: keys of :data:`SPEC_FILES`; those trained already are left out
        """
        names = [name for name in dict.fromkeys(names) if name not in self.reports]
        if not names:
            return
        specs = [self._prepare(name) for name in names]
        todo = [
            only_envs(replace(spec, runs=[run for run in spec.runs if run.run_id not in self.recorded[name]]), self.envs)
            for name, spec in zip(names, specs, strict=True)
        ]
        reports = self._train(names, todo)
        for name, report in zip(names, reports, strict=True):
            self.reports[name], self.seconds[name] = report, report.seconds
            self._collect(name)
        self.write_record()  # the sweeps' new runs go to the record at once, not only with the report
        failed = [(name, report.failed) for name, report in zip(names, reports, strict=True) if report.failed]
        if failed:
            name, outcomes = failed[0]
            raise RuntimeError(f"{name}: {len(outcomes)} runs failed: {outcomes[0].error}")

    def _train(self, names: list[str], specs: list[SweepSpec], advance: bool = True):  # -> list[runner.SweepReport]
        """
        Run the unfinished runs of ``specs`` (sweeps or some of their runs) on one pool of workers.

        :param names: the specs' keys of :data:`SPEC_FILES`
        :param specs: the runs to train
        :param advance: count them on the experiments' bars (not for recorded runs trained again: counted already)
        """
        keys = {spec.name: name for name, spec in zip(names, specs, strict=True)}
        return run_sweeps(
            specs,
            self.root,
            self.workers,
            self.executor,
            self.address,
            engine=self.engine,
            display=self.display,
            on_outcome=(lambda sweep, outcome: self._advance(keys[sweep], outcome)) if advance else None,
            on_task=(lambda sweep: self._record_progress(keys[sweep])) if advance else None,
        )

    def _record_progress(self, name: str) -> None:
        """
        A task of sweep ``name`` has ended: write the record with its finished runs at once.

        So a sitting that ends without warning (the machine taken back, the run folder with it) leaves in
        ``results.csv`` every run finished until then, ready to commit, instead of only what the last complete
        invocation wrote.
        """
        self._collect(name)
        self.write_record()

    def _collect(self, name: str) -> None:
        """The rows, counts and seconds of a sweep's finished runs: from their folders, else from the record."""
        spec = self.specs[name]
        in_folders = {run.run_id for run in spec.runs if is_done(run_folder(self.root, run))}
        self.recorded[name] -= in_folders
        # only this profile's runs: the folder may hold others' (a quick report written where thesis runs are)
        frames = [
            collect_results(self.root / spec.name, sorted(in_folders)),
            self.record.rows(spec.name, self.recorded[name]),
        ]
        frames = [frame for frame in frames if not frame.empty]
        self.frames[name] = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
        self.finished[name] = in_folders | self.recorded[name]
        self.done[name] = (len(self.finished[name]), len(spec.runs))
        # each run's and dataset's wall clock: from its folder when done there, else from the record (runs.csv)
        datasets = {run.dataset.dataset_id: run.dataset for run in spec.runs if run.dataset is not None}
        tasks = [((spec.name, run.run_id), run_folder(self.root, run)) for run in spec.runs]
        tasks += [((spec.name, f"dataset:{key}"), dataset_folder(self.root, dataset)) for key, dataset in datasets.items()]
        for key, folder in tasks:
            if is_done(folder):
                self.run_seconds_by_run[key] = _seconds(folder)
            elif key in self.record.seconds:
                self.run_seconds_by_run[key] = self.record.seconds[key]
        self.run_seconds[name] = sum(value for (sweep, _), value in self.run_seconds_by_run.items() if sweep == spec.name)

    def run_minutes(self, name: str) -> str:
        """
        The report's "minutes, sum over runs" of a sweep (or of a step with no runs: its own minutes).

        :param name: a key of :data:`SPEC_FILES`, or ``chain``, ``bias``, ``drift``
        :return: the minutes, with ``(k of n runs timed)`` where some finished runs have no recorded wall clock
            (runs recorded before ``runs.csv`` existed), or ``not recorded`` where none has
        """
        if name not in self.specs:
            return f"{self.seconds.get(name, 0.0) / 60:.1f}"
        spec, n_done = self.specs[name], self.done[name][0]
        timed = sum((spec.name, run.run_id) in self.run_seconds_by_run for run in spec.runs)
        if n_done and not timed:
            return "not recorded"
        minutes = f"{self.run_seconds[name] / 60:.1f}"
        return minutes + (f" ({timed} of {n_done} runs timed)" if timed < n_done else "")

    def with_models(self, name: str, run_ids: set[str]) -> bool:
        """
        Make sure the final models of some runs of a sweep are on disk, training again the recorded ones.

        A recorded run trained again must give its recorded evaluations (training is deterministic per seed on
        the CPU); one that does not is kept, with its new rows, and listed in :attr:`mismatches`.

        :param name: a key of :data:`SPEC_FILES` (swept already)
        :param run_ids: the runs
        :return: ``False`` if some model is missing and this reproduction does not train (``--report-only``)
        """
        spec = self.specs[name]
        missing = [run for run in spec.runs if run.run_id in run_ids and not is_done(run_folder(self.root, run))]
        if not missing:
            return True
        if not self.train:
            return False
        recorded = self.record.rows(spec.name, {run.run_id for run in missing})
        start = time.perf_counter()
        (report,) = self._train([name], [replace(spec, runs=missing)], advance=False)
        if report.failed:
            raise RuntimeError(f"{name}: {len(report.failed)} runs failed: {report.failed[0].error}")
        self.seconds[name] += time.perf_counter() - start
        self._collect(name)
        trained = self.frames[name]
        for run in missing:
            old = recorded[recorded["run_id"] == run.run_id]
            if len(old) and not same_evaluations(trained[trained["run_id"] == run.run_id], old):
                self.mismatches.append((spec.name, run.run_id))
        return True

    def write_record(self) -> None:
        """
        Write the output folder's record: what this invocation reported, and what the record held of the rest.

        A sweep of this invocation replaces its rows; the record's rows of other sweeps (experiments not in this
        invocation) are kept, so that ``reproduce noise`` does not drop the on-policy rows a later report needs.
        """
        swept = {self.specs[name].name for name in self.frames}
        kept = self.record.results
        if not kept.empty:
            kept = kept[~kept["sweep"].isin(swept)]
        frames = [frame for frame in (kept, *self.frames.values()) if not frame.empty]
        results = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
        seconds = {key: value for key, value in self.record.seconds.items() if key[0] not in swept}
        seconds.update(self.run_seconds_by_run)
        bias = self.record.bias
        if self.bias is not None and bias.empty:
            bias = self.bias
        elif self.bias is not None:
            measured = set(zip(self.bias["sweep"], self.bias["run_id"], strict=True))
            others = bias[[key not in measured for key in zip(bias["sweep"], bias["run_id"], strict=True)]]
            bias = pd.concat([frame for frame in (others, self.bias) if not frame.empty], ignore_index=True)
        write_record(self.out, results, seconds, bias, self.drift_frame)

    def add_bars(self, experiments: list[str]) -> None:
        """
        A bar per experiment on :attr:`display`: the runs of its sweeps done, of all of them.

        :param experiments: names from :data:`EXPERIMENTS` (the chain MDP, with no runs, gets none)
        """
        assert self.display is not None
        for experiment in experiments:
            specs = [profile_spec(name, self.profile) for name in experiment_sweeps(experiment)]
            runs = [run for spec in specs for run in spec.runs]
            if runs:
                recorded = {(spec.name, run_id) for spec in specs for run_id in self.record.finished(spec)}
                n_done = sum((run.sweep, run.run_id) in recorded or is_done(run_folder(self.root, run)) for run in runs)
                self.bars[experiment] = self.display.add_task(experiment, total=len(runs), completed=n_done)

    def _advance(self, name: str, outcome: Outcome) -> None:
        """A run of sweep ``name`` has finished: one more done on the bar of every experiment that reads it."""
        if self.display is None or outcome.kind != "run" or outcome.status not in ("done", "skipped"):
            return
        for experiment, task in self.bars.items():
            if name in experiment_sweeps(experiment):
                self.display.advance(task)
