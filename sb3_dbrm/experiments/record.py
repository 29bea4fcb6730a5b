"""
The record of a reproduction: what its output folder keeps of the finished runs once their folders are gone.

``DIR/runs`` (checkpoints, models, buffers, TensorBoard logs) is large and stays out of version control. The small
tidy files beside ``REPORT.md`` are committed, and a later invocation, on a fresh clone, reads them back:

- ``results.csv``: every evaluation of every run. A run whose evaluations are all there (``n_evals`` rows of its
  sweep and run id) is finished: it is not trained again and its rows stand in for its folder.
- ``runs.csv``: each finished run's wall clock (its share of its fleet's), for the report's minutes.
- ``bias_terms.csv``: the bias term and ε_dtmn of each noise run's final model.
- ``drift.csv``: the residuals along the trajectories of the drift analysis.

Each file is read row by row against its columns (:mod:`sb3_dbrm.experiments.tables`): a row that does not parse,
or a file of another table, stops the reproduction (exit 2) naming the file and line; a last line cut short by a
killed write is dropped with a warning naming it.

A section that needs a recorded run's model (a measurement not recorded yet) trains that run again: training is
deterministic per seed on the CPU, so the run gives its recorded evaluations again, which is checked.
"""

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.experiments.configs import SweepSpec
from sb3_dbrm.experiments.results import write_csv
from sb3_dbrm.experiments.tables import BIAS_SCHEMA, DRIFT_SCHEMA, RESULTS_SCHEMA, RUNS_SCHEMA, read_table

RESULTS_FILE = "results.csv"
RUNS_FILE = "runs.csv"
BIAS_FILE = "bias_terms.csv"
DRIFT_FILE = "drift.csv"
KEY = ["sweep", "run_id"]


SCHEMAS = {RESULTS_FILE: RESULTS_SCHEMA, RUNS_FILE: RUNS_SCHEMA, BIAS_FILE: BIAS_SCHEMA, DRIFT_FILE: DRIFT_SCHEMA}


def _read(path: Path) -> pd.DataFrame:
    # checked row by row: a row that does not parse is an error naming the file and line, a torn last line dropped
    return read_table(path, SCHEMAS[path.name])


@dataclass
class Record:
    """
    The tidy files of a reproduction's output folder, as read.

    :param results: every evaluation recorded (``results.csv``), empty if none
    :param seconds: wall-clock seconds per ``(sweep, run_id)`` (``runs.csv``)
    :param bias: one row per run measured: ``sweep``, ``run_id``, ``bias_term``, ``epsilon_dtmn``
    :param drift: the drift analysis's residuals, ``None`` if not recorded
    """

    results: pd.DataFrame
    seconds: dict[tuple[str, str], float]
    bias: pd.DataFrame
    drift: pd.DataFrame | None

    @classmethod
    def read(cls, folder: str | os.PathLike) -> "Record":
        """
        Read the record of an output folder (what is missing is empty).

        :param folder: the reproduction's output folder
        :return: the record
        """
        folder = Path(folder)
        runs = _read(folder / RUNS_FILE)
        seconds = {(row.sweep, row.run_id): float(row.seconds) for row in runs.itertuples()} if len(runs) else {}
        drift = _read(folder / DRIFT_FILE)
        return cls(_read(folder / RESULTS_FILE), seconds, _read(folder / BIAS_FILE), drift if len(drift) else None)

    def finished(self, spec: SweepSpec) -> set[str]:
        """
        The run ids of a sweep whose evaluations are all recorded.

        :param spec: the sweep
        :return: those of its runs with ``n_evals`` rows in :attr:`results`, the last at its ``n_timesteps`` (a run
            of another profile, with the same id and another length, is not one of them)
        """
        if self.results.empty:
            return set()
        steps = self.results[self.results["sweep"] == spec.name].groupby("run_id")["timestep"].agg(["size", "max"])
        return {
            run.run_id
            for run in spec.runs
            if run.run_id in steps.index
            and steps.loc[run.run_id, "size"] == run.n_evals
            and steps.loc[run.run_id, "max"] == run.n_timesteps
        }

    def rows(self, sweep: str, run_ids: set[str]) -> pd.DataFrame:
        """
        The recorded evaluations of some runs of a sweep.

        :param sweep: the sweep's name
        :param run_ids: the runs
        :return: their rows of :attr:`results`
        """
        if self.results.empty or not run_ids:
            return pd.DataFrame()
        keep = (self.results["sweep"] == sweep) & self.results["run_id"].isin(run_ids)
        return self.results[keep].reset_index(drop=True)

    def bias_of(self, keys: set[tuple[str, str]]) -> pd.DataFrame:
        """
        The recorded bias terms of some runs.

        :param keys: ``(sweep, run_id)`` pairs
        :return: the rows of :attr:`bias` among them
        """
        if self.bias.empty:
            return pd.DataFrame(columns=[*KEY, "bias_term", "epsilon_dtmn"])
        return self.bias[[key in keys for key in zip(self.bias["sweep"], self.bias["run_id"], strict=True)]]


def same_evaluations(trained: pd.DataFrame, recorded: pd.DataFrame) -> bool:
    """
    Whether a run trained again gave its recorded evaluations (the returns to the CSV's precision).

    :param trained: its rows from its folder
    :param recorded: its rows from the record
    :return: ``True`` if the timesteps and MC returns agree
    """
    columns = ["timestep", "mc_return"]
    a, b = (frame.sort_values("timestep")[columns].to_numpy(dtype=float) for frame in (trained, recorded))
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-6, atol=1e-6))


def write_record(
    folder: str | os.PathLike,
    results: pd.DataFrame,
    seconds: dict[tuple[str, str], float],
    bias: pd.DataFrame | None,
    drift: pd.DataFrame | None,
) -> None:
    """
    Write the record of an output folder (each file atomically; a file with nothing to hold is not written).

    :param folder: the reproduction's output folder
    :param results: every evaluation of the runs reported
    :param seconds: wall-clock seconds per ``(sweep, run_id)``
    :param bias: the bias terms measured (``sweep``, ``run_id``, ``bias_term``, ``epsilon_dtmn``)
    :param drift: the drift analysis's residuals
    """
    folder = Path(folder)
    if not results.empty:  # in one order whatever the sweeps' order: a rewrite changes only the rows that changed
        if "terminations" in results:  # a count, empty for offline runs: written as 40, not 40.0, beside them
            results = results.assign(terminations=results["terminations"].astype("Int64"))
        write_csv(results.sort_values([*KEY, "timestep"], kind="stable"), folder / RESULTS_FILE)
    if seconds:
        runs = [{"sweep": sweep, "run_id": run_id, "seconds": round(value, 3)} for (sweep, run_id), value in seconds.items()]
        write_csv(pd.DataFrame(runs).sort_values(KEY), folder / RUNS_FILE)
    if bias is not None and not bias.empty:
        write_csv(bias.sort_values(KEY), folder / BIAS_FILE)
    if drift is not None and not drift.empty:
        write_csv(drift, folder / DRIFT_FILE)
