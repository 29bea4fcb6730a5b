"""Claim verdicts: the minimum number of runs, the decision rules, and what each verdict line says."""

import numpy as np
import pytest

from sb3_dbrm.reports.claims import (
    INCONCLUSIVE,
    MIN_SEEDS,
    NOT_REPRODUCED,
    REPRODUCED,
    UNDERPOWERED,
    Verdict,
    all_of,
    below,
    greater,
    not_worse,
)

NAMES = ("A", "B")


def _far_apart(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(400, 10, n), rng.normal(100, 10, n)


def test_min_seeds_is_the_thesis_profiles():
    assert MIN_SEEDS == 10


def test_three_seeds_far_apart_are_underpowered_never_reproduced():
    a, b = _far_apart(3)
    assert greater("A beats B", a, b, NAMES).verdict == UNDERPOWERED
    assert greater("B beats A", b, a, NAMES).verdict == UNDERPOWERED
    assert not_worse("A as good as B", a, b, 20, NAMES).verdict == UNDERPOWERED
    assert below("B fails", b, 300, "B").verdict == UNDERPOWERED
    # one group short is enough
    a10, b10 = _far_apart(10)
    assert greater("A beats B", a10, b10[:9], NAMES).verdict == UNDERPOWERED


def test_ten_seeds_far_apart_are_reproduced_and_reversed_not_reproduced():
    a, b = _far_apart(10)
    assert greater("A beats B", a, b, NAMES).verdict == REPRODUCED
    assert greater("B beats A", b, a, NAMES).verdict == NOT_REPRODUCED
    assert below("B fails", b, 300, "B").verdict == REPRODUCED
    assert below("A fails", a, 300, "A").verdict == NOT_REPRODUCED


def test_identical_distributions_are_inconclusive():
    rng = np.random.default_rng(7)
    a, b = rng.normal(0, 1, 10), rng.normal(0, 1, 10)
    assert greater("A beats B", a, b, NAMES).verdict == INCONCLUSIVE
    assert greater("B beats A", b, a, NAMES).verdict == INCONCLUSIVE
    assert greater("A beats A", a, a, NAMES).verdict == INCONCLUSIVE
    assert below("A below 0", a, 0.0, "A").verdict == INCONCLUSIVE


def test_three_seeds_cannot_decide_even_when_allowed():
    # min_n = 3: the exact test's smallest two-sided p over 3 + 3 runs is 2 / C(6, 3) = 0.1, so nothing is decided
    a, b = _far_apart(3)
    verdict = greater("A beats B", a, b, NAMES, min_n=3)
    assert verdict.verdict == INCONCLUSIVE and verdict.p_value == pytest.approx(0.1)


def test_min_n_keyword():
    a, b = _far_apart(5)
    assert greater("A beats B", a, b, NAMES).verdict == UNDERPOWERED
    assert greater("A beats B", a, b, NAMES, min_n=5).verdict == REPRODUCED  # 5 + 5 runs: smallest p is 2/252


def test_the_iqm_must_agree_with_the_test():
    # 10 seeds: 7 at -500 and 3 at -100, a mean of -380 above -400 but an IQM of -433 below it: neither decides alone
    values = [-500.0] * 7 + [-100.0] * 3
    assert below("fails", values, -400, "DBRM").verdict == INCONCLUSIVE
    # half of A's runs at 10, the rest and all of B at 0: the permutation test is significant (exactly
    # 2 C(15, 5) / C(20, 10) = 0.033), but a resample of A with at most 2 runs at 10 (5.5% of them) has an IQM of 0,
    # so the IQM difference's 95% CI reaches 0
    a, b = np.array([0.0] * 5 + [10.0] * 5), np.zeros(10)
    verdict = greater("A beats B", a, b, NAMES)
    assert verdict.p_value < 0.05 and "IQM difference 5 [0, 10]" in verdict.evidence
    assert verdict.verdict == INCONCLUSIVE


def test_not_worse_is_a_non_inferiority_test():
    rng = np.random.default_rng(8)
    b = rng.normal(-100, 2, 10)
    slightly_worse = rng.normal(-106, 2, 10)
    assert not_worse("A as good as B", slightly_worse, b, margin=20, names=NAMES).verdict == REPRODUCED
    much_worse = rng.normal(-150, 3, 10)
    assert not_worse("A as good as B", much_worse, b, margin=20, names=NAMES).verdict == NOT_REPRODUCED
    # about the margin: neither shown
    at_margin = rng.normal(-120, 3, 10)
    assert not_worse("A as good as B", at_margin, b, margin=20, names=NAMES).verdict == INCONCLUSIVE
    # the same data, a margin of 0: "not worse" fails outright
    assert not_worse("A as good as B", slightly_worse, b, margin=0, names=NAMES).verdict == NOT_REPRODUCED


def test_constant_groups():
    # MountainCar-like: every seed at the cap. Ten seeds of -200 against ten of -120 decide; equal ones do not
    assert greater("A beats B", [-120.0] * 10, [-200.0] * 10, NAMES).verdict == REPRODUCED
    assert greater("A beats B", [-200.0] * 10, [-200.0] * 10, NAMES).verdict == INCONCLUSIVE
    assert not_worse("A as good as B", [-200.0] * 10, [-200.0] * 10, 20, NAMES).verdict == REPRODUCED
    assert below("fails", [-500.0] * 10, -400, "DBRM").verdict == REPRODUCED


def test_nan_runs_are_dropped_before_counting():
    a, b = _far_apart(10)
    a[0] = np.nan
    verdict = greater("A beats B", a, b, NAMES)
    assert verdict.verdict == UNDERPOWERED and verdict.n == (9, 10)


@pytest.mark.parametrize(
    "parts,expected",
    [
        ([REPRODUCED, REPRODUCED], REPRODUCED),
        ([REPRODUCED, NOT_REPRODUCED], NOT_REPRODUCED),
        ([UNDERPOWERED, NOT_REPRODUCED], NOT_REPRODUCED),
        ([INCONCLUSIVE, NOT_REPRODUCED], NOT_REPRODUCED),
        ([REPRODUCED, UNDERPOWERED], UNDERPOWERED),
        ([INCONCLUSIVE, UNDERPOWERED], UNDERPOWERED),
        ([REPRODUCED, INCONCLUSIVE], INCONCLUSIVE),
        ([], INCONCLUSIVE),
    ],
)
def test_all_of(parts, expected):
    verdicts = [Verdict(f"part {i}", "rule", outcome, "evidence", "test", (10, 10)) for i, outcome in enumerate(parts)]
    combined = all_of("whole", verdicts, "every part")
    assert combined.verdict == expected and combined.n == (10, 10) * len(parts)


def test_all_of_on_real_parts():
    a, b = _far_apart(10)
    a3, b3 = _far_apart(3)
    assert all_of("both", [greater("x", a, b, NAMES), below("y", b, 300, "B")], "both").verdict == REPRODUCED
    assert all_of("both", [greater("x", a, b, NAMES), greater("y", a3, b3, NAMES)], "both").verdict == UNDERPOWERED
    assert all_of("both", [greater("x", b, a, NAMES), greater("y", a3, b3, NAMES)], "both").verdict == NOT_REPRODUCED


def test_each_verdict_names_its_test_effect_sizes_n_and_p_value():
    a, b = _far_apart(10)
    verdict = greater("A beats B", a, b, ("DBRM", "DQN"))
    assert "permutation test" in verdict.rule and "IQM" in verdict.rule and "n ≥ 10" in verdict.rule
    for text in ("n = 10, 10", "difference of means", "IQM difference", "P(DBRM > DQN) =", "p = ", "permutations"):
        assert text in verdict.evidence
    assert verdict.test and verdict.n == (10, 10) and verdict.p_value < 0.05
    margin = not_worse("A as good as B", a, b, 50, NAMES)
    assert "non-inferiority, margin 50" in margin.rule and "(null: -50)" in margin.evidence
    bound = below("B fails", b, 300, "B")
    assert "sign-flip" in bound.rule and "n = 10" in bound.evidence and "exact, 1 024 permutations" in bound.evidence
    short = greater("A beats B", *_far_apart(3), NAMES)
    assert "n = 3, 3 (< 10 per group: underpowered)" in short.evidence


def test_verdicts_are_seeded():
    a, b = _far_apart(10)
    assert greater("A beats B", a, b, NAMES, seed=3) == greater("A beats B", a, b, NAMES, seed=3)


def test_verdict_keeps_its_positional_fields():
    verdict = Verdict("claim", "rule", INCONCLUSIVE, "evidence")
    assert (verdict.claim, verdict.rule, verdict.verdict, verdict.evidence) == ("claim", "rule", INCONCLUSIVE, "evidence")
    assert verdict.n == () and np.isnan(verdict.p_value)


def test_a_single_run_or_none_is_underpowered_and_still_reported():
    verdict = greater("A beats B", [300.0], [100.0, 200.0], NAMES, min_n=1)
    assert verdict.verdict == INCONCLUSIVE and "p = n/a" in verdict.evidence
    assert greater("A beats B", [], [100.0, 200.0], NAMES).verdict == UNDERPOWERED
    assert below("fails", [1.0], 2.0, "A").verdict == UNDERPOWERED


def test_as_good_as_a_reference_that_does_not_learn_is_not_reproduced():
    # MountainCar at 60k steps: both arms at -200 on every seed; "DBRM as good as DQN" would pass on the numbers alone
    failing = not_worse("A as good as B", [-200.0] * 10, [-200.0] * 10, 20, NAMES, learns=-160.0)
    assert failing.verdict == INCONCLUSIVE and "B does not learn (mean -200, not above -160)" in failing.evidence
    assert "the reference learns (mean above -160)" in failing.rule
    # a reference that learns: the condition changes nothing
    rng = np.random.default_rng(8)
    b, slightly_worse = rng.normal(-100, 2, 10), rng.normal(-106, 2, 10)
    assert not_worse("A as good as B", slightly_worse, b, 20, NAMES, learns=-160.0).verdict == REPRODUCED
    # worse than a failing reference by more than the margin stays not reproduced
    assert not_worse("A as good as B", [-500.0] * 10, [-450.0] * 10, 20, NAMES, learns=-400.0).verdict == NOT_REPRODUCED
