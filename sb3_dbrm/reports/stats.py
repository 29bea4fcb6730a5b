"""Confidence intervals by bootstrap over seeds, through scipy's maintained implementation."""

from dataclasses import dataclass

import numpy as np
from scipy import stats

from sb3_dbrm.common.evaluation import bootstrap_ci

N_RESAMPLES = 1_000  # thesis: "95% confidence interval for the mean using 1000 bootstrap samples"
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A mean and its bootstrap confidence interval (NaN bounds when fewer than two values)."""

    mean: float
    low: float
    high: float
    n: int

    def __str__(self) -> str:
        if np.isnan(self.low):
            return f"{self.mean:.1f} (n={self.n})"
        return f"{self.mean:.1f} [{self.low:.1f}, {self.high:.1f}]"


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def mean_ci(values: np.ndarray | list[float], seed: int = 0) -> Interval:
    """
    The mean of ``values`` and its 95% percentile-bootstrap interval (1 000 resamples).

    :param values: one value per independent run (seed)
    :param seed: seed of the resampling
    :return: the interval
    """
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if len(values) < 2:
        mean = float(values.mean()) if len(values) else float("nan")
        return Interval(mean, float("nan"), float("nan"), len(values))
    low, high = bootstrap_ci(values, n_resamples=N_RESAMPLES, confidence_level=CONFIDENCE, seed=seed)
    return Interval(float(values.mean()), low, high, len(values))


def difference_ci(a: np.ndarray | list[float], b: np.ndarray | list[float], seed: int = 0) -> Interval:
    """
    mean(a) - mean(b) and its 95% percentile-bootstrap interval, resampling each group independently.

    :param a: one value per run of the first group
    :param b: one value per run of the second group
    :param seed: seed of the resampling
    :return: the interval of the difference
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    a, b = a[~np.isnan(a)], b[~np.isnan(b)]
    if len(a) < 2 or len(b) < 2:
        mean = float(a.mean() - b.mean()) if len(a) and len(b) else float("nan")
        return Interval(mean, float("nan"), float("nan"), min(len(a), len(b)))
    result = stats.bootstrap(
        (a, b),
        _mean_difference,
        n_resamples=N_RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = result.confidence_interval
    return Interval(float(a.mean() - b.mean()), float(ci.low), float(ci.high), min(len(a), len(b)))
