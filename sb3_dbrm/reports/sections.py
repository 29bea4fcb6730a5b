"""
What the report's sections share: the :class:`Section` itself, a run's final evaluation, and the
diagnostics table of the final models (the on-policy section and the factor study both show it).
"""

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import Verdict
from sb3_dbrm.reports.stats import mean_ci

DIAGNOSTICS = pd.Index(["terminations", "q0", "mc0", "action_gap"])  # NaN where a frame lacks them


@dataclass
class Section:
    """
    One experiment's part of the report: its figure, its Markdown, its claims.

    :param title: the section's heading
    :param figure: the figure's file name, next to ``REPORT.md``
    :param markdown: the section's text and tables
    :param claims: the verdicts of its claims
    """

    title: str
    figure: str | None = None
    markdown: str = ""
    claims: list[Verdict] = field(default_factory=list)


def final_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """The last evaluation of each run (one row per run)."""
    last = frame.groupby("run_id")["timestep"].transform("max")
    return frame[frame["timestep"] == last]


def diagnostics_table(frame: pd.DataFrame, by: tuple[str, ...] = ("env", "variant")) -> str:
    """
    Markdown: per group, the final MC return [95% CI], terminated training episodes, q0, mc0 and action gap.

    :param frame: tidy results with the diagnostics columns (``terminations``, ``q0``, ``mc0``, ``action_gap``)
    :param by: the grouping columns
    :return: the table
    """
    last = frame.groupby("run_id")["timestep"].transform("max")
    rows = frame[frame["timestep"] == last].reindex(columns=[*frame.columns, *DIAGNOSTICS.difference(frame.columns)])
    lines = [
        "| "
        + " | ".join(by)
        + " | seeds | final MC return | terminated training episodes (per seed) | q0 | mc0 | action gap |",
        "|" + "---|" * len(by) + "---:|---|---|---:|---:|---:|",
    ]
    for key, group in rows.sort_values("seed").groupby(list(by), sort=True):
        keys = key if isinstance(key, tuple) else (key,)
        per_seed = ", ".join("n/a" if np.isnan(value) else f"{value:.0f}" for value in group["terminations"])
        cells = [f"{group[column].mean():.3g}" for column in ("q0", "mc0", "action_gap")]
        lines.append(
            "| "
            + " | ".join(map(str, keys))
            + f" | {len(group)} | {mean_ci(group['mc_return'])} | {per_seed} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"
