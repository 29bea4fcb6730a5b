"""
The factor study (beyond the thesis): why DBRM fails on-policy where the thesis reports it as good as Q-learning.

The on-policy runs give DQN and DBRM (β = 1); the factor sweeps add DBRM with another residual weight β and
DBRM with time-limit truncations stored as terminal transitions. For each variant the report shows the
learning curves, the number of successful (terminated) training episodes, and the diagnostics of the final
model (Q at the initial states against the Monte-Carlo return, the action gap), which tell an agent that
stopped exploring on a flat Q from one that learned.
"""

from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import Verdict, greater
from sb3_dbrm.reports.figures import learning_figure
from sb3_dbrm.reports.sections import TITLES, Section, diagnostics_table, final_rows

FACTOR_ROWS = (
    ("mc_return", "MC return"),
    ("terminations", "terminated training episodes"),
    ("bellman_residual", "L_D(f; f)"),
)
BASELINE, FULL = "DQN", "DBRM (β = 1)"
TIMEOUTS = "DBRM, timeouts terminal"


def _variant(row: pd.Series) -> str:
    if row.get("sweep") == "factors_timeouts":
        return TIMEOUTS
    if row["algo"] == "dqn":
        return BASELINE
    weight = row.get("residual_weight", np.nan)
    if pd.isna(weight) or weight == 1.0:
        return FULL
    return "DBRM (β = 0, semi-gradient)" if weight == 0.0 else f"DBRM (β = {weight:g})"


def factor_frame(onpolicy: pd.DataFrame, factors: list[pd.DataFrame]) -> pd.DataFrame:
    """
    The on-policy runs of the factor sweeps' envs and seeds, and the factor runs, with a ``variant`` column.

    :param onpolicy: tidy results of the on-policy sweep
    :param factors: tidy results of the factor sweeps
    :return: one frame
    """
    runs = pd.concat(factors, ignore_index=True)
    same = onpolicy["env"].isin(runs["env"].unique()) & onpolicy["seed"].isin(runs["seed"].unique())
    frame = pd.concat([onpolicy[same], runs], ignore_index=True)
    return frame.assign(variant=frame.apply(_variant, axis=1))


def factor_claims(frame: pd.DataFrame) -> list[Verdict]:
    """
    For each env and each DBRM variant: does it end above plain DBRM (β = 1)? Rule of :func:`greater`.

    These are findings of this project's factor study, not claims of the thesis.

    :param frame: the output of :func:`factor_frame`
    :return: the verdicts
    """
    rows = final_rows(frame)
    verdicts = []
    for env, group in rows.groupby("env", sort=True):
        full = group[group["variant"] == FULL].sort_values("seed")["mc_return"].to_numpy()
        for variant in sorted(set(group["variant"]) - {FULL, BASELINE}):
            values = group[group["variant"] == variant].sort_values("seed")["mc_return"].to_numpy()
            verdicts.append(
                greater(
                    f"(factor study, not a thesis claim) {variant} ends above DBRM (β = 1) on {env}",
                    values,
                    full,
                    (variant, "DBRM"),
                )
            )
    return verdicts


def factors_figure(frame: pd.DataFrame, path: str | Path) -> None:
    """Learning curves of every variant, one column per env: return, terminated episodes, L_D(f; f)."""
    envs = sorted(frame["env"].unique())
    learning_figure(frame, path, envs=envs, rows=FACTOR_ROWS, hue="variant", title="Factor study (beyond the thesis)")


def factors_section(onpolicy: pd.DataFrame, factors: list[pd.DataFrame], out: Path, gamma: float = 0.99) -> Section:
    """
    The factor study's part of the report: figure ``factors.png``, the diagnostics table, the findings.

    :param onpolicy: tidy results of the on-policy sweep
    :param factors: tidy results of the factor sweeps
    :param out: the report's folder
    :param gamma: the runs' discount factor, for the flat value -1/(1-γ) the text names
    :return: the section
    """
    frame = factor_frame(onpolicy, factors)
    factors_figure(frame, out / "factors.png")
    text = (
        "Beyond the thesis. DBRM (β = 1) is the on-policy experiment's DBRM; the other variants change one thing.\n"
        "*terminated training episodes*: episodes that ended by termination, not the time limit, during training\n"
        f"(the successes: the only transitions that anchor Q below the flat -1/(1-γ) = {-1 / (1 - gamma):.4g});\n"
        "*q0*: mean max_a Q(s0, a) of the final model over 10 initial states, *mc0*: the discounted return its\n"
        "ε = 0.02 policy then collects (a calibrated Q has q0 ≈ mc0); *action gap*: mean over the final replay buffer\n"
        "of the largest minus the second largest Q(s, a).\n\n" + diagnostics_table(frame)
    )
    return Section(TITLES["factors"], "factors.png", text, factor_claims(frame))
