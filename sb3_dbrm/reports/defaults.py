"""
The defaults study's score and rule (``docs/defaults.md``, written before the runs): which candidate set of
hyperparameters becomes DBRM's defaults.

A run's score is its final greedy return; a run has *learned* when its score reaches :data:`LEARNED`; a candidate's
*normalized score* on an env is ``(IQM - random) / (threshold - random)``. :func:`choose` applies the rule.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from sb3_dbrm.reports.stats import iqm_ci

ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
# the budget a user tries first (rl-zoo3's tuned-DQN budgets)
BUDGETS = {"CartPole-v1": 50_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000}
# a run has learned when its score reaches this (CartPole: gymnasium's threshold; Acrobot: issue 25's bar)
LEARNED = {"CartPole-v1": 475.0, "Acrobot-v1": -150.0, "MountainCar-v0": -150.0}
# random play and gymnasium's reward thresholds: the ends of the normalized score
RANDOM = {"CartPole-v1": 22.0, "Acrobot-v1": -500.0, "MountainCar-v0": -200.0}
THRESHOLD = {"CartPole-v1": 475.0, "Acrobot-v1": -100.0, "MountainCar-v0": -110.0}
# the candidates, in the order of the rule's tie-break (fewer changes from the thesis settings first)
CANDIDATES = ("thesis", "dueling", "dueling_explore")
BASELINE = "thesis"
# rule 1: at least this many of the Acrobot runs learned, out of the candidate's runs there
MIN_ACROBOT_LEARNED = 0.9
# rule 1: CartPole's IQM no lower than the thesis candidate's minus this fraction of CartPole's span
CARTPOLE_MARGIN = 0.05
# rule 2: normalized scores this close are a tie, broken by the candidates' order
TIE = 0.05


def cartpole_margin() -> float:
    """Rule 1's CartPole margin in return: 5% of the span between random play and the threshold (22.65)."""
    return CARTPOLE_MARGIN * (THRESHOLD["CartPole-v1"] - RANDOM["CartPole-v1"])


def summarize(scores: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """
    Per candidate, algorithm and env: n, the IQM of the scores with its 95% stratified-bootstrap CI, the mean,
    the runs that learned and the normalized score.

    :param scores: one row per run, columns ``candidate``, ``algo``, ``env``, ``seed``, ``score``
    :param seed: seed of the bootstrap
    :return: one row per (candidate, algo, env)
    """
    rows = []
    for (candidate, algo, env), group in scores.groupby(["candidate", "algo", "env"], sort=False):
        values = group["score"].to_numpy(dtype=float)
        estimate = iqm_ci(values, seed=seed)
        span = THRESHOLD[env] - RANDOM[env]
        rows.append(
            dict(
                candidate=candidate,
                algo=algo,
                env=env,
                n=len(values),
                iqm=estimate.value,
                iqm_low=estimate.low,
                iqm_high=estimate.high,
                mean=float(values.mean()),
                learned=int((values >= LEARNED[env]).sum()),
                normalized=(estimate.value - RANDOM[env]) / span,
            )
        )
    return pd.DataFrame(rows)


@dataclass(frozen=True)
class Choice:
    """
    What the rule decided for one algorithm.

    :param algo: the algorithm
    :param winner: the chosen candidate
    :param admissible: per candidate, whether it passes rule 1
    :param mean_normalized: per candidate, its mean normalized score over the envs
    :param met_bar: whether the winner is admissible (rule 3 applies when not)
    :param reasons: per candidate, why it is or is not admissible
    """

    algo: str
    winner: str
    admissible: dict[str, bool]
    mean_normalized: dict[str, float]
    met_bar: bool
    reasons: dict[str, str]


def _cell(summary: pd.DataFrame, candidate: str, algo: str, env: str) -> pd.Series:
    cell = summary[(summary["candidate"] == candidate) & (summary["algo"] == algo) & (summary["env"] == env)]
    if len(cell) != 1:
        raise ValueError(f"the summary has {len(cell)} rows for {candidate}, {algo}, {env}: expected one")
    return cell.iloc[0]


def choose(summary: pd.DataFrame, algo: str = "dbrm", candidates: tuple[str, ...] = CANDIDATES) -> Choice:
    """
    The rule of ``docs/defaults.md``: rule 1 (admissible: Acrobot learned on at least 90% of the runs, CartPole's
    IQM not below the thesis candidate's minus :func:`cartpole_margin`), rule 2 (the highest mean normalized score
    over the envs; within :data:`TIE`, the earlier candidate), rule 3 (none admissible: the most Acrobot runs learned,
    ties by rule 2).

    :param summary: :func:`summarize`'s table
    :param algo: the algorithm whose rows are compared
    :param candidates: the candidates present for that algorithm, in the tie-break order
    :return: the decision
    """
    baseline_cartpole = _cell(summary, BASELINE, algo, "CartPole-v1")["iqm"]
    admissible, reasons, mean_normalized, acrobot = {}, {}, {}, {}
    for candidate in candidates:
        cells = {env: _cell(summary, candidate, algo, env) for env in ENVS}
        mean_normalized[candidate] = float(np.mean([cells[env]["normalized"] for env in ENVS]))
        learned, n = int(cells["Acrobot-v1"]["learned"]), int(cells["Acrobot-v1"]["n"])
        acrobot[candidate] = learned / n
        cartpole_ok = cells["CartPole-v1"]["iqm"] >= baseline_cartpole - cartpole_margin()
        acrobot_ok = learned >= MIN_ACROBOT_LEARNED * n
        admissible[candidate] = bool(acrobot_ok and cartpole_ok)
        reasons[candidate] = (
            f"Acrobot {learned} of {n} learned ({'passes' if acrobot_ok else 'fails'} the 90% bar); CartPole IQM "
            f"{cells['CartPole-v1']['iqm']:.1f} against the thesis candidate's {baseline_cartpole:.1f} - "
            f"{cartpole_margin():.1f} ({'passes' if cartpole_ok else 'fails'})"
        )
    pool = [candidate for candidate in candidates if admissible[candidate]]
    met_bar = bool(pool)
    if not pool:  # rule 3: the most Acrobot learners, then rule 2 among them
        best = max(acrobot.values())
        pool = [candidate for candidate in candidates if acrobot[candidate] == best]
    top = max(mean_normalized[candidate] for candidate in pool)
    winner = next(candidate for candidate in pool if mean_normalized[candidate] >= top - TIE)
    return Choice(algo, winner, admissible, mean_normalized, met_bar, reasons)


# stage 2 (docs/defaults.md): the candidates in the tie-break order, each a change to stage 1's winner
STAGE2_CANDIDATES: dict[str, dict[str, object]] = {
    "dueling_explore": {},
    "de_batch128": {"batch_size": 128},
    "de_huber": {"loss": "huber"},
    "de_batch128_huber": {"batch_size": 128, "loss": "huber"},
}


# stage 2's runs per candidate and env (docs/defaults.md)
STAGE2_SEEDS = {"CartPole-v1": 10, "Acrobot-v1": 20}


def choose_stage2(summary: pd.DataFrame, thesis_cartpole_iqm: float, algo: str = "dbrm") -> Choice:
    """
    Stage 2's rule (``docs/defaults.md``): admissible when at least 90% of the Acrobot runs learned (18 of 20) and the
    CartPole IQM is no lower than stage 1's ``thesis`` candidate's minus :func:`cartpole_margin`; the admissible
    candidate with the most Acrobot runs learned wins, a tie going to the earlier one in
    :data:`STAGE2_CANDIDATES`. ``met_bar`` is ``False`` when none is admissible (the defaults stay the thesis's).

    :param summary: :func:`summarize`'s table of stage 2's runs (CartPole-v1 and Acrobot-v1)
    :param thesis_cartpole_iqm: stage 1's ``thesis`` candidate's CartPole-v1 IQM (its ``summary.csv``)
    :param algo: the algorithm whose rows are compared
    :return: the decision (``mean_normalized`` over CartPole-v1 and Acrobot-v1, for the report)
    """
    admissible, reasons, mean_normalized, learned_of = {}, {}, {}, {}
    for candidate in STAGE2_CANDIDATES:
        cells = {env: _cell(summary, candidate, algo, env) for env in STAGE2_SEEDS}
        for env, cell in cells.items():  # the rule's "18 of 20" is of the planned runs, every one of them
            if int(cell["n"]) != STAGE2_SEEDS[env]:
                raise ValueError(f"{candidate} on {env}: {cell['n']} runs, the rule is for {STAGE2_SEEDS[env]}")
        mean_normalized[candidate] = float(np.mean([cell["normalized"] for cell in cells.values()]))
        learned, n = int(cells["Acrobot-v1"]["learned"]), int(cells["Acrobot-v1"]["n"])
        learned_of[candidate] = learned
        cartpole = float(cells["CartPole-v1"]["iqm"])
        acrobot_ok = learned >= MIN_ACROBOT_LEARNED * n
        cartpole_ok = cartpole >= thesis_cartpole_iqm - cartpole_margin()
        admissible[candidate] = bool(acrobot_ok and cartpole_ok)
        reasons[candidate] = (
            f"Acrobot {learned} of {n} learned ({'passes' if acrobot_ok else 'fails'} the 90% bar); CartPole IQM "
            f"{cartpole:.1f} against the thesis candidate's {thesis_cartpole_iqm:.1f} - {cartpole_margin():.1f} "
            f"({'passes' if cartpole_ok else 'fails'})"
        )
    pool = [candidate for candidate in STAGE2_CANDIDATES if admissible[candidate]]
    if not pool:
        best = max(learned_of.values())
        winner = next(candidate for candidate in STAGE2_CANDIDATES if learned_of[candidate] == best)
        return Choice(algo, winner, admissible, mean_normalized, False, reasons)
    best = max(learned_of[candidate] for candidate in pool)
    winner = next(candidate for candidate in pool if learned_of[candidate] == best)
    return Choice(algo, winner, admissible, mean_normalized, True, reasons)


def takes_winner(summary: pd.DataFrame, algo: str, winner: str, envs: tuple[str, ...] = ENVS) -> tuple[bool, str]:
    """
    Rule 5: PNormDBRM or DSBRM takes the DBRM winner's settings when, on its own rows, their mean normalized score is
    at least the thesis row's and their CartPole IQM passes rule 1's test.

    :param summary: :func:`summarize`'s table
    :param algo: ``"pnorm_dbrm"`` or ``"dsbrm"``
    :param winner: the DBRM winner
    :param envs: the envs of the mean normalized score (stage 2b: CartPole-v1 and Acrobot-v1)
    :return: whether it does, and why
    """
    if winner == BASELINE:
        return False, "the DBRM winner is the thesis settings"
    score = {c: float(np.mean([_cell(summary, c, algo, env)["normalized"] for env in envs])) for c in (BASELINE, winner)}
    cartpole = {c: float(_cell(summary, c, algo, "CartPole-v1")["iqm"]) for c in (BASELINE, winner)}
    better = score[winner] >= score[BASELINE]
    cartpole_ok = cartpole[winner] >= cartpole[BASELINE] - cartpole_margin()
    why = (
        f"mean normalized {score[winner]:.3f} against the thesis row's {score[BASELINE]:.3f}; CartPole IQM "
        f"{cartpole[winner]:.1f} against {cartpole[BASELINE]:.1f} - {cartpole_margin():.1f}"
    )
    return bool(better and cartpole_ok), why


def confirm_lines(confirm_frame: pd.DataFrame) -> list[str]:
    """
    The confirmation table (rule 4): per settings and env, the held-out seeds' scores (in seed order, the seeds named in
    the header from the data) and the median training time of a run.
    """
    seeds = sorted(confirm_frame["seed"].unique())
    contiguous = seeds == list(range(seeds[0], seeds[-1] + 1)) if seeds else False
    listed = f"{seeds[0]} to {seeds[-1]}" if contiguous and len(seeds) > 2 else ", ".join(map(str, seeds))
    lines = [
        f"| settings | env (steps) | n | IQM [95% CI] | mean | learned | each seed ({listed}) | train s / run (median) |",
        "|---|---|---:|---|---:|---:|---|---:|",
    ]
    for (settings, env), group in confirm_frame.groupby(["settings", "env"], sort=False):
        group = group.sort_values("seed")
        estimate = iqm_ci(group["score"].to_numpy(dtype=float))
        learned = int((group["score"] >= LEARNED[env]).sum())
        # "defaults" rows were run at the class defaults of their day: the study's winner, `dueling_explore`; stage 2's
        # rows are named by their candidate
        name = {"defaults": "`dueling_explore` (`**DUELING_EXPLORE_HYPERPARAMS`)", "thesis": "thesis"}.get(
            settings, f"`{settings}`"
        )
        scores = ", ".join(f"{value:.0f}" for value in group["score"])
        lines.append(
            f"| {name} | {env} ({BUDGETS[env] // 1000}k) | {len(group)} | {estimate.value:.1f} "
            f"[{estimate.low:.1f}, {estimate.high:.1f}] | {group['score'].mean():.1f} | {learned}/{len(group)} | "
            f"{scores} | {group['train_seconds'].median():.0f} |"
        )
    return lines
