"""
``python -m sb3_dbrm reproduce [EXPERIMENT ...|all] --profile quick|thesis --out DIR``: the thesis's experiments,
figures and claims from one command.

Each experiment is a sweep of the shipped specs (``sb3_dbrm/experiments/specs``), resized by the profile, run
with the resumable sweep runner under ``DIR/runs`` (a rerun of the command redoes only what is unfinished);
then the figures (PNG), the tables and the verdict of each claim go to ``DIR/REPORT.md``. An experiment whose
runs are not all done (``--report-only`` trains nothing and reports on the runs finished so far) says "N of M runs
done" instead of verdicts.
"""

import argparse
import functools
import inspect
import json
import os
import sys
import time
from collections.abc import Callable, Collection, Iterable
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import pandas as pd
import torch as th
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from sb3_dbrm.common.checks import int_at_least, output_folder
from sb3_dbrm.envs.chain import LEARNING_RATE as CHAIN_LEARNING_RATE
from sb3_dbrm.experiments.plan import FLEET_OFFLINE_RATE, FLEET_ONLINE_RATE, SPEED_CHECK_ABOVE, plan, plan_text
from sb3_dbrm.experiments.pool import process_pool
from sb3_dbrm.experiments.profiles import (
    EXPERIMENTS,
    NEEDS,
    PROFILES,
    experiment_envs,
    experiment_sweeps,
    hyperparameter,
    only_envs,
    profile_spec,
)
from sb3_dbrm.experiments.record import KEY, Record, same_evaluations, write_record
from sb3_dbrm.experiments.results import collect_results
from sb3_dbrm.experiments.runs import Outcome, dataset_folder, run_folder
from sb3_dbrm.experiments.spec import ALGORITHMS, RunConfig, SpecError, SweepSpec
from sb3_dbrm.experiments.speed import SPEED_MEMBERS, measure_speed
from sb3_dbrm.experiments.storage import DONE_FILE, is_done, read_json
from sb3_dbrm.experiments.sweep import (
    DEFAULT_ENGINE,
    ENGINES,
    EXECUTORS,
    SweepReport,
    run_sweeps,
)
from sb3_dbrm.experiments.tables import TableError
from sb3_dbrm.reports.sections import steps_text
from sb3_dbrm.reports.stats import CONFIDENCE, N_RESAMPLES

# The analyses beside the sweeps, as the report states them
CHAIN_UPDATES = 60  # full-batch updates of the chain MDP's tables (thesis Fig. 4.4)
DRIFT_ENV, DRIFT_RESTARTS, DRIFT_HORIZON = "Acrobot-v1", 20, 200  # thesis Fig. B.2: trajectories cut at 200 steps


def drift_run(run: RunConfig) -> bool:
    """Whether the drift analysis reads a run: the DBRM agents of :data:`DRIFT_ENV`, on- and off-policy."""
    return run.env_id == DRIFT_ENV and run.algo == "dbrm"


# The runs of its sweeps that an experiment's section reads, where not all of them: the section is complete, and
# written, once those are done
SECTION_RUNS: dict[str, Callable[[RunConfig], bool]] = {"drift": drift_run}
BIAS_STATES = 100  # states per final model at which the determinism check measures the bias term
# the smoke profile tests the pipeline, not the bias term's precision: fewer states
PROFILE_BIAS_STATES = {"smoke": 10}
BIAS_SAVE_EVERY = 20  # bias terms measured between two writes of bias_terms.csv


def _describe_spec(spec: SweepSpec, raw: dict[str, Any]) -> str:
    seeds = raw["grid"].get("seed", [0])
    text = f"{len(spec.runs)} runs, seeds {seeds}, n_timesteps {raw['n_timesteps']}"
    if raw.get("dataset"):
        text += f", dataset {raw['dataset'].get('n_steps')} transitions"
    return text


@functools.cache
def policy_defaults(algo: str, env_id: str) -> dict[str, Any]:
    """
    The keyword arguments an algorithm's ``MlpPolicy`` is built with when ``policy_kwargs`` leaves them out.

    :param algo: a key of :data:`ALGORITHMS`
    :param env_id: the env (its spaces)
    :return: the policy's constructor parameters (``net_arch``, ``activation_fn``, the Q-head options, ...)
    """
    env = gym.make(env_id)
    try:
        policy_class = ALGORITHMS[algo].policy_aliases["MlpPolicy"]
        with th.random.fork_rng(devices=[]):  # its initial weights draw from torch's generator: leave it as it was
            policy = policy_class(env.observation_space, env.action_space, lambda _: 1e-3)  # type: ignore[call-arg]
    finally:
        env.close()
    return policy._get_constructor_parameters()


def _setting_text(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, type):  # an activation: as the specs name it
        return value.__name__.lower()
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return json.dumps(value) if isinstance(value, list | dict) else str(value)


def _settings(run: RunConfig) -> dict[str, Any]:
    """A run's training settings by name: algorithm, run length, time limit, hyperparameters (dicts' keys one by one)."""
    settings: dict[str, Any] = {
        "algorithm": ALGORITHMS[run.algo].__name__,
        "n_timesteps": run.n_timesteps,
        "max_episode_steps": run.max_episode_steps or gym.spec(run.env_id).max_episode_steps,
    }
    for key, value in run.hyperparams.items():
        if isinstance(value, dict):
            settings.update({f"{key}.{name}": item for name, item in value.items()})
        else:
            settings[key] = value
    return settings


def setting_changes(base: SweepSpec, variant: SweepSpec) -> dict[str, dict[str, list[tuple[str | None, str]]]]:
    """
    What a sweep changes from another's runs (a factor sweep from the thesis settings of the on-policy sweep).

    Each run is compared with the base run of its env and seed and of its algorithm, else of the algorithm it
    subclasses (Double DQN with DQN). A hyperparameter one of them leaves out is its algorithm's default, a policy
    option its policy's default (:func:`policy_defaults`: DBRM's is 64-64 tanh); another key of a dict, or a policy
    option the base's policy does not have (DQN's has no ``dueling``), has no before value.

    :param base: the sweep compared with
    :param variant: the sweep that changes something
    :return: per algorithm of ``variant``, per setting that differs, its distinct ``(before, after)`` values as text
    """
    changes: dict[str, dict[str, list[tuple[str | None, str]]]] = {}
    for run in variant.runs:
        candidates = [other for other in base.runs if (other.env_id, other.seed) == (run.env_id, run.seed)]
        same = [other for other in candidates if other.algo == run.algo]
        parents = [other for other in candidates if issubclass(ALGORITHMS[run.algo], ALGORITHMS[other.algo])]
        if not same + parents:
            continue
        reference = (same + parents)[0]
        before, after = _settings(reference), _settings(run)
        for key in dict.fromkeys([*after, *before]):
            values = []
            for settings, owner in ((before, reference), (after, run)):
                if key in settings:
                    values.append(settings[key])
                elif "." not in key and key in inspect.signature(ALGORITHMS[owner.algo]).parameters:
                    values.append(hyperparameter(owner, key))
                elif key.startswith("policy_kwargs."):  # the policy's own default, if it has the option
                    values.append(policy_defaults(owner.algo, owner.env_id).get(key.split(".", 1)[1]))
                else:
                    values.append(None)
            old, new = (_setting_text(value) for value in values)
            if old != new and new is not None:
                pairs = changes.setdefault(run.algo, {}).setdefault(key, [])
                if (old, new) not in pairs:
                    pairs.append((old, new))
        changes.setdefault(run.algo, {})
    return changes


def _choices(values: Iterable[Any]) -> str:
    """The distinct values, in order, as text: ``100`` or ``3 or 100``."""
    return " or ".join(dict.fromkeys(str(value) for value in values))


def settings_text(specs: Iterable[SweepSpec]) -> str:
    """
    The report's sentences on how runs were evaluated and their losses averaged, from the specs that ran.

    :param specs: the sweeps reported
    :return: the sentences (empty without runs)
    """
    runs = [run for spec in specs for run in spec.runs]
    if not runs:
        return ""
    windows = _choices(f"1/{run.n_evals - 1}" if run.n_evals > 2 else "all" for run in runs)
    caps = _choices(
        "uncapped" if run.eval_max_episode_steps is None else f"capped at {steps_text(run.eval_max_episode_steps)} steps"
        for run in runs
    )
    return (
        "losses are the means of the logged `train/loss` and `train/bellman_residual` between consecutive evaluations\n"
        f"(a window of {windows} of the run, where the thesis smoothed over 6 250 updates). Evaluation: "
        f"{_choices(run.eval_episodes for run in runs)} episodes\nat ε = {_choices(f'{run.eval_epsilon:g}' for run in runs)}, "
        f"undiscounted, {caps}, {_choices(run.n_evals for run in runs)} times per run (see the specs)."
    )


def _measure_bias(task: tuple[str, str, str, float, int, int]) -> dict[str, float]:
    """
    The bias term and ε_dtmn of one saved model (``(model path, algo, env, noise level, seed, states)``), in a worker.
    """
    from sb3_dbrm.reports.double_sampling import measure_bias

    path, algo, env, noise_level, seed, n_states = task
    th.set_num_threads(1)
    model = ALGORITHMS[algo].load(path, device="cpu")
    return measure_bias(model, env, noise_level, seed=seed, n_states=n_states)


def _seconds(folder: Path) -> float:
    """The wall-clock seconds a finished run or dataset recorded (its share of its fleet's)."""
    return float(read_json(folder / DONE_FILE).get("seconds", 0.0))


class Reproduction:
    """
    Runs the experiments of one profile into one folder and builds the report.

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
        (:func:`~sb3_dbrm.experiments.sweep.run_sweeps`), writing the record as each task ends and once more at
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

    def _train(self, names: list[str], specs: list[SweepSpec], advance: bool = True):  # -> list[sweep.SweepReport]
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

    def incomplete(self, experiment: str):  # -> reports.sections.Section | None
        """
        The section of an experiment whose runs are not all done (running its sweeps first), or ``None``.

        :param experiment: one of :data:`EXPERIMENTS`
        :return: a section saying "N of M runs done", or ``None`` when every run of its sweeps that it reads is done
            (:data:`SECTION_RUNS`: the drift analysis reads only the DBRM runs of its env)
        """
        from sb3_dbrm.reports.sections import TITLES, incomplete_section

        names = experiment_sweeps(experiment)
        for name in names:
            self.sweep(name)
        reads = SECTION_RUNS.get(experiment, lambda run: True)
        counts = {}
        for name in names:
            runs = [run.run_id for run in self.specs[name].runs if reads(run)]
            counts[name] = (len(self.finished[name].intersection(runs)), len(runs))
        n_done, n_runs = (sum(count[i] for count in counts.values()) for i in (0, 1))
        if n_done == n_runs:
            return None
        detail = ", ".join(f"`{self.specs[name].name}` {done} of {total}" for name, (done, total) in counts.items())
        detail = f"Runs done per sweep: {detail}."
        if experiment in SECTION_RUNS:
            detail += " (of the runs it reads)"
        if experiment == "pnorm":  # what the runs will cover, said before they are done
            from sb3_dbrm.reports.thesis import pnorm_scope

            pnorm_runs = self.specs["pnorm"].runs
            top = max(run.extra.get("p", 2.0) for run in pnorm_runs)
            n_long = sum(run.extra.get("p", 2.0) == top for run in pnorm_runs)
            detail += "\n\n" + pnorm_scope(max(run.n_timesteps for run in pnorm_runs), len(pnorm_runs), n_long)
        return incomplete_section(TITLES[experiment], n_done, n_runs, detail)

    def model_path(self, experiment: str, run_id: str) -> Path:
        """The saved final model of a run."""
        return self.root / profile_spec(experiment, self.profile).name / run_id / "model.zip"

    def section(self, experiment: str):  # -> reports.sections.Section
        from sb3_dbrm.reports import thesis
        from sb3_dbrm.reports.chain import chain_figure, chain_tables_markdown, chain_verdict, run_chain
        from sb3_dbrm.reports.sections import TITLES, Section, incomplete_section

        incomplete = self.incomplete(experiment)
        if incomplete is not None:
            return incomplete
        if experiment == "onpolicy":
            return thesis.onpolicy_section(self.sweep("onpolicy"), self.out)
        if experiment == "noise":
            return self.noise()
        if experiment == "offline":
            frame = self.sweep("offline")
            dataset = self.specs["offline"].runs[0].dataset
            collector = ALGORITHMS[dataset.algo].__name__ if dataset is not None else "DQN"
            return thesis.offline_section(frame, self.sweep("onpolicy"), self.out, collector)
        if experiment == "pnorm":
            return thesis.pnorm_section(self.sweep("pnorm"), self.out)
        if experiment == "drift":
            drift = self.drift()
            if drift is None:
                detail = "The drift analysis needs the DBRM models, gone with their run folders: run without --report-only."
                return incomplete_section(TITLES["drift"], 0, 1, detail, unit="drift analyses")
            return thesis.drift_section(drift, self.out, DRIFT_ENV)
        if experiment == "factors":
            from sb3_dbrm.reports.factors import factors_section

            onpolicy, *factors = (self.sweep(name) for name in NEEDS["factors"])
            gamma = hyperparameter(self.specs["factors"].runs[0], "gamma")
            base = self.specs["onpolicy"]
            changes = {self.specs[name].name: setting_changes(base, self.specs[name]) for name in NEEDS["factors"][1:]}
            return factors_section(onpolicy, factors, self.out, gamma, changes)
        assert experiment == "chain"
        start = time.perf_counter()
        result = run_chain(self.chain_updates, self.chain_lr)
        chain_figure(result, self.out / "fig4_4_chain.png")
        text = f"Non-exploratory (R-only) data; {result.describe()}.\n\n" + chain_tables_markdown(result)
        section = Section(TITLES["chain"], "fig4_4_chain.png", text, [chain_verdict(result)])
        self.seconds["chain"] = time.perf_counter() - start
        self.descriptions["chain"] = result.describe()
        return section

    def noise(self):  # -> reports.sections.Section
        """Thesis Fig. 4.2 (MountainCar, DSBRM as a third arm), then DSBRM beside DQN and DBRM on every env swept."""
        from sb3_dbrm.reports import thesis
        from sb3_dbrm.reports.double_sampling import double_sampling_claims, double_sampling_markdown
        from sb3_dbrm.reports.sections import TITLES, incomplete_section

        mountaincar, others = (self.sweep(name) for name in NEEDS["noise"])
        frame = pd.concat([mountaincar, others], ignore_index=True)
        bias = self.bias_terms(frame)
        if bias is None:
            keys = set(frame[KEY].itertuples(index=False, name=None))
            detail = "Runs whose bias term is not in bias_terms.csv need their models: run without --report-only."
            n_known = len(self.record.bias_of(keys))
            return incomplete_section(TITLES["noise"], n_known, len(keys), detail, unit="bias terms")
        section = thesis.noise_section(mountaincar, self.out)
        section.markdown += double_sampling_markdown(frame, bias, self.out)
        section.claims += double_sampling_claims(frame, thesis.BREAKDOWN)
        return section

    def bias_terms(self, frame: pd.DataFrame) -> pd.DataFrame | None:
        """
        The bias term and ε_dtmn of every run's final model on its env, the recorded ones read from the record.

        :param frame: the runs' rows
        :return: ``sweep``, ``run_id``, ``bias_term``, ``epsilon_dtmn`` per run; ``None`` if some are not recorded
            and their models are gone with this reproduction not training
        """
        from sb3_dbrm.determinism import check

        start = time.perf_counter()
        runs = frame.drop_duplicates(KEY)
        recorded = self.record.bias_of(set(zip(runs["sweep"], runs["run_id"], strict=True)))
        known = set(zip(recorded["sweep"], recorded["run_id"], strict=True))
        todo = runs[[key not in known for key in zip(runs["sweep"], runs["run_id"], strict=True)]]
        names = {self.specs[name].name: name for name in self.specs}
        for sweep, group in todo.groupby("sweep"):
            if not self.with_models(names[sweep], set(group["run_id"])):
                return None
        n_states = PROFILE_BIAS_STATES.get(self.profile, BIAS_STATES)
        tasks = [
            (str(self.root / r.sweep / r.run_id / "model.zip"), r.algo, r.env, float(r.noise_level), int(r.seed), n_states)
            for r in todo.itertuples()
        ]
        keys = list(zip(todo["sweep"], todo["run_id"], strict=True))
        rows: list[dict[str, Any]] = []
        workers = max(1, min(self.workers, len(tasks), os.cpu_count() or 1))
        with process_pool(workers) if tasks else nullcontext() as pool:
            measured = pool.map(_measure_bias, tasks) if pool is not None else []
            for (sweep, run_id), bias in zip(keys, measured, strict=True):
                rows.append({"sweep": sweep, "run_id": run_id, **bias})
                if len(rows) % BIAS_SAVE_EVERY == 0:  # what is measured outlasts this invocation
                    self.bias = pd.concat([recorded, pd.DataFrame(rows)], ignore_index=True)
                    self.write_record()
        self.seconds["bias"] = time.perf_counter() - start
        clones = inspect.signature(check).parameters["n_repeats"].default  # measure_bias keeps check's default
        self.descriptions["bias"] = (
            f"bias term of {len(runs)} final models ({len(recorded)} from bias_terms.csv),"
            f" {n_states} states x {clones} clones each"
        )
        measured = pd.DataFrame(rows, columns=[*KEY, "bias_term", "epsilon_dtmn"])
        self.bias = pd.concat([frame for frame in (recorded, measured) if not frame.empty], ignore_index=True)
        return self.bias

    def drift(self) -> pd.DataFrame | None:
        """Residuals (a)-(d) for each seed's trained on-policy and off-policy DBRM agents on :data:`DRIFT_ENV`."""
        from sb3_dbrm import DBRM
        from sb3_dbrm.reports.drift import residual_drift

        start = time.perf_counter()
        online, offline = (self.sweep(name) for name in NEEDS["drift"])
        runs = {}
        for name, frame in (("onpolicy", online), ("offline", offline)):
            rows = frame[(frame["env"] == DRIFT_ENV) & (frame["algo"] == "dbrm")].drop_duplicates("run_id")
            runs[name] = dict(zip(rows["seed"], rows["run_id"], strict=True))
        if self.record.drift is not None:
            self.drift_frame = self.record.drift
            self.descriptions["drift"] = f"{DRIFT_ENV}, from drift.csv"
            return self.drift_frame
        for name in runs:
            if not self.with_models(name, set(runs[name].values())):
                return None
        frames = []
        for seed in sorted(set(runs["onpolicy"]) & set(runs["offline"])):
            q_on = DBRM.load(self.model_path("onpolicy", runs["onpolicy"][seed]), device="cpu")
            q_off = DBRM.load(self.model_path("offline", runs["offline"][seed]), device="cpu")
            drift = residual_drift(q_on, q_off, DRIFT_ENV, DRIFT_RESTARTS, DRIFT_HORIZON, seed=1000 * seed)
            frames.append(drift.assign(seed=seed))
        self.seconds["drift"] = time.perf_counter() - start
        self.descriptions["drift"] = (
            f"{DRIFT_ENV}, {len(frames)} seeds x {DRIFT_RESTARTS} restarts, trajectories cut at {DRIFT_HORIZON} steps"
        )
        self.drift_frame = pd.concat(frames, ignore_index=True)
        return self.drift_frame


def reproduce(
    experiments: list[str],
    profile: str,
    out: str | os.PathLike,
    workers: int,
    executor: str = "process",
    address: str | None = None,
    engine: str = DEFAULT_ENGINE,
    train: bool = True,
    progress: bool = True,
    envs: Collection[str] | None = None,
) -> list:
    """
    Run the experiments and write ``REPORT.md``, the figures and ``results.csv`` (every evaluation) to ``out``.

    An experiment whose runs are not all done (``train=False``, or runs another runner holds) gets a section that
    says how many are ("N of M runs done") instead of its figure, tables and verdicts.

    :param experiments: names from :data:`EXPERIMENTS`
    :param profile: ``quick``, ``thesis`` or ``smoke``
    :param out: the output folder
    :param workers: parallel runs
    :param executor: ``process`` or ``ray``
    :param address: Ray cluster address
    :param engine: ``fleet`` or ``sb3`` (see :func:`~sb3_dbrm.experiments.sweep.run_sweep`)
    :param train: run what is unfinished first; ``False`` reports on the runs finished so far, training nothing
    :param progress: show a progress bar per experiment (runs done of its runs), the running sweep's, and a line
        per finished task, on stderr (a terminal redraws them; other output gets the lines, then the bars once)
    :param envs: train only the runs of these environments (``None``: all): a sitting too short for a section can
        finish it env by env; the report covers every run finished, a section with runs left saying how many
    :return: the sections (:class:`~sb3_dbrm.reports.sections.Section`), in order, with their claims' verdicts
    """
    from sb3_dbrm.reports.thesis import write_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    job = Reproduction(out, profile, workers, executor, address, engine, train, envs)
    console = Console(stderr=True, quiet=not progress, soft_wrap=True)
    columns = (TextColumn("{task.description:<8}"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"))
    with Progress(*columns, TimeElapsedColumn(), console=console, disable=not progress) as job.display:
        if train:
            job.add_bars(experiments)
            # every sweep's unfinished runs together: one sweep's tasks fill the workers another's leave idle
            job.train_sweeps(name for experiment in experiments for name in experiment_sweeps(experiment))
        sections = [job.section(experiment) for experiment in experiments]
    job.display = None
    total = time.perf_counter() - start
    job.write_record()
    flags = f" --workers {workers} --engine {engine}" + ("" if train else " --report-only")
    flags += "".join(f" --env {env_id}" for env_id in envs or ())
    others = [experiment for experiment in EXPERIMENTS if experiment not in experiments]
    lines = [
        f"# Reproduction of the thesis's experiments: profile `{profile}`",
        "",
        f"Made by `python -m sb3_dbrm reproduce {' '.join(experiments)} --profile {profile} --out {out}{flags}`"
        f" in {total / 60:.1f} minutes ({os.cpu_count()} CPUs)."
        + (f" Not in this report: {', '.join(others)}." if others else ""),
        f"Every figure shows the mean over seeds with its {CONFIDENCE:.0%} bootstrap CI ({steps_text(N_RESAMPLES)} resamples,"
        " scipy.stats.bootstrap)" + (";" if job.specs else "."),
        *settings_text(job.specs.values()).splitlines(),
        "",
        "Minutes: this invocation's wall clock (training: until the sweep's last task ended, the sweeps training",
        "together on one pool of workers), and the sum over the experiment's runs and datasets of each one's",
        "own wall clock when it ran (a fleet's members: each its share of the fleet's, a resumed fleet's earlier",
        "attempts included up to the checkpoint it resumed from; runs finished by an earlier invocation are reused,",
        "not redone, from their folders or from `results.csv` and `runs.csv`).",
        "",
        "| experiment | what ran | minutes, this invocation | minutes, sum over runs |",
        "|---|---|---:|---:|",
    ]
    lines += [
        f"| {name} | {job.descriptions.get(name, '')} | {job.seconds.get(name, 0.0) / 60:.1f} | {job.run_minutes(name)} |"
        for name in job.seconds
    ]
    if job.mismatches:
        lines += [
            "",
            "**Runs trained again for their models that did not give their recorded evaluations** (reported with"
            " their new ones): " + ", ".join(f"`{sweep}/{run_id}`" for sweep, run_id in job.mismatches) + ".",
        ]
    lines.append("")
    write_report(sections, out / "REPORT.md", "\n".join(lines))
    return sections


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm reproduce", description=__doc__)
    parser.add_argument("experiments", nargs="*", default="all", choices=[*EXPERIMENTS, "all"], metavar="EXPERIMENT")
    parser.add_argument("--profile", choices=list(PROFILES), default="quick")
    parser.add_argument("--out", type=output_folder, default=None, help="output folder (default: results/PROFILE)")
    parser.add_argument("--workers", type=int_at_least(1), default=os.cpu_count() or 1)
    parser.add_argument("--executor", choices=EXECUTORS, default="process")
    parser.add_argument("--address", default=None, help="Ray cluster address (auto or HOST:PORT)")
    parser.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE, help=f"fleet or sb3 (default: {DEFAULT_ENGINE})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars nor per-run lines")
    parser.add_argument(
        "--env",
        action="append",
        default=None,
        metavar="ENV_ID",
        help="train only the runs of this environment (repeat for several); the report covers every run finished",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: write the report from the runs finished so far (a section whose runs are not all done"
        " says N of M runs done)",
    )
    args = parser.parse_args(argv)
    if args.address is not None and args.executor != "ray":
        parser.error("--address is for --executor ray")
    if args.env is not None and args.report_only:
        parser.error("--env picks the runs to train, and --report-only trains nothing: give one of them")
    if args.out is None:
        try:
            args.out = output_folder(f"results/{args.profile}")
        except argparse.ArgumentTypeError as error:
            parser.error(f"argument --out: {error}")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            parser.error("--executor ray needs Ray: pip install 'sb3-dbrm[ray]'")
    experiments = list(EXPERIMENTS) if "all" in args.experiments else list(dict.fromkeys(args.experiments))
    try:
        for experiment in experiments:  # every spec is checked before anything runs
            for name in experiment_sweeps(experiment):
                profile_spec(name, args.profile)
        envs = None if args.env is None else list(dict.fromkeys(args.env))
        if envs is not None:
            known = experiment_envs(experiments, args.profile)
            unknown = [env_id for env_id in envs if env_id not in known]
            if unknown:
                parser.error(
                    f"argument --env: {', '.join(unknown)} is not an environment of {' '.join(experiments)}"
                    f" (choose from {', '.join(known) or 'none: these experiments have no runs'})"
                )
        plans = plan(experiments, args.profile, args.out, args.workers, args.engine, envs=envs)
        speed = None
        if not args.report_only and sum(p.seconds for p in plans) > SPEED_CHECK_ABOVE:
            speed = measure_speed(FLEET_OFFLINE_RATE[SPEED_MEMBERS], online_reference=FLEET_ONLINE_RATE[SPEED_MEMBERS])
            factors = (speed.factor, speed.online_factor)
            plans = plan(experiments, args.profile, args.out, args.workers, args.engine, *factors, envs=envs)
        print(plan_text(plans, experiments, args.workers, args.engine, speed))
        if envs is not None:
            print(f"--env: only the runs of {', '.join(envs)} are planned and trained; the report covers every run done")
        if args.report_only:
            print("--report-only: nothing is trained; the report covers the runs done")
        sys.stdout.flush()
        sections = reproduce(
            experiments,
            args.profile,
            args.out,
            args.workers,
            args.executor,
            args.address,
            args.engine,
            train=not args.report_only,
            progress=not args.no_progress,
            envs=envs,
        )
    except (SpecError, TableError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for section in sections:
        if section.progress is not None:
            print(f"{section.progress:>15}: {section.title} (no verdicts yet)")
        for claim in section.verdicts:
            print(f"{claim.verdict:>15}: {claim.claim} ({claim.label}; {claim.evidence})")
    return 0
