"""Thesis Fig. 4.5 / B.1: PNormDBRM with p = 2, 6 and 10 off-policy on the exploration buffer, its section of the report."""

from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import all_of, below, greater
from sb3_dbrm.reports.figures import learning_figure
from sb3_dbrm.reports.sections import BREAKDOWN, TITLES, Section, final_rows, steps_text
from sb3_dbrm.reports.thesis import LEARNING_ROWS, OFFLINE, _envs, final_table, what_ran

# Fig. B.1 trains p = 2, 6 and 10 for 2.5 million updates on the exploration buffer; Fig. 4.5 trains p = 10 on
# for 10 million on the same buffer
THESIS_PNORM_UPDATES = 2_500_000
THESIS_LONG_UPDATES = 10_000_000


def pnorm_scope(n_updates: int, n_runs: int, n_long: int) -> str:
    """
    What the p-norm runs cover of the thesis's two figures, and why not the other one.

    :param n_updates: the runs' gradient steps
    :param n_runs: the runs
    :param n_long: those of the largest p (the ones Fig. 4.5 trains on)
    :return: the paragraph
    """
    extra = n_long * THESIS_LONG_UPDATES
    if n_updates == THESIS_PNORM_UPDATES:
        length = "the length of the thesis's Fig. B.1 (p = 2, 6 and 10)"
    else:
        length = f"where the thesis's Fig. B.1 (p = 2, 6 and 10) is {steps_text(THESIS_PNORM_UPDATES)} long"
    return (
        f"These {n_runs} runs are {steps_text(n_updates)} gradient steps long, {length}. Its Fig. 4.5 trains p = 10 on to "
        f"{steps_text(THESIS_LONG_UPDATES)} steps on the same buffer: {n_long} more runs of {steps_text(THESIS_LONG_UPDATES)} "
        f"steps here, {extra / 1e6:.0f}M gradient steps, more than all {n_runs} runs of this figure "
        f"({n_runs * n_updates / 1e6:.0f}M), which this 2-core machine cannot give in the sittings it has. So the "
        "claim below is decided at the end of these runs, not at Fig. 4.5's 10M, where the thesis reports p = 10 "
        'learning non-trivial policies on Acrobot (at 2.5M it saw p = 10 "performing better" there): a "not '
        'reproduced" here would not contradict the 10M result.'
    )


def per_seed_table(frame: pd.DataFrame, env: str, by: str = "p") -> str:
    """
    One env's final returns seed by seed, a column per value of ``by``, with each run's Q and discounted return at the
    initial states (q0, mc0) where recorded; and, for an env with a breakdown line, which seeds fail at every value and
    which at some only: whether the seed (its dataset and initialization) or ``by`` decides.

    :param frame: tidy results
    :param env: the env
    :param by: the column that varies across each seed's runs
    :return: the markdown
    """
    rows = final_rows(frame[frame["env"] == env])
    rows = rows.reindex(columns=[*rows.columns, *{"q0", "mc0"}.difference(rows.columns)])
    values = sorted(rows[by].unique())
    lines = [
        f"**{env}**, final MC return per seed (q0 / mc0: Q and discounted return at the initial states)\n",
        "| seed | " + " | ".join(f"{by} = {value:g}" for value in values) + " |",
        "|---:|" + "---|" * len(values),
    ]
    failing: dict[int, list[float]] = {}
    threshold = BREAKDOWN.get(env)
    for seed, group in rows.groupby("seed", sort=True):
        cells = []
        for value in values:
            run = group[group[by] == value]
            if run.empty:
                cells.append("")
                continue
            ret, q0, mc0 = (float(run[column].iloc[0]) for column in ("mc_return", "q0", "mc0"))
            cells.append(f"{ret:.1f}" + ("" if np.isnan(q0) else f" ({q0:.1f} / {mc0:.1f})"))
            if threshold is not None and ret < threshold:
                failing.setdefault(int(seed), []).append(value)
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    if threshold is not None:
        every = ", ".join(str(seed) for seed, failed in failing.items() if len(failed) == len(values))
        some = {seed: failed for seed, failed in failing.items() if len(failed) < len(values)}
        some_text = ", ".join(f"{seed} ({by} = {', '.join(f'{v:g}' for v in failed)})" for seed, failed in some.items())
        text += (
            f"\nBelow {threshold:g} at every {by}: {'seeds ' + every if every else 'no seed'}; at some {by} only: "
            f"{'seeds ' + some_text if some_text else 'no seed'} "
            f"({rows['seed'].nunique()} seeds).\n"
        )
    return text


def pnorm_section(frame: pd.DataFrame, out: Path) -> Section:
    """Thesis Fig. 4.5 / B.1: PNormDBRM with several p on the exploration buffer."""
    longest = int(frame["timestep"].max())
    figure = "Fig. B.1's length" if longest == THESIS_PNORM_UPDATES else f"Fig. B.1: {steps_text(THESIS_PNORM_UPDATES)}"
    learning_figure(
        frame,
        out / "fig4_5_pnorm.png",
        hue="p",
        envs=_envs(frame),
        # each p minimizes its own objective: its training loss over its first value, not on one axis with the others';
        # L_D(f; f) is mean δ² for every p
        rows=(LEARNING_ROWS[0], ("loss", "training loss, each p's own"), ("bellman_residual", "L_D(f; f), mean δ², any p")),
        normalized_rows=("loss",),
        xlabel="gradient steps",
        title=f"p-norm DBRM off-policy on the exploration buffer: {what_ran(frame, 'gradient steps')}\n({figure}; the "
        f"thesis's Fig. 4.5 trains p = 10 on to {steps_text(THESIS_LONG_UPDATES)})",
    )
    claims: list = []
    ps = sorted(frame["p"].unique())
    if "Acrobot-v1" in frame["env"].values and 2 in ps and len(ps) > 1:
        top = ps[-1]
        # the p of a seed train on the same buffer from the same initialization: paired by seed
        by_seed = final_rows(frame[frame["env"] == "Acrobot-v1"]).pivot_table(index="seed", columns="p", values="mc_return")
        p2 = by_seed[2].to_numpy()
        claims.append(
            all_of(
                f"p = {top:g} learns Acrobot off-policy where p = 2 fails",
                [
                    greater(
                        f"p = {top:g} above p = 2",
                        by_seed[top].to_numpy(),
                        p2,
                        (f"p={top:g}", "p=2"),
                        env="Acrobot-v1",
                        cap=OFFLINE,
                        paired=True,
                    ),
                    below("p = 2 fails", p2, BREAKDOWN["Acrobot-v1"], "p=2", env="Acrobot-v1", cap=OFFLINE),
                ],
                f"p = {top:g} significantly above p = 2 (paired by seed), and p = 2 below {BREAKDOWN['Acrobot-v1']:g}",
            )
        )
    finals = final_rows(frame)
    top = finals["p"] == finals["p"].max()
    scope = pnorm_scope(int(frame["timestep"].max()), len(finals), int(top.sum()))
    seeds = "\n".join(per_seed_table(frame, env) for env in _envs(frame))
    markdown = scope + "\n\n" + final_table(frame, ("env", "p")) + "\n" + seeds
    return Section(TITLES["pnorm"], "fig4_5_pnorm.png", markdown, claims)
