"""
The power rule of ``docs/statistics.md``: how many runs per group a claim needs, from a pilot's variance.

A claim's tests must have :data:`POWER` (80%) at the smallest effect that matters, its margin: each one-sided test
when the truth lies one margin from its null's bound (superiority: a true difference of one margin; non-inferiority
and equivalence: no true difference; below a bound: a margin below it), at the family's Bonferroni level
(:data:`~sb3_dbrm.reports.claims.ALPHA` over the family's one-sided tests; Holm's procedure rejects at least what
Bonferroni does). The t-test's power (``statsmodels.stats.power``) stands for the permutation tests' too. An
equivalence claim (two one-sided tests at the same level) gets its power when each one-sided test has
``1 - (1 - POWER) / 2`` (90%) at a true difference of 0 (then both reject together with at least 80%).

``python -m sb3_dbrm.reports.power doc [--csv results/thesis/power_plan.csv] [--write]`` prints the power table of
``docs/statistics.md`` from the plan (``--write`` puts it between the doc's markers, where
``tests/test_statistics_doc.py`` reads it back). The plan is the pilot's table, frozen on 2026-12-24: the ``power.csv``
the report (``python -m sb3_dbrm reproduce ... --report-only``) wrote from the ``thesis`` profile's 10 seeds per group.
Each report's ``power.csv`` is recomputed from its own runs; the plan's :func:`runs_to_plan` sized the runs after it.
"""

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd
from statsmodels.stats.power import TTestIndPower, TTestPower

POWER = 0.8
# the largest n searched: beyond it a claim "needs more than" this
N_SEARCH = 1_000_000

DOC = Path("docs/statistics.md")
POWER_START, POWER_END = "<!-- power-table:start -->\n", "<!-- power-table:end -->"
PLAN_CSV = Path("results/thesis/power_plan.csv")


def one_sided_power(effect_size: float, n: int, alpha: float, paired: bool) -> float:
    """
    The power of a one-sided t-test at a standardized effect.

    :param effect_size: the true distance from the null's bound over the standard deviation (of one run, or of a
        pair's difference when paired)
    :param n: runs per group (pairs when paired)
    :param alpha: the test's level
    :param paired: one sample of differences (``TTestPower``) instead of two independent groups (``TTestIndPower``)
    :return: the probability of rejecting
    """
    if paired:
        return float(TTestPower().power(effect_size=effect_size, nobs=n, alpha=alpha, alternative="larger"))
    return float(TTestIndPower().power(effect_size=effect_size, nobs1=n, alpha=alpha, ratio=1.0, alternative="larger"))


def required_n(sd: float, margin: float, alpha: float, paired: bool, equivalence: bool = False, power: float = POWER) -> float:
    """
    The fewest runs per group (pairs when paired) at which the claim's one-sided tests have ``power`` at ``margin``.

    :param sd: the pilot's standard deviation (pooled over two independent groups; of the differences when paired)
    :param margin: the smallest effect that matters
    :param alpha: each one-sided test's level
    :param paired: paired runs (or one group against a bound)
    :param equivalence: two one-sided tests that must both reject (equivalence): each gets ``1 - (1 - power) / 2``
    :param power: the target
    :return: the n (at least 2), ``inf`` when above :data:`N_SEARCH` or when the margin is 0
    """
    if sd == 0:
        return 2.0
    if margin <= 0 or not np.isfinite(sd):
        return math.inf
    target = 1 - (1 - power) / 2 if equivalence else power
    effect = margin / sd
    low, high = 1, 2  # power(low) < target <= power(high), by doubling then bisection (power rises with n)
    while one_sided_power(effect, high, alpha, paired) < target:
        low, high = high, 2 * high
        if high > N_SEARCH:
            return math.inf
    while high - low > 1:
        middle = (low + high) // 2
        low, high = (low, middle) if one_sided_power(effect, middle, alpha, paired) >= target else (middle, high)
    return float(high)


def runs_to_plan(n_required: float, cap: int) -> int:
    """
    The runs per group the power rule plans for a hypothesis: its n for 80% power, or its experiment's cap if less.

    :param n_required: the n for 80% power (:func:`required_n`; infinite when no n reaches it)
    :param cap: the experiment's cap
    :return: the runs to plan
    """
    return math.ceil(n_required) if n_required <= cap else int(cap)


def power_markdown(frame: pd.DataFrame) -> str:
    """
    Markdown of the power table: one row per tested hypothesis.

    :param frame: the table (``power.csv``, :func:`sb3_dbrm.reports.verdict_tables.power_frame`)
    :return: the table
    """
    lines = [
        "| family | claim | test | margin | pilot n | pilot SD | planning α | n for 80% power | cap | runs to plan |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in frame.itertuples(index=False):
        needed = "> 10⁶" if not np.isfinite(row.n_required) else f"{row.n_required:.0f}"
        plan = runs_to_plan(row.n_required, row.cap)
        plan_text = f"{plan}" if row.n_required <= row.cap else f"{plan} (underpowered at the cap)"
        claim = str(row.claim).replace("|", "\\|")
        lines.append(
            f"| {row.family} | {claim} | {row.test} | {row.margin:.3g} | {row.n:.0f} | {row.pilot_sd:.3g} | "
            f"{row.planning_alpha:.2g} | {needed} | {row.cap} | {plan_text} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    from sb3_dbrm.reports.margins import write_between

    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm.reports.power", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    doc = commands.add_parser("doc", help="the power table of docs/statistics.md")
    doc.add_argument("--csv", type=Path, default=PLAN_CSV)
    doc.add_argument("--write", action="store_true", help="put it between the doc's markers")
    args = parser.parse_args(argv)
    table = power_markdown(pd.read_csv(args.csv))
    print(table, end="")
    if args.write:
        write_between(DOC, POWER_START, POWER_END, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
