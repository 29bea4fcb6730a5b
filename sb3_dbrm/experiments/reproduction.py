"""
A reproduction's sections, one per experiment (:meth:`Reproduction.section`): from its sweeps' finished runs
(:class:`~sb3_dbrm.experiments.reproduction_runs.ReproductionRuns`) and the analyses beside them (the chain MDP,
the bias terms of the final models, the residuals' drift), or "N of M runs done" while runs are left.
"""

import inspect
import os
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import pandas as pd
import torch as th

from sb3_dbrm.experiments.pool import process_pool
from sb3_dbrm.experiments.profiles import (
    NEEDS,
    experiment_sweeps,
    hyperparameter,
    profile_residual_weight,
    profile_settings,
    profile_spec,
)
from sb3_dbrm.experiments.record import KEY
from sb3_dbrm.experiments.reproduction_runs import ReproductionRuns
from sb3_dbrm.experiments.settings import (
    BIAS_SAVE_EVERY,
    BIAS_STATES,
    DRIFT_ENV,
    DRIFT_HORIZON,
    DRIFT_RESTARTS,
    PROFILE_BIAS_STATES,
    SECTION_RUNS,
    setting_changes,
)
from sb3_dbrm.experiments.spec_checks import ALGORITHMS


def _measure_bias(task: tuple[str, str, str, float, int, int]) -> dict[str, float]:
    """
    The bias term and ε_dtmn of one saved model (``(model path, algo, env, noise level, seed, states)``), in a worker.
    """
    from sb3_dbrm.reports.double_sampling import measure_bias

    path, algo, env, noise_level, seed, n_states = task
    th.set_num_threads(1)
    model = ALGORITHMS[algo].load(path, device="cpu")
    return measure_bias(model, env, noise_level, seed=seed, n_states=n_states)


class Reproduction(ReproductionRuns):
    """
    Runs the experiments of one profile into one folder and builds the report: each experiment's section, on the
    runs of :class:`~sb3_dbrm.experiments.reproduction_runs.ReproductionRuns`, whose parameters it takes.
    """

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
        seeds = self.own_seeds(experiment)
        counts = {}
        for name in names:
            runs = [run.run_id for run in self.specs[name].runs if reads(run) and (name != "onpolicy" or run.seed in seeds)]
            counts[name] = (len(self.finished[name].intersection(runs)), len(runs))
        n_done, n_runs = (sum(count[i] for count in counts.values()) for i in (0, 1))
        if n_done == n_runs:
            return None
        detail = ", ".join(f"`{self.specs[name].name}` {done} of {total}" for name, (done, total) in counts.items())
        detail = f"Runs done per sweep: {detail}."
        if experiment in SECTION_RUNS:
            detail += " (of the runs it reads)"
        if experiment == "pnorm":  # what the runs will cover, said before they are done
            from sb3_dbrm.reports.pnorm import pnorm_scope

            pnorm_runs = self.specs["pnorm"].runs
            top = max(run.extra.get("p", 2.0) for run in pnorm_runs)
            n_long = sum(run.extra.get("p", 2.0) == top for run in pnorm_runs)
            detail += "\n\n" + pnorm_scope(max(run.n_timesteps for run in pnorm_runs), len(pnorm_runs), n_long)
        return incomplete_section(TITLES[experiment], n_done, n_runs, detail)

    def own_seeds(self, experiment: str) -> set[int]:
        """
        The seeds of an experiment's own sweeps: those of the on-policy runs that a section beside the on-policy
        experiment reads (the off-policy comparison, the residual drift, the factor study), so that it compares runs
        of the same seeds whatever the on-policy experiment's n (``docs/statistics.md``, the plan's runs).

        :param experiment: one of :data:`EXPERIMENTS`
        :return: the seeds (for the on-policy experiment, its own)
        """
        names = [name for name in experiment_sweeps(experiment) if name != "onpolicy"] or ["onpolicy"]
        return {run.seed for name in names for run in self._prepare(name).runs}

    def onpolicy_of(self, experiment: str) -> pd.DataFrame:
        """The on-policy sweep's results of the seeds of an experiment's own sweeps (:meth:`own_seeds`)."""
        frame = self.sweep("onpolicy")
        return frame[frame["seed"].isin(self.own_seeds(experiment))]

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
            return thesis.offline_section(frame, self.onpolicy_of("offline"), self.out, collector)
        if experiment == "pnorm":
            from sb3_dbrm.reports.pnorm import pnorm_section

            return pnorm_section(self.sweep("pnorm"), self.out)
        if experiment == "drift":
            drift = self.drift()
            if drift is None:
                detail = "The drift analysis needs the DBRM models, gone with their run folders: run without --report-only."
                return incomplete_section(TITLES["drift"], 0, 1, detail, unit="drift analyses")
            return thesis.drift_section(drift, self.out, DRIFT_ENV)
        if experiment == "factors":
            from sb3_dbrm.reports.factors import factors_section

            onpolicy, *factors = (self.onpolicy_of("factors"), *(self.sweep(name) for name in NEEDS["factors"][1:]))
            gamma = hyperparameter(self.specs["factors"].runs[0], "gamma")
            base = self.specs["onpolicy"]
            changes = {self.specs[name].name: setting_changes(base, self.specs[name]) for name in NEEDS["factors"][1:]}
            if profile_settings(self.profile) == "deepq":
                from sb3_dbrm.experiments.deepq_profile import BASE_LABEL, FACTOR_LABELS

                return factors_section(onpolicy, factors, self.out, gamma, changes, BASE_LABEL, FACTOR_LABELS)
            return factors_section(onpolicy, factors, self.out, gamma, changes)
        assert experiment == "chain"
        start = time.perf_counter()
        result = run_chain(self.chain_updates, self.chain_lr, residual_weight=profile_residual_weight(self.profile))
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
        online, offline = self.onpolicy_of("drift"), self.sweep("offline")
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
