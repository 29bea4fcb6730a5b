"""The thesis's figures, tables and claims from the tidy results of the reproduction sweeps."""

import os
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import (
    ALPHA,
    CAPS,
    PLAN_DATE,
    Claim,
    Verdict,
    all_of,
    below,
    decide,
    equivalent,
    greater,
    not_worse,
)
from sb3_dbrm.reports.figures import RETURN_RANGES, learning_figure, residual_drift_figure
from sb3_dbrm.reports.margins import PRIMARY_FRACTION
from sb3_dbrm.reports.power import POWER, power_markdown
from sb3_dbrm.reports.sections import (
    BREAKDOWN,
    TITLES,
    Section,
    diagnostics_table,
    final_rows,
    key_text,
    q_learning_arm,
    steps_text,
)
from sb3_dbrm.reports.stats import mean_ci
from sb3_dbrm.reports.verdict_tables import (
    claims_frame,
    claims_markdown,
    evidence_markdown,
    power_frame,
    sensitivity_markdown,
)

ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
ONLINE, OFFLINE = CAPS["on-policy"], CAPS["off-policy"]  # the caps of the power rule, per experiment
POWER_FILE, CLAIMS_FILE, SECTIONS_FILE = "power.csv", "claims.csv", "sections.csv"
LEARNING_ROWS = (("mc_return", "MC return"), ("loss", "training loss"), ("bellman_residual", "L_D(f; f)"))
# DQN's Huber TD loss and DBRM's mean δ² are different objectives: each run's over its first value, never on one axis
# as if comparable; L_D(f; f) is mean δ² for every arm
OWN_LOSS_ROWS = (
    ("mc_return", "MC return"),
    ("loss", "training loss, each arm's own"),
    ("bellman_residual", "L_D(f; f), mean δ², any arm"),
)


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
        lines.append("| " + " | ".join(map(key_text, keys)) + f" | {len(group)} | {returns} | {residual_text} |")
    return "\n".join(lines) + "\n"


def onpolicy_section(frame: pd.DataFrame, out: Path) -> Section:
    """Thesis Fig. 4.1: DQN vs DBRM, each collecting its own data."""
    title = f"On-policy (Fig. 4.1): {what_ran(frame)}"
    learning_figure(
        frame,
        out / "fig4_1_onpolicy.png",
        envs=_envs(frame),
        rows=OWN_LOSS_ROWS,
        normalized_rows=("loss",),
        title=title,
        xlabel="environment steps",
    )
    claims: list = []
    q, q_name = q_learning_arm(frame)
    if "CartPole-v1" in frame["env"].values:
        claims.append(
            greater(
                "DBRM significantly outperforms Q-learning on CartPole on-policy",
                _finals(frame, env="CartPole-v1", algo="dbrm"),
                _finals(frame, env="CartPole-v1", algo=q),
                ("DBRM", q_name),
                env="CartPole-v1",
                cap=ONLINE,
            )
        )
    for env in ("Acrobot-v1", "MountainCar-v0"):
        if env in frame["env"].values:
            claims.append(
                not_worse(
                    f"DBRM compares favorably to Q-learning on {env} on-policy",
                    _finals(frame, env=env, algo="dbrm"),
                    _finals(frame, env=env, algo=q),
                    ("DBRM", q_name),
                    env=env,
                    cap=ONLINE,
                    learns=BREAKDOWN[env],
                )
            )
    parts = [
        greater(
            f"{env}: {q_name}'s L_D(f; f) above DBRM's",
            _finals(frame, "bellman_residual", env=env, algo=q),
            _finals(frame, "bellman_residual", env=env, algo="dbrm"),
            (q_name, "DBRM"),
            log=True,
            cap=ONLINE,
        )
        for env in _envs(frame)
    ]
    claims.append(all_of("DBRM reaches a lower L_D(f;f) than Q-learning", parts, "on every environment"))
    if {"q0", "mc0"} <= set(frame.columns) and final_rows(frame)["q0"].notna().all():
        claims.append(value_error_claim(frame, q, q_name))
    text = final_table(frame) + "\nDiagnostics of the final models (defined in the factor study's section):\n\n"
    text += diagnostics_table(frame, ("env", "algo"))
    return Section(TITLES["onpolicy"], "fig4_1_onpolicy.png", text, claims)


VALUE_ERROR_CLAIM = "Q-learning's Q is further from the true values than DBRM's (|q0 - mc0| at the initial states)"


def value_error_claim(frame: pd.DataFrame, q: str, q_name: str) -> Claim:
    """
    Thesis §4.1.6: "the functions learned by Q-learning are further away from Q* than DBRM". Q* is not known; the
    final model's error at the initial states stands for it: |q0 - mc0|, mean max_a Q(s0, a) against the discounted
    return its ε = 0.02 policy collects from there (a lower bound of V*, near it for a policy that learned). On every
    env, Q-learning's error above DBRM's by the residual fold (log10 values), unpaired (each arm its own runs).

    :param frame: tidy results of the on-policy sweep, with the final models' ``q0`` and ``mc0``
    :param q: the Q-learning arm's ``algo``
    :param q_name: its name
    :return: the claim
    """
    parts = []
    for env in _envs(frame):
        errors = {
            algo: np.abs(_finals(frame, "q0", env=env, algo=algo) - _finals(frame, "mc0", env=env, algo=algo))
            for algo in (q, "dbrm")
        }
        parts.append(
            greater(
                f"{env}: Q-learning's |q0 - mc0| above DBRM's",
                errors[q],
                errors["dbrm"],
                (q_name, "DBRM"),
                log=True,
                cap=ONLINE,
            )
        )
    return all_of(VALUE_ERROR_CLAIM, parts, "on every environment")


def noise_section(frame: pd.DataFrame, out: Path) -> Section:
    """Thesis Fig. 4.2: MountainCar at several noise levels."""
    by_algo = frame.assign(env=frame["algo"])  # one column per algorithm, one line per noise level
    algos = sorted(frame["algo"].unique())
    bounds = RETURN_RANGES.get(_envs(frame)[0])
    learning_figure(
        by_algo,
        out / "fig4_2_noise.png",
        hue="noise_level",
        envs=algos,
        rows=LEARNING_ROWS[:1] + LEARNING_ROWS[2:],
        title=f"{', '.join(_envs(frame))} with action noise (Fig. 4.2): {what_ran(frame)}",
        xlabel="environment steps",
        ranges={algo: bounds for algo in algos} if bounds else {},
    )
    levels = sorted(frame["noise_level"].unique())
    low, high = levels[0], levels[-1]

    def drops(algo: str) -> np.ndarray:
        # paired by seed: return at the lowest noise minus return at the highest
        finals = final_rows(frame[frame["algo"] == algo]).pivot_table(index="seed", columns="noise_level", values="mc_return")
        return (finals[low] - finals[high]).dropna().to_numpy()

    q, q_name = q_learning_arm(frame)
    env = _envs(frame)[0]
    claim = greater(
        f"DBRM degrades with noise faster than Q-learning (MountainCar, noise {low:g} to {high:g})",
        drops("dbrm"),
        drops(q),
        ("DBRM's drop", f"{q_name}'s drop"),
        env=env,
        cap=ONLINE,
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
        rows=OWN_LOSS_ROWS,
        normalized_rows=("loss",),
        xlabel="gradient steps",
        title=f"Off-policy, one {collector} dataset per seed (Fig. 4.3): {what_ran(frame, 'gradient steps')}",
    )
    claims: list = []
    if "Acrobot-v1" in frame["env"].values:
        claims.append(
            below(
                "DBRM breaks down off-policy on Acrobot",
                _finals(frame, env="Acrobot-v1", algo="dbrm"),
                BREAKDOWN["Acrobot-v1"],
                "DBRM off-policy",
                env="Acrobot-v1",
                cap=OFFLINE,
            )
        )
    if onpolicy is not None:
        # on- and off-policy runs of a seed share no data (the datasets' collectors are runs of their own), so unpaired
        for env in ("CartPole-v1", "MountainCar-v0"):
            if env in frame["env"].values and env in onpolicy["env"].values:
                claims.append(
                    greater(
                        f"DBRM degrades off-policy on {env} (on-policy above off-policy)",
                        _finals(onpolicy, env=env, algo="dbrm"),
                        _finals(frame, env=env, algo="dbrm"),
                        ("on-policy", "off-policy"),
                        env=env,
                        cap=OFFLINE,
                    )
                )
        q, q_name = q_learning_arm(frame, onpolicy)
        parts = [
            equivalent(
                env,
                _finals(frame, env=env, algo=q),
                _finals(onpolicy, env=env, algo=q),
                (f"off-policy {q_name}", f"on-policy {q_name}"),
                env=env,
                cap=OFFLINE,
                learns=BREAKDOWN.get(env),
            )
            for env in _envs(frame)
            if env in onpolicy["env"].values
        ]
        claims.append(
            all_of(
                "Q-learning is not sensitive to off-policy data",
                parts,
                "off-policy the same as on-policy within the margin (equivalence), every env",
            )
        )
    return Section(TITLES["offline"], "fig4_3_offline.png", final_table(frame), claims)


def drift_section(drift: pd.DataFrame, out: Path, env: str = "Acrobot-v1") -> Section:
    """
    Thesis Fig. B.2: the residuals (a)-(d) along trajectories of the trained on- and off-policy DBRM agents.

    :param drift: the residuals, rows of :func:`sb3_dbrm.reports.drift.residual_drift` with a ``seed`` column
    :param out: the report's folder
    :param env: the env the agents were trained on, as the figure names it
    :return: the section
    """
    restarts = drift["restart"].nunique()
    seeds = f"{drift['seed'].nunique()} seeds × " if "seed" in drift.columns else ""
    title = f"Residual drift, {env} (Fig. B.2): {seeds}{restarts} restarts, mean [95% CI]"
    residual_drift_figure(drift, out / "figB_2_drift.png", title=title)
    per_seed = drift.assign(abs_delta=drift["delta"].abs()).groupby(["seed", "kind"])["abs_delta"].mean().unstack()
    # a seed's residuals (a)-(d) are of the same two agents: paired by seed
    claims: list = [
        greater(
            "The off-policy agent reaches smaller residuals than the on-policy one (|δ(b)| > |δ(a)|)",
            per_seed["b"].to_numpy(),
            per_seed["a"].to_numpy(),
            ("|δ(b)|", "|δ(a)|"),
            log=True,
            paired=True,
            cap=OFFLINE,
        ),
        greater(
            "The off-policy agent's small residual relies on residual drift (|δ(c)| > |δ(a)|)",
            per_seed["c"].to_numpy(),
            per_seed["a"].to_numpy(),
            ("|δ(c)|", "|δ(a)|"),
            log=True,
            paired=True,
            cap=OFFLINE,
        ),
    ]
    lines = ["| kind | mean \\|δ\\| over seeds [95% CI] |", "|---|---|"]
    lines += [f"| δ({kind}) | {mean_ci(per_seed[kind])} |" for kind in per_seed.columns]
    return Section(TITLES["drift"], "figB_2_drift.png", "\n".join(lines) + "\n", claims)


def what_ran(frame: pd.DataFrame, unit: str = "steps") -> str:
    """
    What a figure's runs were, from the data: the seeds per line and each env's run length.

    :param frame: tidy results
    :param unit: what the horizontal axis counts
    :return: e.g. ``10 seeds per line (faint: each); 30 000 steps on CartPole-v1; 60 000 steps on Acrobot-v1,
        MountainCar-v0``
    """
    finals = final_rows(frame)
    lengths = finals.groupby("env")["timestep"].max()
    by_length: dict[int, list[str]] = {}
    for env in _envs(frame):
        by_length.setdefault(int(lengths[env]), []).append(env)
    if len(by_length) == 1:
        steps = [f"{steps_text(next(iter(by_length)))} {unit}"]
    else:
        steps = [f"{steps_text(length)} {unit} on {', '.join(envs)}" for length, envs in by_length.items()]
    return "; ".join([f"{finals['seed'].nunique()} seeds per line (faint: each)", *steps])


def _envs(frame: pd.DataFrame) -> list[str]:
    present = set(frame["env"].unique())
    return [env for env in ENVS if env in present] + sorted(present - set(ENVS))


ANALYSIS = (
    "Verdicts by the rules of [docs/statistics.md](../../docs/statistics.md) ({date}): each family's one-sided tests "
    "Holm-corrected at α = {alpha:g}, margins {fraction:.0%} of each env's span from random play to the best known "
    "return, equivalence and non-inferiority named as such, paired tests where arms share a seed's dataset or agents, "
    "and the power rule's n from these runs' own variance. The runs committed in `results/` by 2026-12-18 were made "
    "before those rules: for them this is a **re-analysis of existing runs, not pre-registered**; the runs the power "
    "rule sizes come after it."
)


def write_report(sections: list[Section], path: str | os.PathLike, header: str) -> list[Verdict]:
    """
    Write ``REPORT.md``: the header, every claim decided together (:func:`~sb3_dbrm.reports.claims.decide`) in the
    claims' table with its evidence, the sensitivity and power tables, then each section's figure and tables; and the
    power table as ``power.csv``, the verdicts as ``claims.csv`` and the sections with their progress as
    ``sections.csv`` beside it.

    :param sections: the experiments' sections, in order; one whose ``progress`` is set (its runs not all done)
        gets a row saying so in the claims' table instead of verdicts; the others get their ``verdicts``
    :param path: the Markdown file to write
    :param header: text before the sections (profile, command, run lengths, time)
    :return: every claim's verdict, in order (none of the incomplete sections)
    """
    complete = [section for section in sections if section.progress is None]
    items = [claim for section in complete for claim in section.claims]
    verdicts = decide(items)
    start = 0
    for section in complete:
        section.verdicts, start = verdicts[start : start + len(section.claims)], start + len(section.claims)
    analysis = ANALYSIS.format(date=PLAN_DATE, alpha=ALPHA, fraction=PRIMARY_FRACTION)
    lines = [header, "## Claims", "", analysis, "", claims_markdown(verdicts).rstrip("\n")]
    for section in sections:
        if section.progress is not None:  # its claims are not judged on part of its runs
            pending = f"**{section.progress}**: verdicts once every run is done"
            lines.append(f"| {section.title}: its claims | | | | | | | | {pending} |")
    lines += ["", "### Evidence", "", evidence_markdown(verdicts)]
    lines += ["### Sensitivity to the margin", "", sensitivity_markdown(items)]
    frame = power_frame(verdicts)
    frame.to_csv(Path(path).parent / POWER_FILE, index=False, float_format="%.6g")
    titles = [section.title for section in complete for _ in section.claims]
    claims_frame(verdicts, titles).to_csv(Path(path).parent / CLAIMS_FILE, index=False, float_format="%.6g")
    # each section, and for one whose runs are not all done how many are (the candidates' table reads it)
    progress = [{"section": section.title, "progress": section.progress or ""} for section in sections]
    pd.DataFrame(progress, columns=["section", "progress"]).to_csv(Path(path).parent / SECTIONS_FILE, index=False)
    lines += [
        "### Power: the runs per group each claim needs",
        "",
        f"From these runs' variance (the pilot), the n per group at which each hypothesis's tests have "
        f"{POWER:.0%} power at its margin, at its family's Bonferroni level (also in `{POWER_FILE}`):",
        "",
        power_markdown(frame),
    ]
    for section in sections:
        lines += [f"## {section.title}", ""]
        if section.figure:
            lines += [f"![{section.title}]({section.figure})", ""]
        lines += [section.markdown, ""]
    Path(path).write_text("\n".join(lines))
    return verdicts
