"""The thesis's figures, tables and claims from the tidy results of the reproduction sweeps."""

import os
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import Verdict, all_of, below, greater, not_worse
from sb3_dbrm.reports.figures import learning_figure, residual_drift_figure
from sb3_dbrm.reports.sections import (
    BREAKDOWN,
    MARGINS,
    TITLES,
    Section,
    diagnostics_table,
    final_rows,
    q_learning_arm,
    steps_text,
)
from sb3_dbrm.reports.stats import mean_ci

ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
LEARNING_ROWS = (("mc_return", "MC return"), ("loss", "training loss"), ("bellman_residual", "L_D(f; f)"))


def _finals(frame: pd.DataFrame, column: str = "mc_return", **where: object) -> np.ndarray:
    rows = final_rows(frame)
    for key, value in where.items():
        rows = rows[rows[key] == value]
    return rows.sort_values("seed")[column].to_numpy(dtype=float)


def final_table(frame: pd.DataFrame, by: tuple[str, ...] = ("env", "algo")) -> str:
    """Markdown table of the final MC return and L_D(f; f) per group: mean over seeds [95% bootstrap CI]."""
    rows = final_rows(frame)
    lines = [
        "| " + " | ".join(by) + " | seeds | final MC return | final L_D(f; f) |",
        "|" + "---|" * (len(by) + 3),
    ]
    for key, group in rows.groupby(list(by), sort=True):
        keys = key if isinstance(key, tuple) else (key,)
        returns, residual = mean_ci(group["mc_return"]), mean_ci(group["bellman_residual"])
        residual_text = f"{residual.mean:.3g} [{residual.low:.3g}, {residual.high:.3g}]"
        lines.append("| " + " | ".join(map(str, keys)) + f" | {len(group)} | {returns} | {residual_text} |")
    return "\n".join(lines) + "\n"


def onpolicy_section(frame: pd.DataFrame, out: Path) -> Section:
    """Thesis Fig. 4.1: DQN vs DBRM, each collecting its own data."""
    learning_figure(frame, out / "fig4_1_onpolicy.png", envs=_envs(frame), rows=LEARNING_ROWS, title="On-policy (Fig. 4.1)")
    claims = []
    q, q_name = q_learning_arm(frame)
    if "CartPole-v1" in frame["env"].values:
        claims.append(
            greater(
                "DBRM significantly outperforms Q-learning on CartPole on-policy",
                _finals(frame, env="CartPole-v1", algo="dbrm"),
                _finals(frame, env="CartPole-v1", algo=q),
                ("DBRM", q_name),
            )
        )
    for env in ("Acrobot-v1", "MountainCar-v0"):
        if env in frame["env"].values:
            claims.append(
                not_worse(
                    f"DBRM compares favorably to Q-learning on {env} on-policy",
                    _finals(frame, env=env, algo="dbrm"),
                    _finals(frame, env=env, algo=q),
                    MARGINS[env],
                    ("DBRM", q_name),
                    learns=BREAKDOWN[env],
                )
            )
    parts = [
        greater(
            f"{env}: {q_name}'s L_D(f; f) above DBRM's",
            _finals(frame, "bellman_residual", env=env, algo=q),
            _finals(frame, "bellman_residual", env=env, algo="dbrm"),
            (q_name, "DBRM"),
        )
        for env in _envs(frame)
    ]
    claims.append(all_of("DBRM reaches a lower L_D(f;f) than Q-learning", parts, "on every environment"))
    text = final_table(frame) + "\nDiagnostics of the final models (defined in the factor study's section):\n\n"
    text += diagnostics_table(frame, ("env", "algo"))
    return Section(TITLES["onpolicy"], "fig4_1_onpolicy.png", text, claims)


def noise_section(frame: pd.DataFrame, out: Path) -> Section:
    """Thesis Fig. 4.2: MountainCar at several noise levels."""
    by_algo = frame.assign(env=frame["algo"])  # one column per algorithm, one line per noise level
    learning_figure(
        by_algo,
        out / "fig4_2_noise.png",
        hue="noise_level",
        envs=sorted(frame["algo"].unique()),
        rows=LEARNING_ROWS[:1] + LEARNING_ROWS[2:],
        title=f"{', '.join(_envs(frame))} with action noise (Fig. 4.2)",
    )
    levels = sorted(frame["noise_level"].unique())
    low, high = levels[0], levels[-1]

    def drops(algo: str) -> np.ndarray:
        # paired by seed: return at the lowest noise minus return at the highest
        finals = final_rows(frame[frame["algo"] == algo]).pivot_table(index="seed", columns="noise_level", values="mc_return")
        return (finals[low] - finals[high]).dropna().to_numpy()

    q, q_name = q_learning_arm(frame)
    claim = greater(
        f"DBRM degrades with noise faster than Q-learning (MountainCar, noise {low:g} to {high:g})",
        drops("dbrm"),
        drops(q),
        ("DBRM's drop", f"{q_name}'s drop"),
    )
    return Section(TITLES["noise"], "fig4_2_noise.png", final_table(frame, ("algo", "noise_level")), [claim])


def offline_section(frame: pd.DataFrame, onpolicy: pd.DataFrame | None, out: Path, collector: str = "DQN") -> Section:
    """
    Thesis Fig. 4.3: DQN and DBRM trained with no interaction on one dataset per seed, collected by DQN.

    :param frame: tidy results of the off-policy sweep
    :param onpolicy: tidy results of the on-policy sweep (``None``: no claims that compare with it)
    :param out: the report's folder
    :param collector: the algorithm that collected the datasets, as the figure names it
    :return: the section
    """
    learning_figure(
        frame,
        out / "fig4_3_offline.png",
        envs=_envs(frame),
        x="timestep",
        rows=LEARNING_ROWS,
        title=f"Off-policy, one {collector} dataset per seed (Fig. 4.3; x: gradient steps)",
    )
    claims = []
    if "Acrobot-v1" in frame["env"].values:
        claims.append(
            below(
                "DBRM breaks down off-policy on Acrobot",
                _finals(frame, env="Acrobot-v1", algo="dbrm"),
                BREAKDOWN["Acrobot-v1"],
                "DBRM off-policy",
            )
        )
    if onpolicy is not None:
        for env in ("CartPole-v1", "MountainCar-v0"):
            if env in frame["env"].values and env in onpolicy["env"].values:
                claims.append(
                    greater(
                        f"DBRM degrades off-policy on {env} (on-policy above off-policy)",
                        _finals(onpolicy, env=env, algo="dbrm"),
                        _finals(frame, env=env, algo="dbrm"),
                        ("on-policy", "off-policy"),
                    )
                )
        q, q_name = q_learning_arm(frame, onpolicy)
        parts = [
            not_worse(
                env,
                _finals(frame, env=env, algo=q),
                _finals(onpolicy, env=env, algo=q),
                MARGINS[env],
                (f"off-policy {q_name}", f"on-policy {q_name}"),
                learns=BREAKDOWN.get(env),
            )
            for env in _envs(frame)
            if env in onpolicy["env"].values
        ]
        claims.append(
            all_of("Q-learning is not sensitive to off-policy data", parts, "off-policy as good as on-policy, every env")
        )
    return Section(TITLES["offline"], "fig4_3_offline.png", final_table(frame), claims)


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
    learning_figure(
        frame,
        out / "fig4_5_pnorm.png",
        hue="p",
        envs=_envs(frame),
        rows=LEARNING_ROWS,
        title="p-norm DBRM off-policy on the exploration buffer (Fig. 4.5, B.1; x: gradient steps)",
    )
    claims = []
    ps = sorted(frame["p"].unique())
    if "Acrobot-v1" in frame["env"].values and 2 in ps and len(ps) > 1:
        top = ps[-1]
        p2 = _finals(frame, env="Acrobot-v1", p=2)
        claims.append(
            all_of(
                f"p = {top:g} learns Acrobot off-policy where p = 2 fails",
                [
                    greater(f"p = {top:g} above p = 2", _finals(frame, env="Acrobot-v1", p=top), p2, (f"p={top:g}", "p=2")),
                    below("p = 2 fails", p2, BREAKDOWN["Acrobot-v1"], "p=2"),
                ],
                f"p = {top:g} significantly above p = 2, and p = 2 below {BREAKDOWN['Acrobot-v1']:g}",
            )
        )
    finals = final_rows(frame)
    top = finals["p"] == finals["p"].max()
    scope = pnorm_scope(int(frame["timestep"].max()), len(finals), int(top.sum()))
    seeds = "\n".join(per_seed_table(frame, env) for env in _envs(frame))
    markdown = scope + "\n\n" + final_table(frame, ("env", "p")) + "\n" + seeds
    return Section(TITLES["pnorm"], "fig4_5_pnorm.png", markdown, claims)


def drift_section(drift: pd.DataFrame, out: Path, env: str = "Acrobot-v1") -> Section:
    """
    Thesis Fig. B.2: the residuals (a)-(d) along trajectories of the trained on- and off-policy DBRM agents.

    :param drift: the residuals, rows of :func:`sb3_dbrm.reports.drift.residual_drift` with a ``seed`` column
    :param out: the report's folder
    :param env: the env the agents were trained on, as the figure names it
    :return: the section
    """
    residual_drift_figure(drift, out / "figB_2_drift.png", title=f"Residual drift, {env} (Fig. B.2)")
    per_seed = drift.assign(abs_delta=drift["delta"].abs()).groupby(["seed", "kind"])["abs_delta"].mean().unstack()
    claims = [
        greater(
            "The off-policy agent reaches smaller residuals than the on-policy one (|δ(b)| > |δ(a)|)",
            per_seed["b"],
            per_seed["a"],
            ("|δ(b)|", "|δ(a)|"),
        ),
        greater(
            "The off-policy agent's small residual relies on residual drift (|δ(c)| > |δ(a)|)",
            per_seed["c"],
            per_seed["a"],
            ("|δ(c)|", "|δ(a)|"),
        ),
    ]
    lines = ["| kind | mean \\|δ\\| over seeds [95% CI] |", "|---|---|"]
    lines += [f"| δ({kind}) | {mean_ci(per_seed[kind])} |" for kind in per_seed.columns]
    return Section(TITLES["drift"], "figB_2_drift.png", "\n".join(lines) + "\n", claims)


def _envs(frame: pd.DataFrame) -> list[str]:
    present = set(frame["env"].unique())
    return [env for env in ENVS if env in present] + sorted(present - set(ENVS))


def write_report(sections: list[Section], path: str | os.PathLike, header: str) -> list[Verdict]:
    """
    Write ``REPORT.md``: the header, each section's figure and tables, then every claim with its verdict.

    :param sections: the experiments' sections, in order; one whose ``progress`` is set (its runs not all done)
        gets a row saying so in the claims' table instead of verdicts
    :param path: the Markdown file to write
    :param header: text before the sections (profile, command, run lengths, time)
    :return: every claim, in order (none of the incomplete sections)
    """
    claims = [claim for section in sections for claim in section.claims]
    lines = [header, "## Claims", "", "| claim | verdict | rule | evidence |", "|---|---|---|---|"]
    for section in sections:
        rows = [(claim.claim, claim.verdict, claim.rule, claim.evidence) for claim in section.claims]
        if section.progress is not None:  # its claims are not judged on part of its runs
            rows = [(f"{section.title}: its claims", section.progress, "verdicts once every run is done", "")]
        for cells in rows:
            lines.append("| {} | **{}** | {} | {} |".format(*(text.replace("|", "\\|") for text in cells)))
    lines.append("")
    for section in sections:
        lines += [f"## {section.title}", ""]
        if section.figure:
            lines += [f"![{section.title}]({section.figure})", ""]
        lines += [section.markdown, ""]
    Path(path).write_text("\n".join(lines))
    return claims
