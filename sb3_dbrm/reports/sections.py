"""
What the report's sections share: the :class:`Section` itself and its heading, the key of a run, its final
evaluation, the diagnostics table of the final models (the on-policy section and the factor study both show it),
the line below which an agent "fails" (the margins of the claims are :mod:`sb3_dbrm.reports.margins`'s) and the
section of an experiment whose runs are not all done.

A run is identified by its sweep and its ``run_id`` together (:data:`RUN_KEY`), the path of its folder under the
output root: the same ``run_id`` names runs of different sweeps (``dbrm_Acrobot-v1_noise0.0_seed0`` is a run of
``onpolicy``, of ``offline`` and of ``factors_timeouts``).
"""

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import Claim, Hypothesis, Verdict
from sb3_dbrm.reports.stats import iqm, mean_ci

# the columns that identify one run in the tidy results: its sweep's folder and its own folder in it
RUN_KEY = ("sweep", "run_id")
# each experiment's heading in REPORT.md, complete or not
TITLES = {
    "onpolicy": "On-policy (Fig. 4.1)",
    "noise": "Noise sweep (Fig. 4.2)",
    "offline": "Off-policy (Fig. 4.3)",
    "chain": "Chain MDP (Fig. 4.4)",
    "pnorm": "Higher norms (Fig. 4.5, B.1)",
    "drift": "Residual drift (Fig. B.2)",
    "factors": "Factor study: why DBRM fails on Acrobot and MountainCar",
}
DIAGNOSTICS = pd.Index(["terminations", "q0", "mc0", "action_gap"])  # NaN where a frame lacks them
# "Breaks down" / "fails" / "does not learn": a mean final return below 80% of the way from the best to the worst of
# the envs' nominal ranges (CartPole 0..500, Acrobot -500..0, MountainCar -200..0); set before docs/statistics.md
BREAKDOWN = {"CartPole-v1": 100.0, "Acrobot-v1": -400.0, "MountainCar-v0": -160.0}
# the Q-learning arm of the thesis's experiments, as the reports name it: SB3's DQN (the thesis's text), or Double DQN
# (Baselines deepq's, the deepq profile's)
Q_LEARNING_ARMS = {"dqn": "DQN", "double_dqn": "Double DQN"}


def q_learning_arm(*frames: pd.DataFrame) -> tuple[str, str]:
    """
    The Q-learning arm of some results: its ``algo`` and its name, the first of :data:`Q_LEARNING_ARMS` they hold.

    :param frames: tidy results
    :return: ``("dqn", "DQN")`` or ``("double_dqn", "Double DQN")`` (DQN when they hold neither)
    """
    present = {algo for frame in frames if "algo" in frame for algo in frame["algo"].unique()}
    algo = next((algo for algo in Q_LEARNING_ARMS if algo in present), "dqn")
    return algo, Q_LEARNING_ARMS[algo]


@dataclass
class Section:
    """
    One experiment's part of the report: its figure, its Markdown, its claims.

    :param title: the section's heading
    :param figure: the figure's file name, next to ``REPORT.md``
    :param markdown: the section's text and tables
    :param claims: its claims, to be decided with every other section's (:func:`sb3_dbrm.reports.claims.decide`), or
        decided already (a :class:`~sb3_dbrm.reports.claims.Verdict`, as the chain MDP's)
    :param progress: ``"N of M runs done"`` while the experiment's runs are not all finished, and the section then
        has no figure and no verdicts; ``None`` when complete
    :param verdicts: its claims' verdicts, once decided (:func:`sb3_dbrm.reports.thesis.write_report`)
    """

    title: str
    figure: str | None = None
    markdown: str = ""
    claims: list[Claim | Hypothesis | Verdict] = field(default_factory=list)
    progress: str | None = None
    verdicts: list[Verdict] = field(default_factory=list)


def key_text(value: object) -> str:
    """A grouping key as a table cell: a float as short as it reads (``p`` 2, not 2.0)."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def steps_text(value: int) -> str:
    """A count as the report writes it, thousands apart: ``1 875 000``."""
    return f"{value:,}".replace(",", " ")


def run_key(frame: pd.DataFrame) -> list[str]:
    """
    The columns of :data:`RUN_KEY` that ``frame`` has (a frame of one sweep may lack ``sweep``).

    :param frame: tidy results
    :return: the key's columns, in order
    """
    return [column for column in RUN_KEY if column in frame.columns]


def final_rows(frame: pd.DataFrame) -> pd.DataFrame:
    """
    The last evaluation of each run (one row per run, runs told apart by :data:`RUN_KEY`).

    :param frame: tidy results (one row per run and evaluation)
    :return: the rows at each run's largest ``timestep``
    """
    if frame.empty:
        return frame
    last = frame.groupby(run_key(frame), dropna=False)["timestep"].transform("max")
    return frame[frame["timestep"] == last]


def incomplete_section(title: str, n_done: int, n_runs: int, detail: str = "", unit: str = "runs") -> Section:
    """
    The section of an experiment whose runs are not all finished: how many are, instead of verdicts.

    :param title: the section's heading (:data:`TITLES`)
    :param n_done: its finished runs
    :param n_runs: its runs
    :param detail: what to add (e.g. the count of each sweep)
    :param unit: what is counted (``runs``; ``bias terms`` where the runs are done and their measurements are not)
    :return: the section, with ``progress`` set
    """
    progress = f"{n_done} of {n_runs} {unit} done"
    text = f"**{progress}**: no verdicts, figure or tables until all are done (rerun the command to go on)."
    return Section(title, markdown=text + (f"\n\n{detail}" if detail else "") + "\n", progress=progress)


def diagnostics_table(frame: pd.DataFrame, by: tuple[str, ...] = ("env", "variant")) -> str:
    """
    Markdown: per group, the final MC return (mean [95% CI] and IQM), terminated training episodes, q0, mc0 and
    action gap.

    :param frame: tidy results with the diagnostics columns (``terminations``, ``q0``, ``mc0``, ``action_gap``)
    :param by: the grouping columns
    :return: the table
    """
    rows = final_rows(frame)
    rows = rows.reindex(columns=[*frame.columns, *DIAGNOSTICS.difference(frame.columns)])
    lines = [
        "| "
        + " | ".join(by)
        + " | seeds | final MC return | IQM | terminated training episodes (per seed) | q0 | mc0 | action gap |",
        "|" + "---|" * len(by) + "---:|---|---:|---|---:|---:|---:|",
    ]
    for key, group in rows.sort_values("seed").groupby(list(by), sort=True, observed=True):
        keys = key if isinstance(key, tuple) else (key,)
        per_seed = ", ".join("n/a" if np.isnan(value) else f"{value:.0f}" for value in group["terminations"])
        cells = [f"{group[column].mean():.3g}" for column in ("q0", "mc0", "action_gap")]
        lines.append(
            "| "
            + " | ".join(map(key_text, keys))
            + f" | {len(group)} | {mean_ci(group['mc_return'])} | {iqm(group['mc_return']):.4g} | {per_seed} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"
