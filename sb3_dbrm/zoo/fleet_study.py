"""
A study of ``train -optimize --engine fleet``: rl-zoo3's optimize loop, each trial one fleet (:mod:`.fleet_trials`).

The loop keeps rl-zoo3's semantics (``--n-trials`` per worker, ``--max-total-trials`` for the whole study, its
samplers and pruners, ``--storage`` and ``--study-name`` shared by workers, ``--n-jobs``); what makes the trials of
a study comparable (the algorithm, env, steps, seeds per trial, evaluations) is stored in the study's user
attributes by its first worker, and a worker whose flags differ is refused. Before the trials, the budget is
printed (trials × seeds × steps, and the time expected at a rate measured here); after them, the study's report
(:mod:`.study_report`).
"""

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
import torch as th
from optuna.study import MaxTrialsCallback
from optuna.trial import TrialState

from sb3_dbrm.experiments.speed import cpu_model
from sb3_dbrm.zoo.fleet_trials import (
    FLEET_SAMPLERS,
    HELD_OUT_SEEDS,
    TRIAL_SEED_START,
    episode_cap,
    measure_rates,
    run_trial,
)
from sb3_dbrm.zoo.samplers import costliest_sample
from sb3_dbrm.zoo.validation import ZooConfigError

# Study attributes that must agree between the workers of one study, and the flag each comes from
COMPARABLE = {
    "engine": "--engine",
    "algo": "--algo",
    "env": "--env",
    "n_timesteps": "-n/--n-timesteps",
    "seeds_per_trial": "--seeds-per-trial",
    "n_evaluations": "--n-evaluations",
    "eval_episodes": "--eval-episodes",
    "noise_level": "--env-kwargs noise_level",
}
# Trial states that count towards --max-total-trials, as rl-zoo3 counts them
COUNTED_STATES = (TrialState.COMPLETE, TrialState.RUNNING, TrialState.PRUNED)


def _jsonable(value: Any) -> Any:
    """A value as a study's user attribute takes it (JSON): itself, or its text (a class given by -params, ...)."""
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return str(value)
    return value


def _thousands(value: float) -> str:
    return f"{value:,.0f}".replace(",", " ")


@dataclass
class FleetStudy:
    """
    One worker's part of a fleet study.

    :param algo: the fleet's algorithm (``--algo``)
    :param env_id: the env id
    :param hyperparams: the entry as the fleet's keyword arguments (each trial's sample goes over them)
    :param entry: the entry as written (the YAML's values, ``-params`` merged), for the export
    :param n_timesteps: steps of each member of a trial
    :param seeds_per_trial: members of each trial's fleet
    :param n_evaluations: evaluations reported to the pruner, the last at the end
    :param eval_episodes: episodes per evaluation and member
    :param sampler: Optuna's sampler
    :param pruner: Optuna's pruner
    :param storage: ``--storage`` (an RDB URL, a ``.log`` journal file, or ``None`` for memory)
    :param study_name: ``--study-name``
    :param n_trials: ``--n-trials``: this worker's trials
    :param max_total_trials: ``--max-total-trials``: the study's, over all workers (``None``: not set)
    :param n_jobs: ``--n-jobs``: trials at once in this process
    :param command: the command line, recorded with a new study
    :param report_folder: where the report goes
    :param noise_level: every member's action noise
    :param device: the fleet's device
    :param optimization_log_path: ``--optimization-log-path``: each member's evaluations, or ``None``
    :param plots: make the report's plots (``--no-optim-plots``: not)
    :param verbose: 1 for a line per evaluation at verbose 2, as rl-zoo3's trial verbosity
    """

    algo: str
    env_id: str
    hyperparams: dict[str, Any]
    entry: dict[str, Any]
    n_timesteps: int
    seeds_per_trial: int
    n_evaluations: int
    eval_episodes: int
    sampler: optuna.samplers.BaseSampler
    pruner: optuna.pruners.BasePruner
    storage: str | None
    study_name: str | None
    n_trials: int
    max_total_trials: int | None
    n_jobs: int
    command: str
    report_folder: Path
    noise_level: float = 0.0
    device: th.device | str = "auto"
    optimization_log_path: str | None = None
    plots: bool = True
    verbose: int = 1

    def settings(self) -> dict[str, Any]:
        """What the study's trials share (:data:`COMPARABLE`), and how they were made."""
        return {
            "engine": "fleet",
            "algo": self.algo,
            "env": self.env_id,
            "n_timesteps": self.n_timesteps,
            "seeds_per_trial": self.seeds_per_trial,
            "n_evaluations": self.n_evaluations,
            "eval_episodes": self.eval_episodes,
            "noise_level": self.noise_level,
            "trial_seed_start": TRIAL_SEED_START,
            "held_out_seeds": [HELD_OUT_SEEDS[0], HELD_OUT_SEEDS[-1]],
            "command": self.command,
            "storage": self.storage or "(in memory)",
            "entry": {key: _jsonable(value) for key, value in self.entry.items()},
            "cpu": cpu_model(),
        }

    def open(self) -> optuna.Study:
        """Create the study, or join it: refused when its trials were made with other settings."""
        storage: Any = self.storage
        if storage is not None and storage.endswith(".log"):  # a journal file, as rl-zoo3 takes it
            Path(storage).parent.mkdir(parents=True, exist_ok=True)
            storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))  # type: ignore[attr-defined]
        study = optuna.create_study(
            sampler=self.sampler,
            pruner=self.pruner,
            storage=storage,
            study_name=self.study_name,
            load_if_exists=True,
            direction="maximize",
        )
        attrs = study.user_attrs
        settings = self.settings()
        if "engine" not in attrs:
            if study.trials:
                raise ZooConfigError(
                    f"--study-name {study.study_name}: the study holds {len(study.trials)} trials made without --engine "
                    "fleet (rl-zoo3's own); give the fleet study a name of its own"
                )
            for key, value in settings.items():
                study.set_user_attr(key, value)
            return study
        for key, flag in COMPARABLE.items():
            if attrs.get(key) != settings[key]:
                raise ZooConfigError(
                    f"{flag} {settings[key]} differs from the study's {attrs.get(key)} (study {study.study_name}): the "
                    "trials of one study must be comparable; use its settings or another --study-name"
                )
        return study

    def objective(self, trial: optuna.Trial) -> float:
        """One trial: the entry with the trial's sample over it, as one fleet (:func:`~.fleet_trials.run_trial`)."""
        sampled = FLEET_SAMPLERS[self.algo](trial, 0, 1, {})
        return run_trial(
            trial,
            self.algo,
            self.env_id,
            {**self.hyperparams, **sampled},
            self.n_timesteps,
            self.n_evaluations,
            self.eval_episodes,
            self.seeds_per_trial,
            noise_level=self.noise_level,
            device=self.device,
            log_folder=self.optimization_log_path,
            verbose=1 if self.verbose >= 2 else 0,
        )

    def trials_to_run(self, study: optuna.Study) -> tuple[int, str]:
        """How many trials this worker's budget counts, and where the number comes from."""
        if self.max_total_trials is None:
            return self.n_trials, "--n-trials, this worker"
        counted = len(study.get_trials(deepcopy=False, states=COUNTED_STATES))
        left = max(self.max_total_trials - counted, 0)
        return left, f"left of --max-total-trials {self.max_total_trials}, shared by the study's workers"

    def budget(self, study: optuna.Study) -> str:
        """
        The budget: trials × seeds × steps, and the time expected at the rates of a fleet measured now, at the entry's
        settings and at the search space's costliest corner (:func:`~sb3_dbrm.zoo.samplers.costliest_sample`).
        """
        trials, source = self.trials_to_run(study)
        k, steps = self.seeds_per_trial, self.n_timesteps
        evaluations = self.n_evaluations + 1
        measure = (self.algo, self.env_id)
        rate, eval_step = measure_rates(*measure, self.hyperparams, k, self.eval_episodes, self.noise_level, self.device)
        corner = {**self.hyperparams, **costliest_sample()}
        slow_rate, slow_eval_step = measure_rates(
            *measure, corner, k, self.eval_episodes, self.noise_level, self.device, steps=50
        )
        cap = episode_cap(self.env_id)
        agent_steps = trials * k * steps
        widest = corner["policy_kwargs"]["net_arch"]
        return "\n".join(
            [
                f"Budget: {trials} trials ({source}) × {k} seeds × {_thousands(steps)} steps = "
                f"{_thousands(agent_steps)} agent-steps; per trial {evaluations} evaluations of {k} × "
                f"{self.eval_episodes} episodes",
                f"Measured on {cpu_model()} ({th.get_num_threads()} torch thread(s)), a fleet of {k} learning: "
                f"{_thousands(rate)} agent-steps/s at the entry's settings, {_thousands(slow_rate)} at the search space's "
                f"costliest ({widest} tanh, batch {corner['batch_size']}, an update every step); an evaluation of its "
                f"{k * self.eval_episodes} episodes steps in {eval_step * 1e3:.2f} ms ({slow_eval_step * 1e3:.2f} ms)",
                f"Expected: {agent_steps / rate / 60:.1f} min of training if every trial learns at the entry's rate, "
                f"{agent_steps / slow_rate / 60:.1f} min at the costliest's; evaluation up to "
                f"{trials * evaluations * cap * max(eval_step, slow_eval_step) / 60:.1f} min (every episode at its "
                f"{cap}-step cap); pruned trials stop early",
            ]
        )

    def run(self) -> Path | None:
        """
        Run this worker's trials, print the best, write the report.

        :return: the report's folder (``None`` when the study has no trial)
        """
        from sb3_dbrm.zoo.study_report import write_report

        study = self.open()
        print(f"Sampler: {type(self.sampler).__name__} - Pruner: {type(self.pruner).__name__} - engine: fleet")
        budget = self.budget(study)
        print(budget)
        if "budget" not in study.user_attrs:
            study.set_user_attr("budget", budget)
        start = time.perf_counter()
        try:
            if self.max_total_trials is not None:
                if len(study.get_trials(deepcopy=False, states=COUNTED_STATES)) < self.max_total_trials:
                    callback = MaxTrialsCallback(self.max_total_trials, states=COUNTED_STATES)
                    study.optimize(self.objective, n_jobs=self.n_jobs, callbacks=[callback], gc_after_trial=True)
            else:
                study.optimize(self.objective, n_jobs=self.n_jobs, n_trials=self.n_trials, gc_after_trial=True)
        except KeyboardInterrupt:
            pass
        seconds = time.perf_counter() - start
        print(f"Number of finished trials: {len(study.trials)}; this worker's wall time {seconds / 60:.1f} min")
        complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
        if complete:
            best = study.best_trial
            print(f"Best trial: {best.number}, IQM of its {self.seeds_per_trial} seeds' final returns {best.value:.4g}")
            print(f"    returns: {best.user_attrs.get('returns')}")
            for key, value in best.params.items():
                print(f"    {key}: {value}")
        else:
            print("No complete trial (all pruned or failed)")
        if not study.trials:
            return None
        print(f"Writing report to {self.report_folder}")
        return write_report(study, self.report_folder, plots=self.plots)
