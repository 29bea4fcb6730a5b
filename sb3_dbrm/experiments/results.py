"""
Tidy results: one row per evaluation of a run, the table the reports read.

Columns: ``sweep, mode, run_id, algo, env, noise_level, seed``, the grid's extra keys (e.g. ``p``),
``timestep`` (environment steps online, gradient steps offline), ``mc_return, ci_low, ci_high``
(mean return over the evaluation's episodes and its 95% bootstrap CI), ``ep_length``, ``n_episodes``,
and ``loss, bellman_residual``: the means of ``train/loss`` and ``train/bellman_residual`` logged to
TensorBoard since the previous evaluation (empty at the first, before any training); ``terminations``
(online runs: training episodes ended by termination, not by the time limit, up to the evaluation); and,
in each run's last row only, diagnostics of the final model (:mod:`sb3_dbrm.common.diagnostics`):
``action_gap`` (mean over the replay buffer, online runs), ``q0`` and ``mc0`` (mean max_a Q(s0, a) and
discounted return of 10 ε = 0.02 episodes). TensorBoard logs are read with tbparse.

A run is identified by ``sweep`` and ``run_id`` together (``run_id`` is unique within a sweep only): group by
both (:data:`sb3_dbrm.reports.sections.RUN_KEY`) in a table that holds several sweeps.
"""

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_dbrm.common.evaluation import MonteCarloEvaluation
from sb3_dbrm.experiments.configs import RunConfig
from sb3_dbrm.experiments.storage import DONE_FILE, atomic_write_bytes
from sb3_dbrm.experiments.tables import RESULTS_SCHEMA, read_table

RESULTS_FILE = "results.csv"
TRAIN_SCALARS = {"loss": "train/loss", "bellman_residual": "train/bellman_residual"}
DIAGNOSTICS = ("action_gap", "q0", "mc0")
# every column a run's rows have besides the grid's extra keys (which must not take one of these names)
RESULT_COLUMNS = (*RESULTS_SCHEMA, "terminations", *DIAGNOSTICS)


def read_scalars(tb_dir: str | os.PathLike) -> pd.DataFrame:
    """
    The scalars of a run's TensorBoard logs.

    :param tb_dir: the folder holding the run's event files (in subfolders)
    :return: a frame with columns ``step``, ``tag``, ``value``
    """
    from tbparse import SummaryReader

    if not Path(tb_dir).exists():
        return pd.DataFrame({"step": [], "tag": [], "value": []})
    scalars = SummaryReader(os.fspath(tb_dir)).scalars
    return scalars if len(scalars) else pd.DataFrame({"step": [], "tag": [], "value": []})


def tidy_rows(
    run: RunConfig,
    evaluations: list[tuple[int, MonteCarloEvaluation]],
    tb_dir: str | os.PathLike | pd.DataFrame,
    terminations: list[int] | None = None,
    diagnostics: dict[str, float] | None = None,
) -> list[dict[str, Any]]:
    """
    One row per evaluation of a run, with the training statistics logged since the previous one.

    :param run: the run
    :param evaluations: ``(timestep, evaluation)`` pairs, as ``ThesisEvalCallback.evaluations``
    :param tb_dir: the run's TensorBoard folder, or its scalars already read (``step``, ``tag``, ``value``: a fleet
        keeps them in memory)
    :param terminations: the steps at which training episodes ended by termination (online runs), for the
        ``terminations`` column (their number up to each evaluation)
    :param diagnostics: values measured on the final model (``action_gap``, ``q0``, ``mc0``), put in the
        last row's columns of those names (NaN in the others)
    :return: the rows
    """
    scalars = tb_dir if isinstance(tb_dir, pd.DataFrame) else read_scalars(tb_dir)
    rows = []
    previous = -1
    for timestep, result in evaluations:
        window = scalars[(scalars["step"] > previous) & (scalars["step"] <= timestep)]
        row: dict[str, Any] = {
            "sweep": run.sweep,
            "mode": run.mode,
            "run_id": run.run_id,
            "algo": run.algo,
            "env": run.env_id,
            "noise_level": run.noise_level,
            "seed": run.seed,
            **run.extra,
            "timestep": timestep,
            "mc_return": result.mean,
            "ci_low": result.ci_low,
            "ci_high": result.ci_high,
            "ep_length": float(result.lengths.mean()),
            "n_episodes": len(result.returns),
        }
        for column, tag in TRAIN_SCALARS.items():
            values = window.loc[window["tag"] == tag, "value"]
            row[column] = float(values.mean()) if len(values) else np.nan
        row["terminations"] = np.nan if terminations is None else sum(step <= timestep for step in terminations)
        rows.append(row)
        previous = timestep
    for column in DIAGNOSTICS:
        for row in rows:
            row[column] = np.nan
        if rows and diagnostics and column in diagnostics:
            rows[-1][column] = diagnostics[column]
    return rows


def write_csv(rows: list[dict[str, Any]] | pd.DataFrame, path: str | os.PathLike) -> None:
    """
    Write a table as CSV, atomically.

    :param rows: the rows (or a frame)
    :param path: destination
    """
    frame = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(rows)
    text = io.StringIO()
    frame.to_csv(text, index=False)
    atomic_write_bytes(path, text.getvalue().encode())


def collect_results(sweep_folder: str | os.PathLike, run_ids: list[str] | None = None) -> pd.DataFrame:
    """
    The tidy results of the finished runs of a sweep, in one frame.

    :param sweep_folder: ``<root>/<sweep name>``
    :param run_ids: the runs to include (default: every finished run in the folder)
    :return: their rows (empty if none, or if the folder does not exist yet)
    """
    if not Path(sweep_folder).is_dir():
        return pd.DataFrame()
    folders = sorted(path for path in Path(sweep_folder).iterdir() if path.is_dir())
    if run_ids is not None:
        wanted = set(run_ids)
        folders = [folder for folder in folders if folder.name in wanted]
    frames = [
        read_table(folder / RESULTS_FILE, RESULTS_SCHEMA)
        for folder in folders
        if (folder / DONE_FILE).exists() and (folder / RESULTS_FILE).exists()
    ]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
