"""
The report's claims and how each is decided: the rules of ``docs/statistics.md`` (2026-12-22), implemented.

A claim is one :class:`Hypothesis` or several (:func:`all_of`). A hypothesis compares one value per run (seed) of two
groups, or of one group against a bound, as one of four kinds, each tested by a **claim test** (its rejection
reproduces the claim) and a **refutation test** (its rejection refutes it), both one-sided, with
``Δ = mean(a) - mean(b)`` (of the per-pair differences where the groups are paired) and ``m`` the margin:

- :func:`greater` (superiority, "a is larger than b"): claim H0 Δ ≤ 0 (a permutation test: under H0 the runs are
  exchangeable), refutation H0 Δ ≥ m (Welch's t: the advantage, if any, is smaller than the smallest that matters);
- :func:`not_worse` (non-inferiority, "a is no worse than b"): claim H0 Δ ≤ -m, refutation H0 Δ ≥ -m (Welch's t);
- :func:`equivalent` (equivalence, "a is the same as b", "not sensitive to"): claim H0 \\|Δ\\| ≥ m (two one-sided
  tests, ``statsmodels``' ``ttost_ind`` / ``ttost_paired``), refutation H0 \\|Δ\\| ≤ m (Welch's t beyond each bound,
  the smaller p doubled);
- :func:`below` ("the values are below t"): claim H0 mean ≥ t, refutation H0 mean ≤ t (sign-flip tests).

Paired groups (the arms share a dataset or an agent: ``paired=True``) use the sign-flip permutation test on the
per-pair differences and the one-sample t-test of the differences (``ttost_paired`` for equivalence). A margin of a
return claim is :data:`~sb3_dbrm.reports.margins.PRIMARY_FRACTION` of the env's span (:mod:`~sb3_dbrm.reports.margins`);
a residual claim (``log=True``) compares log10 values with the margin log10(:data:`RESIDUAL_FOLD`).

:func:`decide` decides a list of claims together: within each family (:data:`FAMILIES`) every tested hypothesis's two
one-sided p-values go through Holm's procedure (``statsmodels.stats.multitest.multipletests``) at :data:`ALPHA`.
**reproduced** when the claim test's adjusted p is below :data:`ALPHA` (and, with ``learns``, the reference learns,
else **inconclusive**); **not reproduced** when the refutation test's is; otherwise **underpowered** when the runs
are fewer than the power rule's n (:mod:`~sb3_dbrm.reports.power`, from the data's own variance as the pilot), and
**inconclusive** when they were enough. A hypothesis with fewer than :data:`MIN_SEEDS` runs per group is
**underpowered** and not tested (no pilot that small sizes anything). :func:`all_of`: not reproduced when a part is
not reproduced, reproduced when every part is, underpowered when a part is, else inconclusive.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.weightstats import DescrStatsW, ttest_ind, ttost_ind, ttost_paired

from sb3_dbrm.reports import margins as spans
from sb3_dbrm.reports.power import POWER, required_n
from sb3_dbrm.reports.stats import (
    iqm,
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

# The rules (docs/statistics.md's rules table; tests/test_statistics_doc.py holds them equal)
PLAN_DATE = "2026-12-22"  # the date of docs/statistics.md: the analysis plan
ALPHA = 0.05  # family-wise, per family, over its one-sided tests
CORRECTION = "holm"
MIN_SEEDS = 10  # the fewest runs per group tested (the thesis profile's seeds, the pilot's n)
CAPS = {"on-policy": 50, "off-policy": 20}  # the most runs per group an experiment may be sized to
RESIDUAL_FOLD = 2.0  # residual claims: the smallest ratio that matters
FAMILIES = {
    "thesis": "the thesis's claims",
    "factors": "the factor study (ours)",
    "ours": "our other claims",
}

SUPERIORITY = "superiority"
NON_INFERIORITY = "non-inferiority"
EQUIVALENCE = "equivalence"
BELOW = "below a bound"
KINDS = (SUPERIORITY, NON_INFERIORITY, EQUIVALENCE, BELOW)


def _number(value: float) -> str:
    return f"{value:.4g}"


def _p(value: float) -> str:
    return "n/a" if np.isnan(value) else f"{value:.2g}"


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """
    One comparison to test, with what its margin, family and cap are.

    :param claim: the text
    :param kind: one of :data:`KINDS`
    :param a: one value per run of the first group (the one claimed larger, no worse, the same, or below)
    :param b: one value per run of the reference group (empty for :data:`BELOW`)
    :param names: display names of the groups
    :param family: a key of :data:`FAMILIES`
    :param cap: the most runs per group its experiment may have (:data:`CAPS`)
    :param env: the env whose span sets the margin (return claims); ``None`` for a residual claim
    :param log: compare log10 values, the margin log10(:data:`RESIDUAL_FOLD`) (residuals)
    :param paired: ``a[i]`` and ``b[i]`` share a seed's dataset or agent: test the per-pair differences
    :param bound: the threshold of :data:`BELOW`
    :param learns: "reproduced" needs the reference's mean above this (``None``: no condition)
    :param min_n: the fewest runs per group tested
    :param seed: seed of the permutations and bootstraps
    """

    claim: str
    kind: str
    a: np.ndarray
    b: np.ndarray
    names: tuple[str, ...]
    family: str = "thesis"
    cap: int = CAPS["on-policy"]
    env: str | None = None
    log: bool = False
    paired: bool = False
    bound: float = float("nan")
    learns: float | None = None
    min_n: int = MIN_SEEDS
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, not {self.kind!r}")
        if self.family not in FAMILIES:
            raise ValueError(f"family must be one of {list(FAMILIES)}, not {self.family!r}")
        if self.env is None and not self.log:
            raise ValueError(f"{self.claim}: a return claim needs its env (the span), a residual claim log=True")
        a, b = np.asarray(self.a, dtype=float), np.asarray(self.b, dtype=float)
        if self.paired:  # a pair with a NaN run is no pair
            if len(a) != len(b):
                raise ValueError(f"{self.claim}: paired groups of {len(a)} and {len(b)} runs")
            keep = ~(np.isnan(a) | np.isnan(b))
            a, b = a[keep], b[keep]
        else:
            a, b = a[~np.isnan(a)], b[~np.isnan(b)]
        if self.log and ((a <= 0).any() or (b <= 0).any()):
            raise ValueError(f"{self.claim}: a residual claim compares logs of positive values")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    @property
    def n(self) -> tuple[int, ...]:
        """Runs per group (pairs: the same n twice)."""
        return (len(self.a),) if self.kind == BELOW else (len(self.a), len(self.b))

    @property
    def tested(self) -> bool:
        """Whether every group has at least ``min_n`` runs (and two, for a variance)."""
        return min(self.n) >= max(self.min_n, 2)

    def margin(self, fraction: float = spans.PRIMARY_FRACTION) -> float:
        """The smallest effect that matters: ``fraction`` of the env's span, or log10 of the fold for residuals."""
        return math.log10(RESIDUAL_FOLD) if self.log else spans.margin(str(self.env), fraction)

    @cached_property
    def x(self) -> np.ndarray:
        """The first group on the tested scale."""
        return np.log10(self.a) if self.log else self.a

    @cached_property
    def y(self) -> np.ndarray:
        """The reference group on the tested scale."""
        return np.log10(self.b) if self.log else self.b

    @cached_property
    def estimate(self) -> float:
        """Δ on the tested scale (the mean minus the bound for :data:`BELOW`)."""
        if self.kind == BELOW:
            return float(self.x.mean() - self.bound)
        return float(np.mean(self.x - self.y) if self.paired else self.x.mean() - self.y.mean())

    @cached_property
    def pilot_sd(self) -> float:
        """The standard deviation the power rule reads: of the group, of the pairs' differences, or pooled."""
        if self.kind == BELOW:
            return float(np.std(self.x, ddof=1))
        if self.paired:
            return float(np.std(self.x - self.y, ddof=1))
        n1, n2 = len(self.x), len(self.y)
        pooled = ((n1 - 1) * np.var(self.x, ddof=1) + (n2 - 1) * np.var(self.y, ddof=1)) / (n1 + n2 - 2)
        return float(np.sqrt(pooled))

    @cached_property
    def _permutation_claim_p(self) -> float:
        # the claim test that needs no margin: superiority (H0 Δ ≤ 0) and below (H0 mean ≥ t)
        if self.kind == BELOW:
            return sign_flip_test(self.x, self.bound, self.seed, alternative="less").p_value
        if self.paired:
            return sign_flip_test(self.x - self.y, 0.0, self.seed, alternative="greater").p_value
        return permutation_test(self.x, self.y, 0.0, self.seed, alternative="greater").p_value

    @cached_property
    def _permutation_refutation_p(self) -> float:
        # below: H0 mean ≤ t
        return sign_flip_test(self.x, self.bound, self.seed, alternative="greater").p_value

    def _t(self, value: float, alternative: str) -> float:
        # Welch's t (independent) or the one-sample t of the differences (paired), one-sided. Data without spread leave
        # the t statistic undefined: then the permutation test under a location shift by `value` (sign flips of the
        # differences minus `value`), whose smallest p is one over the permutations
        direction = {"larger": "greater", "smaller": "less"}[alternative]
        if self.paired:
            differences = self.x - self.y
            if np.ptp(differences) == 0:
                return sign_flip_test(differences, value, self.seed, alternative=direction).p_value
            return float(DescrStatsW(differences).ttest_mean(value, alternative)[1])
        if np.ptp(self.x) == 0 and np.ptp(self.y) == 0:
            return permutation_test(self.x, self.y, value, self.seed, alternative=direction).p_value
        return float(ttest_ind(self.x, self.y, alternative=alternative, usevar="unequal", value=value)[1])

    def _tost(self, m: float) -> float:
        # H0 |Δ| ≥ m: both one-sided tests must reject; statsmodels' ttost, its p the larger of the two
        degenerate = np.ptp(self.x - self.y) == 0 if self.paired else np.ptp(self.x) == 0 and np.ptp(self.y) == 0
        if degenerate:
            return max(self._t(-m, "larger"), self._t(m, "smaller"))
        if self.paired:
            return float(ttost_paired(self.x, self.y, -m, m)[0])
        return float(ttost_ind(self.x, self.y, -m, m, usevar="unequal")[0])

    def p_values(self, fraction: float = spans.PRIMARY_FRACTION) -> tuple[float, float]:
        """
        The claim test's and the refutation test's one-sided p-values at a margin of ``fraction`` of the span.

        :param fraction: the margin's fraction of the env's span (residual claims: ignored)
        :return: ``(claim, refutation)``
        """
        m = self.margin(fraction)
        if self.kind == SUPERIORITY:
            return self._permutation_claim_p, self._t(m, "smaller")
        if self.kind == NON_INFERIORITY:
            return self._t(-m, "larger"), self._t(-m, "smaller")
        if self.kind == EQUIVALENCE:
            return self._tost(m), min(1.0, 2 * min(self._t(m, "larger"), self._t(-m, "smaller")))
        return self._permutation_claim_p, self._permutation_refutation_p

    @property
    def test(self) -> str:
        """The kind and its two tests, short."""
        paired = "paired " if self.paired else ""
        scale = "log10, " if self.log else ""
        if self.kind == SUPERIORITY:
            tests = "sign-flip / paired t" if self.paired else "permutation / Welch t"
        elif self.kind == BELOW:
            tests = "sign-flip tests"
        elif self.kind == EQUIVALENCE:
            tests = "TOST, paired t" if self.paired else "TOST, Welch t"
        else:
            tests = "paired t" if self.paired else "Welch t"
        return f"{paired}{self.kind} ({scale}{tests})"

    def rule(self, fraction: float = spans.PRIMARY_FRACTION) -> str:
        """The hypothesis's two tests and its margin, in words."""
        m = _number(self.margin(fraction))
        delta = "Δ (per-pair differences)" if self.paired else "Δ"
        if self.kind == SUPERIORITY:
            text = f"claim: H0 {delta} ≤ 0; refutation: H0 {delta} ≥ {m} (the smallest advantage that matters)"
        elif self.kind == NON_INFERIORITY:
            text = f"claim: H0 {delta} ≤ -{m}; refutation: H0 {delta} ≥ -{m}"
        elif self.kind == EQUIVALENCE:
            text = f"claim: H0 |{delta}| ≥ {m} (two one-sided tests); refutation: H0 |{delta}| ≤ {m}"
        else:
            text = f"claim: H0 mean ≥ {self.bound:g}; refutation: H0 mean ≤ {self.bound:g}"
        if self.log:
            text += f"; on log10 values (margin log10 {RESIDUAL_FOLD:g})"
        if self.learns is not None:
            text += f"; reproduced only if {self.names[-1]} learns (mean above {self.learns:g})"
        return text

    @cached_property
    def groups(self) -> tuple[tuple[str, float, float, float], ...]:
        """Each group's name, mean and its 95% bootstrap CI (NaN bounds for fewer than two runs)."""
        values = (self.a,) if self.kind == BELOW else (self.a, self.b)
        intervals = [mean_ci(group, self.seed) for group in values]
        return tuple(
            (name, interval.mean, interval.low, interval.high) for name, interval in zip(self.names, intervals, strict=True)
        )

    @cached_property
    def evidence(self) -> str:
        """n, each group's mean [95% CI] and IQM, the difference and its IQM version, P(a > b) (no tests)."""
        sizes = ", ".join(map(str, self.n))
        parts = [f"n = {sizes}" + (" (pairs)" if self.paired else "")]
        parts += [_group(name, values, self.seed) for name, values in zip(self.names, (self.a, self.b), strict=False)]
        if self.kind == BELOW:
            parts.append(f"mean - {self.bound:g} = {_number(self.estimate)}")
            return "; ".join(parts)
        scale = "log10 " if self.log else ""
        if self.paired:
            difference = mean_ci(self.x - self.y, self.seed)
            parts.append(
                f"mean {scale}difference per pair {_number(difference.mean)} [{_number(difference.low)}, "
                f"{_number(difference.high)}]"
            )
        else:
            parts.append(f"{scale}difference of means {_number(self.estimate)}")
            if len(self.a) > 1 and len(self.b) > 1:
                parts.append(f"IQM difference {iqm_difference_ci(self.a, self.b, self.seed)}")
        if len(self.a) > 1 and len(self.b) > 1:
            parts.append(f"P({self.names[0]} > {self.names[1]}) = {probability_of_improvement_ci(self.a, self.b, self.seed)}")
        return "; ".join(parts)


def _group(name: str, values: np.ndarray, seed: int) -> str:
    interval = mean_ci(values, seed)
    if np.isnan(interval.low):
        mean = _number(interval.mean)
    else:
        mean = f"{_number(interval.mean)} [{_number(interval.low)}, {_number(interval.high)}]"
    return f"{name} mean {mean}, IQM {_number(iqm(values))}"


@dataclass(frozen=True, eq=False)
class Claim:
    """
    A claim made of hypotheses (its parts), decided together.

    :param claim: the text
    :param parts: the hypotheses
    :param rule: how the parts make the claim
    :param note: what the evidence adds (e.g. envs left out, and why)
    """

    claim: str
    parts: tuple[Hypothesis, ...]
    rule: str = ""
    note: str = ""


@dataclass(frozen=True)
class Verdict:
    """
    A claim, the rule that judges it, the verdict and the figures behind it.

    :param claim: the claim's text
    :param rule: the rule: its tests, its margin
    :param verdict: one of the module's verdict constants
    :param evidence: the figures: n per group, means, IQMs, effect sizes, the tests' p-values
    :param test: the kind and its tests, short ("" for a verdict not made by a test)
    :param n: runs per group, in the order of the groups
    :param p_value: the smaller of the two one-sided raw p-values (NaN when none)
    :param family: the family whose Holm correction it went through ("" for none)
    :param margin: the margin it was tested at (NaN: none)
    :param p_raw: the claim test's and the refutation test's raw one-sided p-values
    :param p_adjusted: the same, Holm-adjusted within the family
    :param n_required: runs per group the power rule asks for (NaN: not computed)
    :param cap: the most runs per group its experiment may have (0: none)
    :param parts: the verdicts of its parts (a claim made of several hypotheses)
    :param pilot_sd: the standard deviation the power rule read (NaN: none)
    :param planning_alpha: the level of each one-sided test the power rule sized for (NaN: none)
    :param groups: each group's name, mean and 95% bootstrap CI of the mean (the figures' style)
    """

    claim: str
    rule: str
    verdict: str
    evidence: str
    test: str = ""
    n: tuple[int, ...] = ()
    p_value: float = float("nan")
    family: str = ""
    margin: float = float("nan")
    p_raw: tuple[float, float] = (float("nan"), float("nan"))
    p_adjusted: tuple[float, float] = (float("nan"), float("nan"))
    n_required: float = float("nan")
    cap: int = 0
    parts: tuple["Verdict", ...] = field(default=())
    pilot_sd: float = float("nan")
    planning_alpha: float = float("nan")
    groups: tuple[tuple[str, float, float, float], ...] = ()

    @property
    def label(self) -> str:
        """The verdict as the report writes it: underpowered says at which n and what it needs."""
        if self.verdict != UNDERPOWERED or not self.n:
            return self.verdict
        n = min(self.n)
        if np.isnan(self.n_required):
            return f"{UNDERPOWERED} at n = {n}"
        needs = "more than 10⁶" if not np.isfinite(self.n_required) else f"{self.n_required:.0f}"
        above = f", above the cap of {self.cap}" if self.n_required > self.cap else ""
        return f"{UNDERPOWERED} at n = {n} (needs {needs}{above})"


def _hypothesis(claim: str, kind: str, a: Values, b: Values, names: tuple[str, ...], **options: object) -> Hypothesis:
    return Hypothesis(claim, kind, np.asarray(a, dtype=float), np.asarray(b, dtype=float), names, **options)  # type: ignore[arg-type]


def greater(claim: str, a: Values, b: Values, names: tuple[str, str], **options: object) -> Hypothesis:
    """
    Superiority, "a is larger than b" (see the module docstring).

    :param claim: the text
    :param a: one value per run of the group claimed larger
    :param b: one value per run of the other
    :param names: display names of the two groups
    :param options: the other fields of :class:`Hypothesis` (``env`` or ``log``, ``family``, ``cap``, ``paired``, ...)
    :return: the hypothesis
    """
    return _hypothesis(claim, SUPERIORITY, a, b, names, **options)


def not_worse(claim: str, a: Values, b: Values, names: tuple[str, str], **options: object) -> Hypothesis:
    """
    Non-inferiority, "a is no worse than b by more than the margin".

    :param claim: the text
    :param a: one value per run of the group claimed no worse
    :param b: one value per run of the reference
    :param names: display names of the two groups
    :param options: the other fields of :class:`Hypothesis` (``env``, ``learns``, ...)
    :return: the hypothesis
    """
    return _hypothesis(claim, NON_INFERIORITY, a, b, names, **options)


def equivalent(claim: str, a: Values, b: Values, names: tuple[str, str], **options: object) -> Hypothesis:
    """
    Equivalence, "a is b's equal within the margin" ("not sensitive to ...").

    :param claim: the text
    :param a: one value per run of the first group
    :param b: one value per run of the reference
    :param names: display names of the two groups
    :param options: the other fields of :class:`Hypothesis` (``env``, ``learns``, ...)
    :return: the hypothesis
    """
    return _hypothesis(claim, EQUIVALENCE, a, b, names, **options)


def below(claim: str, values: Values, threshold: float, name: str, **options: object) -> Hypothesis:
    """
    "The values are below the threshold" (one group).

    :param claim: the text
    :param values: one value per run
    :param threshold: the bound
    :param name: display name of the group
    :param options: the other fields of :class:`Hypothesis` (``env``: the margin the power rule sizes with)
    :return: the hypothesis
    """
    return _hypothesis(claim, BELOW, values, [], (name,), bound=float(threshold), **options)


def all_of(claim: str, parts: Sequence[Hypothesis], rule: str, note: str = "") -> Claim:
    """
    A claim made of parts (see the module docstring for how their verdicts combine).

    :param claim: the text
    :param parts: the hypotheses
    :param rule: how the parts make the claim
    :param note: what the evidence adds
    :return: the claim
    """
    return Claim(claim, tuple(parts), rule, note)


def _combine(outcomes: set[str]) -> str:
    if NOT_REPRODUCED in outcomes:
        return NOT_REPRODUCED
    if outcomes == {REPRODUCED}:
        return REPRODUCED
    if UNDERPOWERED in outcomes:
        return UNDERPOWERED
    return INCONCLUSIVE


def _smallest(values: Sequence[float]) -> float:
    known = [value for value in values if not np.isnan(value)]
    return min(known) if known else float("nan")


def _part_verdict(
    hypothesis: Hypothesis, raw: tuple[float, float], adjusted: tuple[float, float], n_tests: int, fraction: float
) -> Verdict:
    m = hypothesis.margin(fraction)
    planning = ALPHA / max(n_tests, 1)
    needed = float("nan")
    if hypothesis.tested:
        # a sign-flip test over n runs cannot give a one-sided p below 2^-n: n must pass the planning level too
        sign_flip = hypothesis.kind == BELOW or (hypothesis.kind == SUPERIORITY and hypothesis.paired)
        needed = max(
            float(hypothesis.min_n),
            float(math.floor(math.log2(1 / planning)) + 1) if sign_flip else 0.0,
            required_n(
                hypothesis.pilot_sd, m, planning, hypothesis.paired or hypothesis.kind == BELOW, hypothesis.kind == EQUIVALENCE
            ),
        )
    reference_fails = hypothesis.learns is not None and not hypothesis.b.mean() > hypothesis.learns
    notes = []
    if not hypothesis.tested:
        verdict = UNDERPOWERED
        notes.append(f"fewer than {max(hypothesis.min_n, 2)} runs per group: not tested")
    elif np.isnan(adjusted[0]):
        verdict = INCONCLUSIVE
        notes.append("p = n/a")
    elif adjusted[0] < ALPHA:
        verdict = REPRODUCED
        if reference_fails:
            verdict = INCONCLUSIVE
            notes.append(
                f"but {hypothesis.names[-1]} does not learn (mean {_number(hypothesis.b.mean())}, not above "
                f"{hypothesis.learns:g})"
            )
        elif adjusted[1] < ALPHA:
            notes.append(f"by less than the margin {_number(m)}")
    elif adjusted[1] < ALPHA:
        verdict = NOT_REPRODUCED
    elif reference_fails:
        verdict = INCONCLUSIVE
        notes.append(
            f"{hypothesis.names[-1]} does not learn (mean {_number(hypothesis.b.mean())}, not above "
            f"{hypothesis.learns:g}): more runs cannot make it reproduced"
        )
    elif min(hypothesis.n) < needed:
        verdict = UNDERPOWERED
    else:
        verdict = INCONCLUSIVE
        notes.append(f"n ≥ {needed:.0f}, the power rule's n, and still undecided")
    tests = f"claim test p = {_p(raw[0])} (Holm {_p(adjusted[0])}), refutation test p = {_p(raw[1])} (Holm {_p(adjusted[1])})"
    power = "" if np.isnan(needed) else f"; {POWER:.0%} power at the margin {_number(m)} needs n = {needed:.0f}"
    evidence = f"{hypothesis.evidence}; {tests}{power}" + "".join(f"; {note}" for note in notes)
    return Verdict(
        hypothesis.claim,
        hypothesis.rule(fraction),
        verdict,
        evidence,
        hypothesis.test,
        hypothesis.n,
        _smallest(raw),
        hypothesis.family,
        m,
        raw,
        adjusted,
        needed,
        hypothesis.cap,
        pilot_sd=hypothesis.pilot_sd if hypothesis.tested else float("nan"),
        planning_alpha=planning,
        groups=hypothesis.groups,
    )


def decide(items: Sequence["Claim | Hypothesis | Verdict"], fraction: float = spans.PRIMARY_FRACTION) -> list[Verdict]:
    """
    Decide claims together: Holm within each family over every tested hypothesis's two one-sided tests, then each
    hypothesis's verdict, then each claim's from its parts. A :class:`Verdict` (a claim decided without a test, as
    the chain MDP's) passes through.

    :param items: the claims, in order
    :param fraction: the margins' fraction of each env's span
    :return: one verdict per item, in order
    """
    claims = [Claim(item.claim, (item,)) if isinstance(item, Hypothesis) else item for item in items]
    hypotheses = [part for claim in claims if isinstance(claim, Claim) for part in claim.parts]
    raw = {id(part): part.p_values(fraction) if part.tested else (float("nan"), float("nan")) for part in hypotheses}
    adjusted: dict[int, tuple[float, float]] = {key: (float("nan"), float("nan")) for key in raw}
    counts: dict[str, int] = {}  # one-sided tests per family
    for family in FAMILIES:
        members = [part for part in hypotheses if part.family == family and not any(np.isnan(raw[id(part)]))]
        if not members:
            continue
        corrected = multipletests([p for part in members for p in raw[id(part)]], alpha=ALPHA, method=CORRECTION)[1]
        for index, part in enumerate(members):
            adjusted[id(part)] = (float(corrected[2 * index]), float(corrected[2 * index + 1]))
        counts[family] = 2 * len(members)
    verdicts = []
    for claim in claims:
        if isinstance(claim, Verdict):
            verdicts.append(claim)
            continue
        parts = [
            _part_verdict(part, raw[id(part)], adjusted[id(part)], counts.get(part.family, 0), fraction)
            for part in claim.parts
        ]
        if len(parts) == 1 and not claim.rule:
            verdicts.append(replace(parts[0], claim=claim.claim, evidence=parts[0].evidence + claim.note))
            continue
        verdict = _combine({part.verdict for part in parts}) if parts else INCONCLUSIVE
        evidence = "; ".join(f"{part.claim}: {part.label} ({part.evidence})" for part in parts) or "no parts"
        # the runs the claim needs: those of its undecided parts (of every part, once all are decided)
        open_parts = [part for part in parts if part.verdict in (UNDERPOWERED, INCONCLUSIVE)] or parts
        needed = [part.n_required for part in open_parts if not np.isnan(part.n_required)]
        verdicts.append(
            Verdict(
                claim.claim,
                claim.rule,
                verdict,
                evidence + claim.note,
                "all of its parts",
                tuple(size for part in parts for size in part.n),
                _smallest([part.p_value for part in parts]),
                parts[0].family if parts else "",
                n_required=max(needed) if needed else float("nan"),
                cap=min((part.cap for part in parts), default=0),
                parts=tuple(parts),
            )
        )
    return verdicts
