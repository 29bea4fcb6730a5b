"""Claim rules and confidence intervals, on synthetic data whose answer is known."""

import numpy as np
import pytest

# the claim rules (greater, not_worse, below, all_of) are tested in tests/test_claims.py
from sb3_dbrm.reports.claims import REPRODUCED
from sb3_dbrm.reports.stats import difference_ci, mean_ci


def test_mean_ci_covers_the_mean_and_shrinks_with_more_data():
    rng = np.random.default_rng(0)
    small, large = rng.normal(10, 2, size=5), rng.normal(10, 2, size=500)
    small_ci, large_ci = mean_ci(small), mean_ci(large)
    assert small_ci.low < small.mean() < small_ci.high
    assert large_ci.high - large_ci.low < small_ci.high - small_ci.low
    # The standard error of the mean of 500 N(10, 2) draws is 0.09: a 95% interval is about ±0.18
    assert large_ci.high - large_ci.low == pytest.approx(2 * 1.96 * 2 / np.sqrt(500), rel=0.25)


def test_mean_ci_is_seeded():
    values = [1.0, 4.0, 2.0, 8.0]
    assert mean_ci(values, seed=3) == mean_ci(values, seed=3)


def test_ci_with_too_few_values_is_nan():
    interval = mean_ci([3.0])
    assert interval.mean == 3.0 and np.isnan(interval.low) and interval.n == 1


def test_constant_values_give_a_point_interval():
    interval = mean_ci([2.0, 2.0, 2.0])
    assert interval.low == interval.high == 2.0


def test_difference_ci_sign():
    interval = difference_ci([10.0, 11.0, 12.0, 10.5], [1.0, 2.0, 1.5, 0.5])
    assert interval.low > 0 and interval.mean == pytest.approx(9.625)


def test_chain_report_reproduces_the_drift_and_renders(tmp_path):
    from sb3_dbrm.reports.chain import chain_figure, chain_tables_markdown, chain_verdict, run_chain

    result = run_chain(n_iters=60)
    verdict = chain_verdict(result)
    assert verdict.verdict == REPRODUCED
    assert "L" in result.greedy("dbrm") and result.greedy("q_learning") == "RRRRR"
    # The rule can fail: with a tolerance no method meets, Q-learning is not "within" it
    assert chain_verdict(result, tolerance=1e-9).verdict != REPRODUCED
    markdown = chain_tables_markdown(result)
    assert "| 60 |" in markdown and "Q-learning" in markdown
    chain_figure(result, tmp_path / "chain.png")
    assert (tmp_path / "chain.png").stat().st_size > 10_000
