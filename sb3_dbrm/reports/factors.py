"""
The factor study (beyond the thesis): why DBRM fails on-policy where the thesis reports it as good as Q-learning.

The thesis's settings are the defaults of OpenAI Baselines' ``deepq``; each factor sweep changes one thing on top
of them. Hypotheses H1 to H3 change it for both arms (H1: training episodes capped at 1 000 steps instead of the
envs' limits; H2: deepq's ε schedule; H3: deepq's dueling Q-head, with Double DQN as the Q-learning arm); the
residual weight β and time-limit truncations stored as terminal transitions change DBRM only. The on-policy runs
are the thesis settings of both arms (DBRM's with β = 1). For each factor and algorithm the report shows the final
return (mean with its CI, IQM), the number of successful (terminated) training episodes and the diagnostics of the
final model (Q at the initial states against the Monte-Carlo return, the action gap), which tell an agent that
stopped exploring on a flat Q from one that learned; and for each factor and env whether it brings DBRM level
with Q-learning, and whether it improves either arm over the thesis settings.
"""

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_dbrm.reports import margins
from sb3_dbrm.reports.claims import CAPS, MIN_SEEDS, Hypothesis, greater, not_worse
from sb3_dbrm.reports.figures import learning_figure
from sb3_dbrm.reports.sections import BREAKDOWN, TITLES, Section, diagnostics_table, final_rows

FACTOR_ROWS = (
    ("mc_return", "MC return"),
    ("terminations", "terminated training episodes"),
    ("bellman_residual", "L_D(f; f)"),
)
PREFIX = "(factor study, not a thesis claim)"
THESIS_SETTINGS = "thesis settings"
# the factor of each factor sweep (its spec's name), in the tables' order; the β sweep's runs are labelled by β
FACTOR_SWEEPS = {
    "factors_time_limit": "H1 (time limit)",
    "factors_exploration": "H2 (ε schedule)",
    "factors_deepq_head": "H3 (deepq head)",
    "factors_residual_weight": "β",
    "factors_timeouts": "timeouts terminal",
}
HYPOTHESES = ("factors_time_limit", "factors_exploration", "factors_deepq_head")
ALGORITHM_NAMES = {"dqn": "DQN", "double_dqn": "Double DQN", "dbrm": "DBRM"}
DBRM = "DBRM"


def _factor(row: pd.Series, base: str = THESIS_SETTINGS, labels: dict[str, str] = FACTOR_SWEEPS) -> str:
    sweep = row.get("sweep")
    if sweep == "factors_residual_weight":
        weight = row.get("residual_weight", np.nan)
        if pd.isna(weight) or weight == 1.0:
            return base
        return "β = 0 (semi-gradient)" if weight == 0.0 else f"β = {weight:g}"
    return labels.get(sweep, base)


def _order(frame: pd.DataFrame, base: str = THESIS_SETTINGS, labels: dict[str, str] = FACTOR_SWEEPS) -> list[str]:
    """The factors in ``frame``: the base settings, H1 to H3, β ascending, then the others by name."""
    hypotheses = [labels[name] for name in HYPOTHESES]

    def rank(factor: str) -> tuple[int, float, str]:
        if factor == base:
            return (0, 0.0, factor)
        if factor in hypotheses:
            return (1, hypotheses.index(factor), factor)
        if factor.startswith("β = "):
            return (2, float(factor.removeprefix("β = ").split()[0]), factor)
        return (3, 0.0, factor)

    return sorted(frame["factor"].unique(), key=rank)


def factor_frame(
    onpolicy: pd.DataFrame,
    factors: list[pd.DataFrame],
    base: str = THESIS_SETTINGS,
    labels: dict[str, str] = FACTOR_SWEEPS,
) -> pd.DataFrame:
    """
    The on-policy runs of the factor sweeps' envs and seeds, and the factor runs, with the columns ``factor`` (what
    was changed: ``thesis settings``, ``H1 (time limit)``, ...; ordered, the base settings first), ``algorithm``
    (DQN, Double DQN, DBRM) and ``variant`` (both: the figure's lines).

    :param onpolicy: tidy results of the on-policy sweep
    :param factors: tidy results of the factor sweeps
    :param base: the name of the on-policy runs' settings, which the factor sweeps change (the thesis's, or deepq's)
    :param labels: the factor of each factor sweep (by its spec's name)
    :return: one frame
    """
    runs = pd.concat(factors, ignore_index=True)
    same = onpolicy["env"].isin(runs["env"].unique()) & onpolicy["seed"].isin(runs["seed"].unique())
    frame = pd.concat([onpolicy[same], runs], ignore_index=True)
    factor = frame.apply(_factor, axis=1, base=base, labels=labels)
    frame = frame.assign(factor=factor, algorithm=frame["algo"].map(ALGORITHM_NAMES))
    frame["algorithm"] = frame["algorithm"].fillna(frame["algo"])
    frame["variant"] = frame["algorithm"] + ", " + frame["factor"]
    frame["factor"] = pd.Categorical(frame["factor"], categories=_order(frame, base, labels), ordered=True)
    return frame


def factor_claims(frame: pd.DataFrame, min_n: int = MIN_SEEDS) -> list[Hypothesis]:
    """
    For each env and each factor: does it bring DBRM level with Q-learning (:func:`not_worse`, the env's margin of
    :mod:`~sb3_dbrm.reports.margins`), and does it improve DBRM, and the Q-learning arm where the factor has one,
    over the base settings (:func:`greater`)? Hypotheses H1 to H3 compare DBRM with the Q-learning arm of the same
    factor (DQN, or Double DQN for H3); the factors of DBRM alone (β, timeouts terminal) with DQN at the thesis
    settings. An env without a span gets no claim. Each arm collects its own data: the groups are not paired. The
    base settings are the first factor of ``frame`` (:func:`factor_frame`'s order), their Q-learning arm the one
    their runs have (DQN, or Double DQN).

    These are findings of this project's factor study, not claims of the thesis: the family ``factors``.

    :param frame: the output of :func:`factor_frame`
    :param min_n: the fewest runs per group tested (below it: underpowered)
    :return: the hypotheses, to be decided with the report's others
    """
    rows = final_rows(frame)
    order = [str(factor) for factor in frame["factor"].cat.categories]
    base = order[0] if order else THESIS_SETTINGS
    base_arms = sorted(set(frame.loc[frame["factor"] == base, "algorithm"]) - {DBRM})
    q_base = base_arms[0] if base_arms else "DQN"
    claims = []
    options = {"family": "factors", "cap": CAPS["on-policy"], "min_n": min_n}
    for env, group in rows.groupby("env", sort=True):
        if env not in margins.ENVS:
            continue

        def finals(factor: str, algorithm: str, group: pd.DataFrame = group) -> np.ndarray:
            chosen = group[(group["factor"] == factor) & (group["algorithm"] == algorithm)]
            return chosen.sort_values("seed")["mc_return"].to_numpy(dtype=float)

        dbrm_base, dqn_base = finals(base, DBRM), finals(base, q_base)
        for factor in [factor for factor in order if factor in set(group["factor"])]:
            if factor == base:
                continue
            arms = sorted(set(group.loc[group["factor"] == factor, "algorithm"]) - {DBRM})
            q_name = arms[0] if arms else q_base
            q_values = finals(factor, q_name) if arms else dqn_base
            dbrm = finals(factor, DBRM)
            if len(dbrm):
                where = "under the same factor" if arms else f"at the {base}"
                claims.append(
                    not_worse(
                        f"{PREFIX} {factor} brings DBRM level with {q_name} {where} on {env}",
                        dbrm,
                        q_values,
                        (f"DBRM, {factor}", f"{q_name}, {factor if arms else base}"),
                        env=env,
                        learns=BREAKDOWN.get(env),
                        **options,
                    )
                )
                claims.append(
                    greater(
                        f"{PREFIX} {factor} improves DBRM over the {base} on {env}",
                        dbrm,
                        dbrm_base,
                        (f"DBRM, {factor}", f"DBRM, {base}"),
                        env=env,
                        **options,
                    )
                )
            if arms:
                against = f"the {base}" if q_name == q_base else f"{q_base} at the {base}"
                claims.append(
                    greater(
                        f"{PREFIX} {factor} improves {q_name} over {against} on {env}",
                        q_values,
                        dqn_base,
                        (f"{q_name}, {factor}", f"{q_base}, {base}"),
                        env=env,
                        **options,
                    )
                )
    return claims


def _pairs_text(pairs: Sequence[tuple[str | None, str]]) -> str:
    # "1 → 0, 0.25 or 0.5", "500 or 200 → 1000", a new value alone where the thesis settings leave the default
    befores, afters = list(dict.fromkeys(before for before, _ in pairs)), list(dict.fromkeys(after for _, after in pairs))
    if befores == [None]:
        return " or ".join(afters)
    if len(befores) == 1:
        return f"{befores[0]} → {' or '.join(afters)}"
    if len(afters) == 1:
        return f"{' or '.join(str(before) for before in befores)} → {afters[0]}"
    return ", ".join(f"{before} → {after}" for before, after in pairs)


def changes_markdown(
    changes: dict[str, dict[str, dict[str, list[tuple[str | None, str]]]]], labels: dict[str, str] = FACTOR_SWEEPS
) -> str:
    """
    Markdown: one line per factor sweep, what it changed from the base settings, per algorithm.

    :param changes: per sweep name, per algorithm (``dqn``, ...), per setting: its ``(before, after)`` values as
        text, ``before`` ``None`` where the thesis settings leave it at the algorithm's default and do not name it
        (:func:`sb3_dbrm.experiments.settings.setting_changes` makes them from the specs that ran)
    :param labels: the factor of each factor sweep
    :return: the lines
    """
    lines = []
    for sweep in sorted(changes, key=lambda name: list(FACTOR_SWEEPS).index(name) if name in FACTOR_SWEEPS else 99):
        by_algo: dict[str, list[str]] = {}
        for algo, settings in changes[sweep].items():
            text = "; ".join(f"`{key}` {_pairs_text(pairs)}" for key, pairs in settings.items()) or "nothing"
            by_algo.setdefault(text, []).append(ALGORITHM_NAMES.get(algo, algo))
        parts = [f"{' and '.join(names)}: {text}" for text, names in by_algo.items()]
        lines.append(f"- **{labels.get(sweep, sweep)}** (`{sweep}`): " + "; ".join(parts) + ".")
    return "\n".join(lines) + "\n" if lines else ""


def factors_figure(frame: pd.DataFrame, path: str | Path, title: str = "Factor study (beyond the thesis)") -> None:
    """Learning curves of every variant, one column per env: return, terminated episodes, L_D(f; f)."""
    envs = sorted(frame["env"].unique())
    seeds = frame["seed"].nunique()
    title = f"{title}: {seeds} seeds per line, mean [95% CI]"
    # a dozen variants: the per-seed lines would hide the means (the diagnostics tables give each seed's successes)
    learning_figure(
        frame, path, envs=envs, rows=FACTOR_ROWS, hue="variant", title=title, per_seed=(), xlabel="environment steps"
    )


def factors_section(
    onpolicy: pd.DataFrame,
    factors: list[pd.DataFrame],
    out: Path,
    gamma: float = 0.99,
    changes: dict[str, Any] | None = None,
    base: str = THESIS_SETTINGS,
    labels: dict[str, str] = FACTOR_SWEEPS,
) -> Section:
    """
    The factor study's part of the report: figures ``factors.png`` (the thesis settings, β and timeouts terminal)
    and ``factors_hypotheses.png`` (the thesis settings and H1 to H3, both arms), the hypotheses' table per env,
    the verdicts.

    :param onpolicy: tidy results of the on-policy sweep
    :param factors: tidy results of the factor sweeps
    :param out: the report's folder
    :param gamma: the runs' discount factor, for the flat value -1/(1-γ) the text names
    :param changes: what each factor sweep changed (see :func:`changes_markdown`); ``None``: not stated
    :param base: the name of the on-policy runs' settings (the thesis's, or deepq's in the deepq profile)
    :param labels: the factor of each factor sweep
    :return: the section
    """
    frame = factor_frame(onpolicy, factors, base, labels)
    hypotheses = frame["factor"].isin([base, *(labels[name] for name in HYPOTHESES)])
    dbrm_only = ~hypotheses | (frame["factor"] == base)
    factors_figure(frame[dbrm_only], out / "factors.png")
    markdown = []
    if hypotheses.any() and set(frame.loc[hypotheses, "factor"]) != {base}:
        factors_figure(frame[hypotheses], out / "factors_hypotheses.png", "Hypotheses H1 to H3 (beyond the thesis)")
        markdown.append("![Hypotheses H1 to H3](factors_hypotheses.png)\n")
    envs = sorted(frame["env"].unique())
    stated = ", ".join(f"{env} {margins.margin(env):.3g}" for env in envs if env in margins.ENVS)
    markdown.append(
        f"Beyond the thesis. The {base} are the on-policy experiment's runs (DBRM's with β = 1); each factor\n"
        "changes one thing on top of them"
        + (
            f" (from the specs that ran; a value without an arrow is set where the {base} keep the\n"
            "algorithm's default):\n\n" + changes_markdown(changes, labels)
            if changes
            else ".\n"
        )
        + "\n*level with*: not worse than the Q-learning arm by more than a margin of "
        + f"{margins.PRIMARY_FRACTION:.0%} of the env's span from random play to the best known return"
        + (f" ({stated})" if stated else "")
        + f",\nH1 to H3 against the Q-learning arm of the same factor, β and {labels['factors_timeouts']} against the"
        f" Q-learning arm at the\n{base}; *improves*: the final return is higher than at the {base}.\n"
        "*terminated training episodes*: episodes that ended by termination, not the time limit, during training\n"
        f"(the successes: the only transitions that anchor Q below the flat -1/(1-γ) = {-1 / (1 - gamma):.4g});\n"
        "*q0*: mean max_a Q(s0, a) of the final model over 10 initial states, *mc0*: the discounted return its\n"
        "ε = 0.02 policy then collects in the training episodes' env (a calibrated Q has q0 ≈ mc0); *action gap*: mean\n"
        "over the final replay buffer of the largest minus the second largest Q(s, a).\n"
    )
    for env in envs:
        markdown += [f"\n**{env}**\n", diagnostics_table(frame[frame["env"] == env], ("factor", "algorithm"))]
    return Section(TITLES["factors"], "factors.png", "\n".join(markdown), list(factor_claims(frame)))
