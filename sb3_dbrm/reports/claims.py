"""The thesis's claims, each judged from the data by a stated rule, never by hand."""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_dbrm.reports.stats import Interval, difference_ci, mean_ci

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive"


@dataclass(frozen=True)
class Verdict:
    """A claim, the rule that judges it, the verdict and the figures behind it."""

    claim: str
    rule: str
    verdict: str
    evidence: str


def _by_interval(interval: Interval, low_threshold: float, high_threshold: float) -> str:
    # Reproduced when the whole interval clears the claim's side, refuted when it lies wholly on the other.
    if np.isnan(interval.low):
        return INCONCLUSIVE
    if interval.low > low_threshold:
        return REPRODUCED
    if interval.high < high_threshold:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def greater(claim: str, a: Sequence[float], b: Sequence[float], names: tuple[str, str], seed: int = 0) -> Verdict:
    """
    "a is larger than b": reproduced when the 95% bootstrap CI of mean(a) - mean(b) lies above 0,
    not reproduced when it lies below 0, inconclusive when it contains 0.

    :param claim: the claim's text
    :param a: one value per run (seed) of the group claimed larger
    :param b: one value per run of the other group
    :param names: display names of the two groups
    :param seed: seed of the bootstrap
    """
    diff = difference_ci(a, b, seed)
    evidence = f"{names[0]} {mean_ci(a, seed)}, {names[1]} {mean_ci(b, seed)}; difference {diff}"
    return Verdict(claim, "95% CI of the difference of means above 0", _by_interval(diff, 0.0, 0.0), evidence)


def not_worse(
    claim: str, a: Sequence[float], b: Sequence[float], margin: float, names: tuple[str, str], seed: int = 0
) -> Verdict:
    """
    "a is as good as b": reproduced when the 95% CI of mean(a) - mean(b) lies above ``-margin``,
    not reproduced when it lies below ``-margin``, inconclusive otherwise.

    :param claim: the claim's text
    :param a: one value per run of the group claimed not worse
    :param b: one value per run of the reference group
    :param margin: the largest shortfall still counted as "as good" (in the values' unit)
    :param names: display names of the two groups
    :param seed: seed of the bootstrap
    """
    diff = difference_ci(a, b, seed)
    evidence = f"{names[0]} {mean_ci(a, seed)}, {names[1]} {mean_ci(b, seed)}; difference {diff}, margin {margin:g}"
    rule = f"95% CI of the difference of means above -{margin:g}"
    return Verdict(claim, rule, _by_interval(diff, -margin, -margin), evidence)


def below(claim: str, values: Sequence[float], threshold: float, name: str, seed: int = 0) -> Verdict:
    """
    "values are below threshold": reproduced when the 95% CI of the mean lies below ``threshold``,
    not reproduced when it lies above, inconclusive when it contains it.

    :param claim: the claim's text
    :param values: one value per run
    :param threshold: the bound
    :param name: display name of the group
    :param seed: seed of the bootstrap
    """
    interval = mean_ci(values, seed)
    if np.isnan(interval.low):
        verdict = INCONCLUSIVE
    elif interval.high < threshold:
        verdict = REPRODUCED
    elif interval.low > threshold:
        verdict = NOT_REPRODUCED
    else:
        verdict = INCONCLUSIVE
    return Verdict(claim, f"95% CI of the mean below {threshold:g}", verdict, f"{name} {interval}")


def all_of(claim: str, verdicts: Sequence[Verdict], rule: str) -> Verdict:
    """
    A claim made of parts: reproduced when every part is, not reproduced when any part is not,
    inconclusive otherwise.

    :param claim: the claim's text
    :param verdicts: the parts
    :param rule: how the parts make the claim
    """
    outcomes = {verdict.verdict for verdict in verdicts}
    if outcomes == {REPRODUCED}:
        verdict = REPRODUCED
    elif NOT_REPRODUCED in outcomes:
        verdict = NOT_REPRODUCED
    else:
        verdict = INCONCLUSIVE
    evidence = "; ".join(f"{part.claim}: {part.verdict} ({part.evidence})" for part in verdicts)
    return Verdict(claim, rule, verdict, evidence)
