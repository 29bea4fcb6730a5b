"""
The numbers the README and ``docs/`` quote from ``results/``, made from the committed results.

Each quoted block of a Markdown file lies between ``<!-- quoted:NAME:start -->`` and ``<!-- quoted:NAME:end -->``;
:data:`BLOCKS` maps each NAME to the function that makes it from the committed files (the thesis report's
``claims.csv`` and ``results.csv``, ``bias_terms.csv``, ``drift.csv``, ``factors_head_ablation.csv``; the defaults
study's ``summary.csv``; ``random_play.csv`` through :mod:`~sb3_dbrm.reports.margins`).

``python -m sb3_dbrm.reports.quoted [--write]`` prints every block of every file (``--write`` puts them in place);
``tests/test_quoted.py`` fails when a file's block is not what the committed results give.
"""

import argparse
import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_dbrm.reports import defaults as rule
from sb3_dbrm.reports import margins
from sb3_dbrm.reports.sections import BREAKDOWN, TITLES, final_rows
from sb3_dbrm.reports.stats import mean_ci

THESIS = Path("results/thesis")
DEFAULTS = Path("results/defaults")
DEFAULTS2 = Path("results/defaults2")
FILES = (
    Path("README.md"),
    Path("docs/results/thesis.md"),
    Path("docs/modules/dbrm.md"),
    Path("docs/modules/pnorm_dbrm.md"),
)
ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
ARMS = {"dqn": "DQN", "dbrm": "DBRM", "dsbrm": "DSBRM"}
BLOCK = re.compile(r"<!-- quoted:(?P<name>[\w-]+):start -->\n(?P<body>.*?)<!-- quoted:(?P=name):end -->", re.DOTALL)


def _interval(values: np.ndarray, digits: str = ".1f") -> str:
    """A mean [95% bootstrap CI], or "x on every seed" when every value is the same."""
    values = values[~np.isnan(values)]
    if len(values) and np.ptp(values) == 0:
        return f"{values[0]:g} on every seed"
    interval = mean_ci(values)
    return f"{interval.mean:{digits}} [{interval.low:{digits}}, {interval.high:{digits}}]"


def _group_text(name: str, mean: float, low: float, high: float, digits: str) -> str:
    if np.isnan(low):
        return f"{name} {mean:{digits}}"
    if low == high == mean:
        return f"{name} {mean:g} on every seed"
    return f"{name} {mean:{digits}} [{low:{digits}}, {high:{digits}}]"


def _p(value: float) -> str:
    return f"{value:.2g}"


def _evidence(row: pd.Series, parts: pd.DataFrame) -> str:
    if len(parts):
        return "; ".join(f"{part.part}: {part.label}" for part in parts.itertuples())
    groups = json.loads(row["groups"]) if isinstance(row["groups"], str) else []
    if not groups:
        return "exact computation (tabular, no seeds)"
    digits = ".3g" if "log10" in str(row["test"]) else ".1f"
    text = ", ".join(_group_text(str(name), float(mean), float(low), float(high), digits) for name, mean, low, high in groups)
    return (
        f"{text}; claim test p = {_p(row['p_claim'])} (Holm {_p(row['p_claim_holm'])}), "
        f"refutation p = {_p(row['p_refutation'])} (Holm {_p(row['p_refutation_holm'])})"
    )


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def claims_table(frame: pd.DataFrame, with_parts: bool = False) -> str:
    """
    Markdown of some claims' verdicts: claim, family, test, verdict, evidence (the groups' means [95% CI] and the
    tests' p-values, raw and Holm-adjusted; for a claim of several parts, each part's verdict).

    :param frame: rows of ``claims.csv``
    :param with_parts: a row per part too
    :return: the table
    """
    lines = ["| claim | family | test | verdict | evidence |", "|---|---|---|---|---|"]
    for claim, rows in frame.groupby("claim", sort=False):
        row, parts = rows[rows["part"].isna()].iloc[0], rows[rows["part"].notna()]
        family = row["family"] if isinstance(row["family"], str) else "— (exact)"
        test = row["test"] if isinstance(row["test"], str) else "exact"
        cells = [claim, family, test, f"**{row['label']}**", _evidence(row, parts)]
        lines.append("| " + " | ".join(_cell(cell) for cell in cells) + " |")
        if with_parts:
            for part in parts.itertuples():
                part_row = pd.Series(part._asdict())
                cells = [f"↳ {part.part}", part.family, part.test, f"**{part.label}**", _evidence(part_row, parts.iloc[:0])]
                lines.append("| " + " | ".join(_cell(cell) for cell in cells) + " |")
    return "\n".join(lines) + "\n"


def _claims() -> pd.DataFrame:
    return pd.read_csv(THESIS / "claims.csv")


def _results() -> pd.DataFrame:
    return pd.read_csv(THESIS / "results.csv")


def readme_claims() -> str:
    """The README's table: the thesis's claims and ours, one row each."""
    frame = _claims()
    return claims_table(frame[frame["family"].fillna("thesis").isin(["thesis", "ours"])])


def section_claims(key: str) -> Callable[[], str]:
    """The claims of one section of the report (a key of :data:`~sb3_dbrm.reports.sections.TITLES`), with parts."""

    def make() -> str:
        frame = _claims()
        return claims_table(frame[frame["section"] == TITLES[key]], with_parts=True)

    return make


def _onpolicy_of_seeds(finals: pd.DataFrame, seeds: set[int]) -> pd.DataFrame:
    """The rows of every sweep but the on-policy one, and the on-policy rows of ``seeds`` (a table's other runs')."""
    return finals[(finals["sweep"] != "onpolicy") | finals["seed"].isin(seeds)]


def offline_table() -> str:
    """Off-policy and on-policy final returns per env and arm, and the off-policy DBRM's q0 / mc0."""
    finals = final_rows(_results())
    finals = _onpolicy_of_seeds(finals, set(finals[finals["sweep"] == "offline"]["seed"]))
    lines = [
        "| env | DQN off-policy | DBRM off-policy | DQN on-policy | DBRM on-policy | DBRM off-policy q0 / mc0 |",
        "|---|---|---|---|---|---|",
    ]
    for env in ENVS:
        cells = []
        for sweep in ("offline", "onpolicy"):
            for algo in ("dqn", "dbrm"):
                rows = finals[(finals["sweep"] == sweep) & (finals["env"] == env) & (finals["algo"] == algo)]
                cells.append(_interval(rows["mc_return"].to_numpy(dtype=float)))
        off = finals[(finals["sweep"] == "offline") & (finals["env"] == env) & (finals["algo"] == "dbrm")]
        cells.append(f"{off['q0'].mean():+.1f} / {off['mc0'].mean():.1f}")
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def pnorm_table() -> str:
    """The p-norm study's final returns per env and p, with the mean Q at the initial states (q0)."""
    finals = final_rows(_results())
    finals = finals[finals["sweep"] == "pnorm_offline"]
    ps = sorted(finals["p"].unique())
    lines = ["| env | " + " | ".join(f"p = {p:g}" for p in ps) + " |", "|---|" + "---|" * len(ps)]
    for env in ENVS:
        cells = []
        for p in ps:
            rows = finals[(finals["env"] == env) & (finals["p"] == p)]
            cells.append(f"{_interval(rows['mc_return'].to_numpy(dtype=float))} (q0 {rows['q0'].mean():.1f})")
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def noise_table() -> str:
    """
    The noise sweep per env and arm: the final return at each noise level, the drop (lowest minus highest level,
    paired by seed, where the arm learns at the lowest), and the bias term of the final models at the highest level.
    """
    results = _results()
    finals = final_rows(results[results["sweep"].isin(["mountaincar_noise", "noise_envs"])])
    bias = pd.read_csv(THESIS / "bias_terms.csv")
    finals = finals.merge(bias, on=["sweep", "run_id"], how="left")
    levels = sorted(finals["noise_level"].unique())
    low, high = levels[0], levels[-1]
    lines = [
        "| env | arm | " + " | ".join(f"noise {level:g}" for level in levels) + f" | drop | bias term at {high:g} |",
        "|---|---|" + "---|" * len(levels) + "---:|---:|",
    ]
    for env in ENVS:
        for algo, name in ARMS.items():
            rows = finals[(finals["env"] == env) & (finals["algo"] == algo)]
            by_level = rows.pivot_table(index="seed", columns="noise_level", values="mc_return")
            cells = [_interval(by_level[level].to_numpy(dtype=float)) for level in levels]
            learns = by_level[low].mean() > BREAKDOWN[env]
            drop = f"{(by_level[low] - by_level[high]).mean():.1f}" if learns else "—"
            term = rows.loc[rows["noise_level"] == high, "bias_term"].mean()
            lines.append(f"| {env} | {name} | " + " | ".join(cells) + f" | {drop} | {term:.2g} |")
    return "\n".join(lines) + "\n"


# the head ablation's variants (factors_head_ablation.yml), as the docs name them
HEAD_VARIANTS = {
    "dueling=True head_net_arch=[] head_activation_fn=relu head_init=glorot": "the dueling split alone (no 256 layer)",
    "dueling=False head_net_arch=[256] head_activation_fn=relu head_init=glorot": "the 256-unit ReLU layer alone",
    "dueling=True head_net_arch=[256] head_activation_fn=relu head_init=torch": "the full head with PyTorch's init",
    "dueling=True head_net_arch=[256] head_activation_fn=tanh head_init=glorot": "the full head with tanh for ReLU",
    "dueling=False head_net_arch=[] head_activation_fn=relu head_init=glorot": "no head, the output layer glorot",
}
FACTOR_ROWS: tuple[tuple[str, str, dict[str, float]], ...] = (
    ("thesis settings", "onpolicy", {}),
    ("H1: training episodes capped at 1 000", "factors_time_limit", {}),
    ("H2: ε 1.0 → 0.02 over the first 10%", "factors_exploration", {}),
    ("H3: deepq's head (dueling, 256 ReLU, glorot), Double DQN", "factors_deepq_head", {}),
    ("β = 0 (semi-gradient)", "factors_residual_weight", {"residual_weight": 0.0}),
    ("β = 0.25", "factors_residual_weight", {"residual_weight": 0.25}),
    ("β = 0.5", "factors_residual_weight", {"residual_weight": 0.5}),
    ("β = 0.75", "factors_residual_weight", {"residual_weight": 0.75}),
    ("timeouts stored as terminal", "factors_timeouts", {}),
)


def _factor_cells(dbrm: pd.DataFrame, q_arm: str) -> str:
    returns = _interval(dbrm["mc_return"].to_numpy(dtype=float))
    return (
        f"{returns} | {q_arm} | {dbrm['terminations'].mean():.3g} | {dbrm['q0'].mean():.1f} / {dbrm['mc0'].mean():.1f} | "
        f"{dbrm['action_gap'].mean():.2g} |"
    )


def factor_table(env: str = "Acrobot-v1") -> str:
    """
    The factor study on one env: per variant, DBRM's final return, the Q-learning arm's (where the variant has one),
    DBRM's terminated training episodes per seed (mean), q0 / mc0 and action gap; then the head ablation's variants.

    :param env: the env
    :return: the table
    """
    finals = final_rows(_results())
    finals = finals[finals["env"] == env]
    finals = _onpolicy_of_seeds(finals, set(finals[finals["sweep"].str.startswith("factors_")]["seed"]))
    lines = [
        "| variant (one change on the thesis settings) | DBRM | Q-learning arm | DBRM terminated | DBRM q0 / mc0 |"
        " DBRM action gap |",
        "|---|---|---|---:|---|---:|",
    ]
    for name, sweep, where in FACTOR_ROWS:
        rows = finals[finals["sweep"] == sweep]
        for key, value in where.items():
            rows = rows[rows[key] == value]
        q_rows = rows[rows["algo"].isin(["dqn", "double_dqn"])]
        q_arm = ""
        if len(q_rows):
            q_name = "Double DQN" if (q_rows["algo"] == "double_dqn").any() else "DQN"
            q_arm = f"{q_name} {_interval(q_rows['mc_return'].to_numpy(dtype=float))}"
        lines.append(f"| {name} | " + _factor_cells(rows[rows["algo"] == "dbrm"], q_arm))
    ablation = pd.read_csv(THESIS / "factors_head_ablation.csv")
    ablation = ablation[ablation["env"] == env]
    for variant, name in HEAD_VARIANTS.items():
        rows = ablation[ablation["variant"] == variant]
        lines.append(f"| H3 taken apart: {name} | " + _factor_cells(rows, ""))
    return "\n".join(lines) + "\n"


def drift_line() -> str:
    """The mean \\|δ\\| of each kind over seeds [95% CI] (each seed's mean over its restarts and steps)."""
    drift = pd.read_csv(THESIS / "drift.csv")
    per_seed = drift.assign(size=drift["delta"].abs()).groupby(["seed", "kind"])["size"].mean().unstack()
    parts = [f"δ({kind}) {_interval(per_seed[kind].to_numpy(dtype=float), '.2f')}" for kind in per_seed.columns]
    return f"mean |δ| over the {len(per_seed)} seeds [95% CI]: " + ", ".join(parts) + "\n"


def defaults_summary() -> str:
    """The README's paragraph on the headline example, from the defaults study's two stages and the spans."""
    stage1 = pd.read_csv(DEFAULTS / "summary.csv")
    stage2 = pd.read_csv(DEFAULTS2 / "summary.csv")
    confirm = pd.read_csv(DEFAULTS2 / "confirm.csv")

    def cell(summary: pd.DataFrame, candidate: str, env: str) -> pd.Series:
        return summary[(summary["candidate"] == candidate) & (summary["algo"] == "dbrm") & (summary["env"] == env)].iloc[0]

    thesis, control = cell(stage1, "thesis", "Acrobot-v1"), cell(stage2, "dueling_explore", "Acrobot-v1")
    winner = cell(stage2, "de_batch128", "Acrobot-v1")
    held_out = confirm[(confirm["settings"] == "de_batch128") & (confirm["env"] == "Acrobot-v1")]
    learned = int((held_out["score"] >= rule.LEARNED["Acrobot-v1"]).sum())
    met = learned >= rule.MIN_ACROBOT_LEARNED * len(held_out) and len(held_out) == 10  # docs/defaults.md, stage 2
    lines = [
        f"**The headline example {'learns' if met else 'does not learn reliably yet'}.** "
        '`DBRM("MlpPolicy", "Acrobot-v1").learn(100_000)` at the thesis\'s',
        f"settings (`**THESIS_HYPERPARAMS`, the earlier defaults) learns Acrobot on {thesis.learned} of {thesis.n} seeds. "
        "A pre-registered",
        "[defaults study](docs/defaults.md) in two stages ([stage 1](results/defaults/REPORT.md), "
        "[stage 2](results/defaults2/REPORT.md)) chose,",
        "still DBRM (`residual_weight` 1), a dueling Q-head, deepq's ε schedule and minibatches of 128: "
        f"{winner.learned} of {winner.n} seeds",
        f"learn (without the larger batch {control.learned} of {control.n}). On the {len(held_out)} held-out seeds of "
        f"the table, with this class, {learned} learned",
        f"({'the bar is 9 of 10' if met else 'below the bar of 9 of 10'}; random play scores "
        f"{margins.RANDOM_PLAY['Acrobot-v1']:.1f}, the best rl-zoo3 agent "
        f"{margins.BEST_KNOWN['Acrobot-v1'].value:.1f}:",
        "[Statistics](docs/statistics.md)), so "
        + (
            "these are the class defaults, which `make quickstart` runs."
            if met
            else "by the study's rule they are not the defaults."
        ),
    ]
    return "\n".join(lines) + "\n"


BLOCKS: dict[str, Callable[[], str]] = {
    "thesis-claims": readme_claims,
    "defaults-summary": defaults_summary,
    **{f"claims-{key}": section_claims(key) for key in TITLES},
    "offline-table": offline_table,
    "pnorm-table": pnorm_table,
    "noise-table": noise_table,
    "factor-table": factor_table,
    "drift-line": drift_line,
}


def blocks_of(text: str) -> dict[str, str]:
    """
    The quoted blocks of a Markdown text.

    :param text: the file's text
    :return: each block's name and its text
    """
    return {match["name"]: match["body"] for match in BLOCK.finditer(text)}


def refresh(text: str) -> str:
    """
    A Markdown text with every quoted block made again.

    :param text: the file's text
    :return: the text with fresh blocks
    """

    def fresh(match: re.Match[str]) -> str:
        name = match["name"]
        return f"<!-- quoted:{name}:start -->\n{BLOCKS[name]()}<!-- quoted:{name}:end -->"

    return BLOCK.sub(fresh, text)


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm.reports.quoted", description=__doc__)
    parser.add_argument("--write", action="store_true", help="put the blocks in place")
    args = parser.parse_args(argv)
    for path in FILES:
        text = path.read_text()
        for name in blocks_of(text):
            print(f"{path}: {name}")
        if args.write:
            path.write_text(refresh(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
