"""
Claim verdicts: the rules of docs/statistics.md against independent references (a Holm procedure and Welch and TOST
tests written here with numpy and scipy, the power rule against a simulation, paired against unpaired tests).
"""

import numpy as np
import pytest
from scipy import stats

from sb3_dbrm.reports.claims import (
    ALPHA,
    CAPS,
    INCONCLUSIVE,
    MIN_SEEDS,
    NOT_REPRODUCED,
    REPRODUCED,
    UNDERPOWERED,
    Verdict,
    all_of,
    below,
    decide,
    equivalent,
    greater,
    not_worse,
)
from sb3_dbrm.reports.margins import margin
from sb3_dbrm.reports.power import required_n
from sb3_dbrm.reports.stats import PERMUTATIONS

NAMES = ("A", "B")
ENV = {"env": "CartPole-v1"}  # margin 23.9 at 5% of the span
M = margin("CartPole-v1")


def _far_apart(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(400, 10, n), rng.normal(100, 10, n)


def _one(hypothesis) -> Verdict:
    (verdict,) = decide([hypothesis])
    return verdict


def _welch_one_sided(x: np.ndarray, y: np.ndarray, value: float, larger: bool) -> float:
    # Welch's t-test of H0 mean(x) - mean(y) = value, written out (Welch-Satterthwaite degrees of freedom)
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    t = (x.mean() - y.mean() - value) / np.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    return float(stats.t.sf(t, df) if larger else stats.t.cdf(t, df))


def _holm(p: list[float]) -> np.ndarray:
    # Holm's step-down adjustment, written out: sorted p times (K - rank), a running maximum, at most 1
    order = np.argsort(p)
    adjusted = np.empty(len(p))
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, (len(p) - rank) * p[index])
        adjusted[index] = min(1.0, running)
    return adjusted


def test_holm_by_hand_on_a_small_example():
    assert _holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])


def test_min_seeds_is_the_thesis_profiles():
    assert MIN_SEEDS == 10 and CAPS == {"on-policy": 50, "off-policy": 20}


def test_three_seeds_far_apart_are_underpowered_and_not_tested():
    a, b = _far_apart(3)
    for hypothesis in (
        greater("A beats B", a, b, NAMES, **ENV),
        not_worse("A as good as B", a, b, NAMES, **ENV),
        equivalent("A the same as B", a, b, NAMES, **ENV),
        below("B fails", b, 300, "B", **ENV),
    ):
        verdict = _one(hypothesis)
        assert verdict.verdict == UNDERPOWERED and verdict.label == "underpowered at n = 3"
        assert np.isnan(verdict.p_adjusted).all() and "not tested" in verdict.evidence
    a10, b10 = _far_apart(10)
    assert _one(greater("A beats B", a10, b10[:9], NAMES, **ENV)).verdict == UNDERPOWERED  # one group short is enough


def test_ten_seeds_far_apart_are_reproduced_and_reversed_not_reproduced():
    a, b = _far_apart(10)
    verdicts = decide(
        [
            greater("A beats B", a, b, NAMES, **ENV),
            greater("B beats A", b, a, NAMES, **ENV),
            below("B fails", b, 300, "B", **ENV),
            below("A fails", a, 300, "A", **ENV),
        ]
    )
    assert [verdict.verdict for verdict in verdicts] == [REPRODUCED, NOT_REPRODUCED, REPRODUCED, NOT_REPRODUCED]


def test_no_difference_refutes_superiority_at_the_margin():
    # the same distribution, spread 1 against a margin of 23.9: an advantage of the margin is shown absent
    rng = np.random.default_rng(7)
    a, b = rng.normal(0, 1, 10), rng.normal(0, 1, 10)
    verdict = _one(greater("A beats B", a, b, NAMES, **ENV))
    assert verdict.verdict == NOT_REPRODUCED and verdict.p_adjusted[1] < ALPHA <= verdict.p_adjusted[0]
    # spread 100: neither shown, and the power rule asks for more runs
    wide = _one(greater("A beats B", 100 * a, 100 * b, NAMES, **ENV))
    assert wide.verdict == UNDERPOWERED and wide.n_required > 10
    assert wide.label == f"underpowered at n = 10 (needs {wide.n_required:.0f}, above the cap of 50)"


def test_holm_within_a_family_by_hand_and_families_apart():
    rng = np.random.default_rng(3)
    hypotheses = [
        greater(f"claim {i}", rng.normal(shift, 30, 10), rng.normal(0, 30, 10), NAMES, **ENV)
        for i, shift in enumerate((40.0, 25.0, 10.0))
    ]
    verdicts = decide(hypotheses)
    raw = [p for verdict in verdicts for p in verdict.p_raw]
    assert [p for verdict in verdicts for p in verdict.p_adjusted] == pytest.approx(list(_holm(raw)))
    # another family's hypotheses leave this family's adjusted p-values as they are
    others = [
        greater(f"other {i}", rng.normal(0, 30, 10), rng.normal(0, 30, 10), NAMES, family="factors", **ENV) for i in range(5)
    ]
    together = decide(hypotheses + others)[:3]
    assert [verdict.p_adjusted for verdict in together] == [verdict.p_adjusted for verdict in verdicts]
    assert {verdict.family for verdict in together} == {"thesis"}


def test_non_inferiority_is_welchs_t_at_the_margin():
    rng = np.random.default_rng(8)
    b = rng.normal(-100, 5, 10)
    slightly_worse, much_worse, at_margin = rng.normal(-106, 5, 10), rng.normal(-150, 5, 10), rng.normal(-100 - M, 5, 10)
    verdicts = decide(
        [
            not_worse(name, a, b, NAMES, **ENV)
            for name, a in (("slightly", slightly_worse), ("much", much_worse), ("at", at_margin))
        ]
    )
    # at the margin neither test can reject, and 10 runs are what the rule asks for at this spread: inconclusive
    assert [verdict.verdict for verdict in verdicts] == [REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE]
    assert verdicts[2].n_required == 10 and "the power rule's n, and still undecided" in verdicts[2].evidence
    claim_p, refutation_p = verdicts[0].p_raw
    assert claim_p == pytest.approx(_welch_one_sided(slightly_worse, b, -M, larger=True))
    assert refutation_p == pytest.approx(_welch_one_sided(slightly_worse, b, -M, larger=False))
    assert verdicts[0].test == "non-inferiority (Welch t)"


def test_equivalence_is_statsmodels_tost_and_a_numpy_tost_agrees():
    rng = np.random.default_rng(9)
    b = rng.normal(200, 8, 10)
    for a in (rng.normal(203, 8, 10), rng.normal(240, 8, 10), rng.normal(215, 30, 10)):
        verdict = _one(equivalent("A the same as B", a, b, NAMES, **ENV))
        tost = max(_welch_one_sided(a, b, -M, larger=True), _welch_one_sided(a, b, M, larger=False))
        outside = min(1.0, 2 * min(_welch_one_sided(a, b, M, larger=True), _welch_one_sided(a, b, -M, larger=False)))
        assert verdict.p_raw == pytest.approx((tost, outside))
    close, far = (_one(equivalent("A the same as B", rng.normal(mean, 8, 10), b, NAMES, **ENV)) for mean in (201, 260))
    assert (close.verdict, far.verdict) == (REPRODUCED, NOT_REPRODUCED) and close.test == "equivalence (TOST, Welch t)"


def test_paired_decides_where_unpaired_cannot():
    # each seed's two arms share a dataset: a wide spread across seeds, the same 30 up within each seed
    rng = np.random.default_rng(4)
    base = rng.normal(0, 200, 10)
    a, b = base + 30 + rng.normal(0, 1, 10), base
    unpaired, paired = decide(
        [greater("A beats B", a, b, NAMES, **ENV), greater("A beats B", a, b, NAMES, paired=True, **ENV)]
    )
    assert unpaired.verdict == UNDERPOWERED and paired.verdict == REPRODUCED
    assert paired.test == "paired superiority (sign-flip / paired t)" and paired.p_raw[0] == pytest.approx(1 / 1024)
    # the paired refutation test is the one-sample t of the differences against the margin
    assert paired.p_raw[1] == pytest.approx(stats.ttest_1samp(a - b, M, alternative="less").pvalue)


def test_paired_groups_drop_pairs_with_a_missing_run():
    a, b = np.arange(10.0), np.arange(10.0) + 1
    a[2] = np.nan
    assert _one(greater("A beats B", a, b, NAMES, paired=True, **ENV, min_n=2)).n == (9, 9)
    with pytest.raises(ValueError, match="paired groups of 10 and 9"):
        greater("A beats B", a, b[:9], NAMES, paired=True, **ENV)


def test_power_rule_against_a_simulation():
    # the one-sided Welch test at the margin, at the rule's n: about 80% of simulated studies reject
    rng = np.random.default_rng(5)
    alpha, sd = 0.05 / 20, 40.0
    n = int(required_n(sd, M, alpha, paired=False))
    rejected = [
        stats.ttest_ind(rng.normal(M, sd, n), rng.normal(0, sd, n), equal_var=False, alternative="greater").pvalue < alpha
        for _ in range(2_000)
    ]
    assert 0.76 <= np.mean(rejected) <= 0.84
    # equivalence at a true difference of 0: both one-sided tests reject together in at least 80% of studies
    n = int(required_n(sd, M, alpha, paired=False, equivalence=True))
    both = []
    for _ in range(2_000):
        x, y = rng.normal(0, sd, n), rng.normal(0, sd, n)
        both.append(max(_welch_one_sided(x, y, -M, True), _welch_one_sided(x, y, M, False)) < alpha)
    assert 0.78 <= np.mean(both) <= 0.88
    # paired: the one-sample t-test of the differences
    n = int(required_n(sd, M, alpha, paired=True))
    rejected = [stats.ttest_1samp(rng.normal(M, sd, n), 0, alternative="greater").pvalue < alpha for _ in range(2_000)]
    assert 0.76 <= np.mean(rejected) <= 0.84


def test_power_rule_edge_cases():
    assert required_n(0.0, M, 0.01, paired=False) == 2  # no spread: any two runs decide
    assert required_n(10.0, 0.0, 0.01, paired=False) == np.inf
    assert required_n(1e6, 1.0, 1e-4, paired=False) == np.inf  # beyond the search


def test_sign_flip_claims_need_enough_runs_for_their_smallest_p():
    # ten runs at -500: the sign-flip test's smallest one-sided p is 2^-10; with 60 one-sided tests in the family the
    # Bonferroni level is 0.05 / 60 < 2^-10, so the rule asks for 11 runs whatever the variance
    hypotheses = [below(f"fails {i}", [-500.0] * 10, -400, "DBRM", env="Acrobot-v1") for i in range(30)]
    verdict = decide(hypotheses)[0]
    assert verdict.n_required == 11 and verdict.planning_alpha == pytest.approx(0.05 / 60)


def test_constant_groups_use_the_permutation_test_under_a_shift():
    # MountainCar-like: every seed at the cap. No spread: Welch's t is undefined, the shifted permutation test decides
    same = _one(greater("A beats B", [-200.0] * 10, [-200.0] * 10, NAMES, env="MountainCar-v0"))
    assert same.verdict == NOT_REPRODUCED and same.p_raw == pytest.approx((1.0, 1 / (PERMUTATIONS + 1)))
    better = _one(greater("A beats B", [-120.0] * 10, [-200.0] * 10, NAMES, env="MountainCar-v0"))
    assert better.verdict == REPRODUCED
    assert _one(below("fails", [-500.0] * 10, -400, "DBRM", env="Acrobot-v1")).verdict == REPRODUCED


def test_as_good_as_a_reference_that_does_not_learn_is_inconclusive():
    failing = _one(not_worse("A as good as B", [-200.0] * 10, [-200.0] * 10, NAMES, env="MountainCar-v0", learns=-160.0))
    assert failing.verdict == INCONCLUSIVE and "B does not learn (mean -200, not above -160)" in failing.evidence
    assert "reproduced only if B learns (mean above -160)" in failing.rule
    rng = np.random.default_rng(8)
    b, slightly_worse = rng.normal(-100, 2, 10), rng.normal(-101, 2, 10)
    assert (
        _one(not_worse("A as good as B", slightly_worse, b, NAMES, env="MountainCar-v0", learns=-160.0)).verdict == REPRODUCED
    )
    # worse than a failing reference by more than the margin stays not reproduced
    worse = not_worse("A as good as B", np.full(10, -500.0), np.full(10, -450.0), NAMES, env="Acrobot-v1", learns=-400.0)
    assert _one(worse).verdict == NOT_REPRODUCED


def test_residual_claims_compare_logs_at_a_fold_of_two():
    rng = np.random.default_rng(6)
    small = 10 ** rng.normal(-2, 0.1, 10)
    verdicts = decide(
        [
            greater("x above y", 10 * small * rng.uniform(0.9, 1.1, 10), small, NAMES, log=True),
            # paired, 10% above in every pair: above, and by less than a fold of 2
            greater("x above y", 1.1 * small * rng.uniform(0.99, 1.01, 10), small, NAMES, log=True, paired=True),
        ]
    )
    assert verdicts[0].verdict == REPRODUCED and verdicts[0].margin == pytest.approx(np.log10(2))
    assert verdicts[1].verdict == REPRODUCED and "by less than the margin" in verdicts[1].evidence
    with pytest.raises(ValueError, match="logs of positive values"):
        greater("x above y", [0.0, 1.0], [1.0, 2.0], NAMES, log=True)


@pytest.mark.parametrize(
    "parts,expected",
    [
        ([REPRODUCED, REPRODUCED], REPRODUCED),
        ([REPRODUCED, NOT_REPRODUCED], NOT_REPRODUCED),
        ([UNDERPOWERED, NOT_REPRODUCED], NOT_REPRODUCED),
        ([REPRODUCED, UNDERPOWERED], UNDERPOWERED),
        ([INCONCLUSIVE, UNDERPOWERED], UNDERPOWERED),
    ],
)
def test_all_of(parts, expected):
    rng = np.random.default_rng(2)
    data = {
        REPRODUCED: (rng.normal(400, 10, 10), rng.normal(100, 10, 10)),
        NOT_REPRODUCED: (rng.normal(100, 10, 10), rng.normal(400, 10, 10)),
        UNDERPOWERED: (rng.normal(400, 10, 3), rng.normal(100, 10, 3)),
        INCONCLUSIVE: (np.full(10, -200.0), np.full(10, -200.0)),
    }
    hypotheses = []
    for index, outcome in enumerate(parts):
        a, b = data[outcome]
        if outcome == INCONCLUSIVE:  # as good as a reference that does not learn
            hypotheses.append(not_worse(f"part {index}", a, b, NAMES, env="MountainCar-v0", learns=-160.0))
        else:
            hypotheses.append(greater(f"part {index}", a, b, NAMES, **ENV))
    (combined,) = decide([all_of("whole", hypotheses, "every part")])
    assert [part.verdict for part in combined.parts] == parts and combined.verdict == expected
    assert combined.test == "all of its parts" and "part 0: " in combined.evidence


def test_each_verdict_names_its_tests_effect_sizes_n_and_p_values():
    a, b = _far_apart(10)
    verdict = _one(greater("A beats B", a, b, ("DBRM", "DQN"), **ENV))
    assert verdict.test == "superiority (permutation / Welch t)" and "H0 Δ ≥ 23.89" in verdict.rule
    for text in ("n = 10, 10", "difference of means", "IQM difference", "P(DBRM > DQN) =", "claim test p = ", "(Holm "):
        assert text in verdict.evidence
    assert verdict.n == (10, 10) and verdict.p_value < 0.05 and verdict.margin == pytest.approx(M)


def test_verdicts_are_seeded():
    a, b = _far_apart(10)
    assert decide([greater("A beats B", a, b, NAMES, seed=3, **ENV)]) == decide(
        [greater("A beats B", a, b, NAMES, seed=3, **ENV)]
    )


def test_a_verdict_made_without_a_test_passes_through():
    verdict = Verdict("claim", "rule", INCONCLUSIVE, "evidence")
    assert decide([verdict]) == [verdict] and verdict.n == () and np.isnan(verdict.p_value) and verdict.label == INCONCLUSIVE


def test_a_hypothesis_needs_a_known_kind_family_and_scale():
    with pytest.raises(ValueError, match="family"):
        greater("A beats B", [1.0], [2.0], NAMES, family="mine", **ENV)
    with pytest.raises(ValueError, match="needs its env"):
        greater("A beats B", [1.0], [2.0], NAMES)
