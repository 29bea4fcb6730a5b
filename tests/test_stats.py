"""The few-run statistics that decide claims, against hand-computed values, exact enumerations and scipy."""

from itertools import combinations, product
from math import comb

import numpy as np
import pytest
from scipy import stats as scipy_stats

from sb3_dbrm.reports.stats import (
    PERMUTATIONS,
    Estimate,
    iqm,
    iqm_ci,
    iqm_difference_ci,
    mean_ci,
    performance_profile,
    permutation_test,
    probability_of_improvement,
    probability_of_improvement_ci,
    sign_flip_test,
    stratified_bootstrap_ci,
)


@pytest.mark.parametrize(
    "scores,expected",
    [
        (list(range(1, 9)), 4.5),  # 8 values: 2 trimmed from each end, mean of 3, 4, 5, 6
        ([1.0, 2.0, 3.0, 100.0], 2.5),  # 1 trimmed from each end: the outlier is gone
        ([1.0, 2.0, 9.0], 4.0),  # int(0.75) = 0 trimmed: the mean
        ([5.0, np.nan, 1.0, 3.0, 2.0, 4.0], 3.0),  # NaN dropped; 5 values, 1 trimmed from each end
        ([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]], 9.25),  # runs and tasks together: middle 3, 4, 10, 20
    ],
)
def test_iqm_on_known_arrays(scores, expected):
    assert iqm(scores) == pytest.approx(expected)


def test_iqm_is_rliables_trimmed_mean():
    scores = np.random.default_rng(0).normal(size=(10, 3))
    assert iqm(scores) == pytest.approx(scipy_stats.trim_mean(scores, 0.25, axis=None))


def test_stratified_bootstrap_resamples_within_each_task():
    # Task 0 scores 0 on every run, task 1 scores 10: a resample that keeps each task's runs has mean 5, always.
    # A bootstrap that pooled the tasks would draw unequal numbers of each and give a wide interval.
    scores = np.column_stack([np.zeros(5), np.full(5, 10.0)])
    estimate = stratified_bootstrap_ci(lambda x: x.mean(axis=(-2, -1)), scores)
    assert estimate == Estimate(5.0, 5.0, 5.0)


def test_stratified_bootstrap_ci_covers_the_iqm_about_95_percent():
    # N(3, 1): the population IQM is 3 (symmetric). 200 samples of 20 runs: about 95% of the intervals cover it
    rng = np.random.default_rng(1)
    covered = [
        (ci.low <= 3.0 <= ci.high) for ci in (iqm_ci(rng.normal(3, 1, 20), seed=i, n_resamples=1_000) for i in range(200))
    ]
    assert 0.86 <= np.mean(covered) <= 0.99


def test_stratified_bootstrap_interval_shrinks_with_more_runs_and_is_seeded():
    rng = np.random.default_rng(2)
    small, large = iqm_ci(rng.normal(size=10)), iqm_ci(rng.normal(size=200))
    assert large.high - large.low < (small.high - small.low) / 2
    values = rng.normal(size=10)
    assert iqm_ci(values, seed=4) == iqm_ci(values, seed=4)
    assert small.low < small.value < small.high


def test_too_few_runs_give_nan_bounds():
    estimate = iqm_difference_ci([1.0], [2.0, 3.0])
    assert estimate.value == pytest.approx(-1.5) and np.isnan(estimate.low) and np.isnan(estimate.high)


@pytest.mark.parametrize(
    "x,y,expected",
    [
        ([3.0, 4.0], [1.0, 2.0], 1.0),
        ([1.0, 2.0], [3.0, 4.0], 0.0),
        ([1.0, 2.0, 3.0], [2.0], 0.5),  # 1 < 2, 2 = 2 (a half), 3 > 2: 1.5 of 3 pairs
        ([5.0, 5.0], [5.0, 5.0, 5.0], 0.5),
        ([1.0, 4.0], [2.0, 3.0], 0.5),
        ([2.0, 4.0, 6.0], [1.0, 3.0, 5.0], 6 / 9),  # wins: 2>1, 4>1, 4>3, 6>1, 6>3, 6>5
    ],
)
def test_probability_of_improvement_on_known_groups(x, y, expected):
    assert probability_of_improvement(x, y) == pytest.approx(expected)


def test_probability_of_improvement_is_the_mann_whitney_u_over_nm():
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, 5, size=9).astype(float), rng.integers(1, 6, size=7).astype(float)  # with ties
    u = scipy_stats.mannwhitneyu(x, y, alternative="greater").statistic
    assert probability_of_improvement(x, y) == pytest.approx(u / (9 * 7))
    # several tasks: the mean over tasks of each task's U / (n m)
    xs, ys = rng.normal(size=(6, 3)), rng.normal(0.5, 1, size=(4, 3))
    per_task = [scipy_stats.mannwhitneyu(xs[:, t], ys[:, t]).statistic / 24 for t in range(3)]
    assert probability_of_improvement(xs, ys) == pytest.approx(np.mean(per_task))


def test_probability_of_improvement_ci():
    rng = np.random.default_rng(4)
    x, y = rng.normal(1, 1, 10), rng.normal(0, 1, 10)
    estimate = probability_of_improvement_ci(x, y)
    assert 0.0 <= estimate.low < estimate.value < estimate.high <= 1.0
    assert estimate.value == pytest.approx(probability_of_improvement(x, y))
    separated = probability_of_improvement_ci(x + 100, y)
    assert separated == Estimate(1.0, 1.0, 1.0)


def test_performance_profile():
    fractions, low, high = performance_profile([0.0, 1.0, 2.0, 3.0], [-1.0, 0.5, 2.5, 5.0])
    np.testing.assert_allclose(fractions, [1.0, 0.75, 0.25, 0.0])
    assert np.all(low <= fractions) and np.all(fractions <= high)
    assert low[0] == high[0] == 1.0 and low[-1] == high[-1] == 0.0


def _exact_two_sided(a: list[float], b: list[float]) -> float:
    """Every split of the pooled runs into groups of len(a) and len(b); twice the smaller one-sided p, at most 1."""
    pooled, n = np.array(a + b), len(a)
    observed = np.mean(a) - np.mean(b)
    null = []
    for chosen in combinations(range(len(pooled)), n):
        mask = np.zeros(len(pooled), dtype=bool)
        mask[list(chosen)] = True
        null.append(pooled[mask].mean() - pooled[~mask].mean())
    null = np.array(null)
    tolerance = 1e-12
    return min(1.0, 2 * min(np.mean(null >= observed - tolerance), np.mean(null <= observed + tolerance)))


def test_permutation_test_by_hand():
    # [3, 4] against [1, 2]: 6 splits, differences 2, -2, -1, 0, 0, 1; P(T >= 2) = 1/6, two-sided 2/6
    result = permutation_test([3.0, 4.0], [1.0, 2.0])
    assert result.p_value == pytest.approx(1 / 3)
    assert result.exact and result.permutations == 6 and result.statistic == pytest.approx(2.0)


@pytest.mark.parametrize(
    "a,b",
    [
        ([2.1, 3.5, 4.0], [0.3, 1.2, 2.2, 1.9]),
        ([1.0, 1.0, 2.0, 5.0], [1.0, 2.0, 2.0]),  # ties
        ([0.5, 0.1, 0.4, 0.2, 0.9], [0.3, 0.35, 0.6, 0.7, 0.8]),
    ],
)
def test_permutation_test_is_exact_on_tiny_groups(a, b):
    result = permutation_test(a, b)
    assert result.exact and result.permutations == comb(len(a) + len(b), len(a))
    assert result.p_value == pytest.approx(_exact_two_sided(a, b))


def test_permutation_test_randomized_on_larger_groups():
    rng = np.random.default_rng(5)
    a, b = rng.normal(10, 1, 10), rng.normal(0, 1, 10)
    result = permutation_test(a, b)
    assert not result.exact and result.permutations == PERMUTATIONS
    assert result.p_value == pytest.approx(1 / (PERMUTATIONS + 1) * 2, rel=0.01)  # nothing as extreme: the floor
    assert permutation_test(a, b, seed=1).p_value == result.p_value
    assert "random, 20 000 permutations" in str(result)


def test_permutation_test_null_difference():
    # H0: mean(a) - mean(b) = delta. a is b shifted by exactly 10: no evidence against delta = 10
    b = [1.0, 2.0, 4.0, 7.0]
    a = [value + 10.0 for value in b]
    assert permutation_test(a, b, delta=10.0).p_value == pytest.approx(1.0)
    # against delta = 0 every run of a is above every run of b: the most extreme of C(8, 4) = 70 splits
    assert permutation_test(a, b, delta=0.0).p_value == pytest.approx(2 / 70)


def test_sign_flip_test_by_hand_and_by_enumeration():
    # [1, 2, 3] against 0: 8 sign patterns; only (+, +, +) reaches the observed mean 2, two-sided 2/8
    result = sign_flip_test([1.0, 2.0, 3.0], 0.0)
    assert result.p_value == pytest.approx(0.25) and result.exact and result.permutations == 8
    values, bound = np.array([-3.0, 0.5, -1.2, -2.0, -0.4, 0.1]), 0.2
    centred = values - bound
    null = np.array([np.mean(np.array(signs) * centred) for signs in product((1, -1), repeat=len(values))])
    observed = centred.mean()
    expected = min(1.0, 2 * min(np.mean(null >= observed - 1e-12), np.mean(null <= observed + 1e-12)))
    assert sign_flip_test(values, bound).p_value == pytest.approx(expected)


def test_figure_style_intervals_still_work():
    interval = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert interval.mean == 2.5 and interval.low < 2.5 < interval.high and interval.n == 4


def test_tests_with_too_few_runs_have_no_p_value():
    assert np.isnan(permutation_test([1.0], [2.0, 3.0]).p_value)
    assert permutation_test([1.0], [2.0, 3.0]).statistic == pytest.approx(-1.5)
    assert np.isnan(permutation_test([], [2.0, 3.0]).statistic)
    assert np.isnan(sign_flip_test([4.0], 1.0).p_value) and sign_flip_test([4.0], 1.0).statistic == 3.0
