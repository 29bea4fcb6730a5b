"""
The thesis's claims, each judged from the data by a stated rule, never by hand.

A claim compares one value per run (seed) of two groups (:func:`greater`, :func:`not_worse`), or of one group
against a bound (:func:`below`). Each is decided by two methods made for few-run comparisons (see
:mod:`sb3_dbrm.reports.stats` and ``docs/statistics.md``), at level ``ALPHA = 0.05``:

- a two-sided permutation test on the difference of means, exact when the splits of the pooled runs are few
  (one group against a bound: the sign-flip test on ``values - bound``);
- the 95% stratified-bootstrap CI of the difference of interquartile means (IQMs; one group: of its IQM).

Rules, with ``Δ = mean(a) - mean(b)``, ``p`` the test's p-value and ``[lo, hi]`` the IQM-difference CI:

- :func:`greater` ("a is larger than b"): **reproduced** when ``p < 0.05``, ``Δ > 0`` and ``lo > 0``;
  **not reproduced** when ``p < 0.05``, ``Δ < 0`` and ``hi < 0`` (significantly the other way); else
  **inconclusive**.
- :func:`not_worse` ("a is as good as b", a non-inferiority claim with a margin ``m``): the same rule about
  ``-m`` instead of 0, the test of H0: ``Δ = -m`` run on ``a + m`` against ``b``. **Reproduced** when
  ``p < 0.05``, ``Δ > -m`` and ``lo > -m`` (non-inferiority shown), **not reproduced** when ``p < 0.05``,
  ``Δ < -m`` and ``hi < -m`` (inferiority by more than the margin shown), else inconclusive.
- :func:`below` ("the values are below t"): **reproduced** when ``p < 0.05``, ``mean < t`` and the IQM's CI lies
  below ``t``; **not reproduced** when ``p < 0.05``, ``mean > t`` and the IQM's CI lies above ``t``.

A significant two-sided test read in one direction is a one-sided test at 2.5%, the level of a non-inferiority
trial's two-sided 95% CI. Both methods must agree, so that neither the mean of a few outlying runs nor a
median-like statistic alone decides.

The minimum number of runs: a claim is **reproduced** or **not reproduced** only when every group has at least
``min_n`` runs (default :data:`MIN_SEEDS`, the thesis profile's 10 seeds per group); below it the verdict is
**underpowered**, whatever the data say (the evidence still shows them). With 3 runs per group the exact
permutation test cannot reach ``p < 0.05`` at all (its smallest two-sided p-value is 2 / C(6, 3) = 0.1).

:func:`all_of` (a claim made of parts): **not reproduced** when any part is not reproduced (a decided refutation
of one part refutes the whole, whatever the others); else **reproduced** when every part is reproduced; else
**underpowered** when any part is underpowered (more runs could decide it); else **inconclusive**. No parts:
inconclusive.
"""

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from sb3_dbrm.reports.stats import (
    Estimate,
    PermutationResult,
    iqm,
    iqm_ci,
    iqm_difference_ci,
    mean_ci,
    permutation_test,
    probability_of_improvement_ci,
    sign_flip_test,
)

# A group's final returns: a list, or a column of a DataFrame as an array
Values = Sequence[float] | np.ndarray

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive"
UNDERPOWERED = "underpowered"
# The fewest runs per group that may decide a claim: the thesis profile's seeds per group
MIN_SEEDS = 10
ALPHA = 0.05


@dataclass(frozen=True)
class Verdict:
    """
    A claim, the rule that judges it, the verdict and the figures behind it.

    :param claim: the claim's text
    :param rule: the rule: its test, its CI, the minimum runs per group
    :param verdict: one of the module's verdict constants
    :param evidence: the figures: n per group, means, IQMs, effect sizes, p-value and CIs
    :param test: the test's short name ("" for a verdict not made by a test)
    :param n: runs per group, in the order of the groups
    :param p_value: the test's two-sided p-value (NaN when none)
    """

    claim: str
    rule: str
    verdict: str
    evidence: str
    test: str = ""
    n: tuple[int, ...] = ()
    p_value: float = float("nan")


def _values(values: Values) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    return array[~np.isnan(array)]


def _number(value: float) -> str:
    return f"{value:.4g}"


def _group(name: str, values: np.ndarray, seed: int) -> str:
    interval = mean_ci(values, seed)
    if np.isnan(interval.low):
        mean = _number(interval.mean)
    else:
        mean = f"{_number(interval.mean)} [{_number(interval.low)}, {_number(interval.high)}]"
    return f"{name} mean {mean}, IQM {_number(iqm(values))}"


def _power(n: tuple[int, ...], min_n: int) -> str:
    sizes = ", ".join(map(str, n))
    if min(n) < min_n:
        return f"n = {sizes} (< {min_n} per group: underpowered)"
    return f"n = {sizes}"


def _decide(test: PermutationResult, effect: float, ci: Estimate, bound: float, above: bool) -> str:
    # The claim is "effect above bound" (above=True) or "below bound"; the test and the CI must agree
    if np.isnan(test.p_value) or np.isnan(ci.low) or test.p_value >= ALPHA:
        return INCONCLUSIVE
    over, under = effect > bound and ci.low > bound, effect < bound and ci.high < bound
    if over or under:
        return REPRODUCED if over == above else NOT_REPRODUCED
    return INCONCLUSIVE


def _two_groups(
    claim: str,
    a: Values,
    b: Values,
    names: tuple[str, str],
    bound: float,
    rule: str,
    seed: int,
    min_n: int,
) -> Verdict:
    x, y = _values(a), _values(b)
    n = (len(x), len(y))
    test = permutation_test(x, y, delta=bound, seed=seed)
    difference = iqm_difference_ci(x, y, seed)
    verdict = UNDERPOWERED if min(n) < min_n else _decide(test, test.statistic, difference, bound, above=True)
    evidence = (
        f"{_power(n, min_n)}; {_group(names[0], x, seed)}; {_group(names[1], y, seed)}; "
        f"difference of means {_number(test.statistic)}"
        + (f" (null: {_number(bound)})" if bound else "")
        + f", permutation test {test}; IQM difference {difference}; "
        f"P({names[0]} > {names[1]}) = {probability_of_improvement_ci(x, y, seed)}"
    )
    return Verdict(claim, rule, verdict, evidence, "permutation test + IQM CI", n, test.p_value)


def greater(
    claim: str,
    a: Values,
    b: Values,
    names: tuple[str, str],
    seed: int = 0,
    min_n: int = MIN_SEEDS,
) -> Verdict:
    """
    "a is larger than b": reproduced when the two-sided permutation test of the difference of means gives
    ``p < 0.05`` with mean(a) > mean(b) and the 95% stratified-bootstrap CI of IQM(a) - IQM(b) lies above 0;
    not reproduced when both show the other direction; inconclusive otherwise; underpowered when a group has
    fewer than ``min_n`` runs.

    :param claim: the claim's text
    :param a: one value per run (seed) of the group claimed larger
    :param b: one value per run of the other group
    :param names: display names of the two groups
    :param seed: seed of the bootstrap and of the random permutations
    :param min_n: the fewest runs per group that may decide the claim
    """
    rule = (
        f"permutation test of the difference of means (two-sided, p < {ALPHA:g}) and 95% stratified-bootstrap CI "
        f"of the IQM difference, both above 0; n ≥ {min_n} per group"
    )
    return _two_groups(claim, a, b, names, 0.0, rule, seed, min_n)


def not_worse(
    claim: str,
    a: Values,
    b: Values,
    margin: float,
    names: tuple[str, str],
    seed: int = 0,
    min_n: int = MIN_SEEDS,
    learns: float | None = None,
) -> Verdict:
    """
    "a is as good as b", a non-inferiority claim: reproduced when the two-sided permutation test of
    H0: mean(a) - mean(b) = ``-margin`` gives ``p < 0.05`` with the difference above ``-margin`` and the 95%
    stratified-bootstrap CI of IQM(a) - IQM(b) lies above ``-margin``; not reproduced when both show the difference
    below ``-margin``; inconclusive otherwise; underpowered when a group has fewer than ``min_n`` runs.

    With ``learns``, "as good as" a reference that does not learn says nothing: a verdict of reproduced needs the
    reference's mean above ``learns`` (the env's breakdown return), else it is inconclusive, and the evidence says
    why. "Not reproduced" stands either way (worse than a failing reference by more than the margin is worse).

    :param claim: the claim's text
    :param a: one value per run of the group claimed not worse
    :param b: one value per run of the reference group
    :param margin: the largest shortfall still counted as "as good" (in the values' unit)
    :param names: display names of the two groups
    :param seed: seed of the bootstrap and of the random permutations
    :param min_n: the fewest runs per group that may decide the claim
    :param learns: the mean return above which the reference ``b`` learns; ``None``: no such condition
    """
    rule = (
        f"non-inferiority, margin {margin:g}: permutation test of H0 difference of means = -{margin:g} (two-sided, "
        f"p < {ALPHA:g}) and 95% stratified-bootstrap CI of the IQM difference, both above -{margin:g}; "
        f"n ≥ {min_n} per group"
    )
    if learns is not None:
        rule += f"; and the reference learns (mean above {learns:g})"
    verdict = _two_groups(claim, a, b, names, -float(margin), rule, seed, min_n)
    reference = _values(b)
    if learns is not None and verdict.verdict == REPRODUCED and not reference.mean() > learns:
        why = f"; but {names[1]} does not learn (mean {_number(reference.mean())}, not above {learns:g})"
        return replace(verdict, verdict=INCONCLUSIVE, evidence=verdict.evidence + why)
    return verdict


def below(claim: str, values: Values, threshold: float, name: str, seed: int = 0, min_n: int = MIN_SEEDS) -> Verdict:
    """
    "values are below threshold": reproduced when the two-sided sign-flip permutation test of the mean against
    ``threshold`` gives ``p < 0.05`` with the mean below it and the 95% stratified-bootstrap CI of the IQM lies below
    it; not reproduced when both show the values above it; inconclusive otherwise; underpowered with fewer than
    ``min_n`` runs.

    :param claim: the claim's text
    :param values: one value per run
    :param threshold: the bound
    :param name: display name of the group
    :param seed: seed of the bootstrap and of the random sign flips
    :param min_n: the fewest runs that may decide the claim
    """
    x = _values(values)
    n = (len(x),)
    test = sign_flip_test(x, threshold, seed)
    interval = iqm_ci(x, seed)
    verdict = UNDERPOWERED if len(x) < min_n else _decide(test, float(x.mean()), interval, threshold, above=False)
    rule = (
        f"sign-flip permutation test of the mean against {threshold:g} (two-sided, p < {ALPHA:g}) and 95% "
        f"stratified-bootstrap CI of the IQM, both below {threshold:g}; n ≥ {min_n}"
    )
    evidence = (
        f"{_power(n, min_n)}; {_group(name, x, seed)}; mean - {threshold:g} = {_number(test.statistic)}, sign-flip test {test}"
    )
    return Verdict(claim, rule, verdict, evidence, "sign-flip test + IQM CI", n, test.p_value)


def all_of(claim: str, verdicts: Sequence[Verdict], rule: str) -> Verdict:
    """
    A claim made of parts: not reproduced when any part is not reproduced; reproduced when every part is;
    underpowered when any part is underpowered; inconclusive otherwise (and with no parts).

    :param claim: the claim's text
    :param verdicts: the parts
    :param rule: how the parts make the claim
    """
    outcomes = {verdict.verdict for verdict in verdicts}
    if NOT_REPRODUCED in outcomes:
        verdict = NOT_REPRODUCED
    elif outcomes == {REPRODUCED}:
        verdict = REPRODUCED
    elif UNDERPOWERED in outcomes:
        verdict = UNDERPOWERED
    else:
        verdict = INCONCLUSIVE
    evidence = "; ".join(f"{part.claim}: {part.verdict} ({part.evidence})" for part in verdicts)
    n = tuple(size for part in verdicts for size in part.n)
    return Verdict(claim, rule, verdict, evidence, "all of its parts", n)
