"""
Statistics over seeds: the thesis's figure style, and the few-run methods that decide claims.

Figures and tables keep the thesis's style: the mean over seeds with its 95% percentile-bootstrap CI
(:func:`mean_ci`, :func:`difference_ci`, 1 000 resamples, through ``scipy.stats.bootstrap``).

Claims (:mod:`sb3_dbrm.reports.claims`) are decided with methods made for comparisons over few runs, after
Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS 2021) and its
library ``rliable``, whose definitions these follow:

- :func:`iqm`: the interquartile mean, the mean of the middle 50% of all runs' scores (``rliable.metrics.aggregate_iqm``:
  ``scipy.stats.trim_mean(scores, 0.25, axis=None)``);
- :func:`stratified_bootstrap_ci`: a percentile-bootstrap CI that resamples runs with replacement within each task
  (stratum) and each group independently (``rliable.library.StratifiedBootstrap``);
- :func:`probability_of_improvement`: P(X > Y) + P(X = Y) / 2 for a random run of X and one of Y, averaged over tasks,
  the Mann-Whitney U statistic over ``n * m`` (``rliable.metrics.probability_of_improvement``);
- :func:`performance_profile`: the fraction of runs whose score exceeds each threshold (``rliable``'s score
  distributions);

and with a permutation test of the difference of two groups' means (:func:`permutation_test`; one group against a
bound: :func:`sign_flip_test`), exact when the permutations are few, through ``scipy.stats.permutation_test``.

``rliable`` itself (1.2.0) is not a dependency: it pins ``arch < 8``, and ``arch`` 7 does not import with pandas 3
(it calls pandas' private ``deprecate_kwarg`` with the pandas 2 signature). The functions here are small, vectorized
over the resamples, and tested against hand-computed values and scipy's estimators.

Scores are arrays of shape ``(runs,)`` or ``(runs, tasks)``; NaN runs are dropped from 1-D arrays.
"""

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from math import comb

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from sb3_dbrm.common.evaluation import bootstrap_ci

N_RESAMPLES = 1_000  # thesis: "95% confidence interval for the mean using 1000 bootstrap samples"
CONFIDENCE = 0.95
# Resamples of the bootstrap CIs that decide claims (rliable's defaults: 50 000 for CIs, 2 000 for profiles)
DECISION_RESAMPLES = 10_000
# Permutations of the permutation tests: exact when a test has at most this many, else this many random ones
PERMUTATIONS = 20_000
_CHUNK = 1_000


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


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its stratified-bootstrap confidence interval (NaN bounds when a group has one run)."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        if np.isnan(self.low):
            return f"{self.value:.4g}"
        return f"{self.value:.4g} [{self.low:.4g}, {self.high:.4g}]"


@dataclass(frozen=True)
class PermutationResult:
    """
    A permutation test's outcome.

    :param statistic: the observed statistic (difference of means, or mean minus the bound), before any shift
    :param p_value: two-sided p-value
    :param exact: whether the null distribution enumerated every permutation
    :param permutations: the number of permutations in the null distribution
    """

    statistic: float
    p_value: float
    exact: bool
    permutations: int

    def __str__(self) -> str:
        if np.isnan(self.p_value):
            return "p = n/a (too few runs)"
        count = f"{self.permutations:,}".replace(",", " ")
        return f"p = {self.p_value:.2g} ({'exact' if self.exact else 'random'}, {count} permutations)"


def _clean(values: ArrayLike) -> np.ndarray:
    """A float array of one group's scores, ``(runs, tasks)``; NaN runs dropped from a 1-D array."""
    array = np.asarray(values, dtype=float)
    if array.ndim == 1:
        array = array[~np.isnan(array)][:, None]
    if array.ndim != 2:
        raise ValueError(f"scores must have shape (runs,) or (runs, tasks), not {array.shape}")
    return array


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def _iqm(scores: np.ndarray) -> np.ndarray:
    # The interquartile mean over the last two axes (runs, tasks), batched over any leading axes; trims as
    # scipy.stats.trim_mean: int(0.25 * n) values from each end
    flat = np.sort(scores.reshape(*scores.shape[:-2], -1), axis=-1)
    cut = int(0.25 * flat.shape[-1])
    return flat[..., cut : flat.shape[-1] - cut].mean(axis=-1)


def _probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    # Per task, the fraction of (run of x, run of y) pairs where x wins, ties counting a half; mean over tasks
    xs, ys = x[..., :, None, :], y[..., None, :, :]
    wins = (xs > ys).mean(axis=(-3, -2)) + 0.5 * (xs == ys).mean(axis=(-3, -2))
    return wins.mean(axis=-1)


def iqm(scores: ArrayLike) -> float:
    """
    The interquartile mean: the mean of the middle 50% of all scores (``int(n / 4)`` trimmed from each end).

    :param scores: ``(runs,)`` or ``(runs, tasks)``
    :return: the IQM (NaN for no scores)
    """
    array = _clean(scores)
    return float(_iqm(array)) if array.size else float("nan")


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """
    P(X > Y) + P(X = Y) / 2 for a random run of X and a random run of Y, averaged over tasks: per task the
    Mann-Whitney U statistic of ``x`` over ``n_x * n_y``.

    :param x: ``(runs_x,)`` or ``(runs_x, tasks)``
    :param y: ``(runs_y,)`` or ``(runs_y, tasks)``
    :return: the probability (NaN when a group is empty)
    """
    xs, ys = _clean(x), _clean(y)
    return float(_probability_of_improvement(xs, ys)) if xs.size and ys.size else float("nan")


def _stratified_bootstrap(
    statistic: Callable[..., np.ndarray], groups: list[np.ndarray], n_resamples: int, confidence: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with warnings.catch_warnings():  # an empty group: NaN, without numpy's "mean of empty slice"
        warnings.simplefilter("ignore", RuntimeWarning)
        point = np.asarray(statistic(*groups), dtype=float)
    if any(len(group) < 2 for group in groups):
        return point, np.full_like(point, np.nan), np.full_like(point, np.nan)
    rng = np.random.default_rng(seed)
    chunks = []
    for start in range(0, n_resamples, _CHUNK):  # in chunks, so that pairwise statistics stay small in memory
        size = min(_CHUNK, n_resamples - start)
        resampled = []
        for group in groups:
            runs, tasks = group.shape
            # independently per task: a resample draws `runs` runs with replacement from each task's own runs
            index = rng.integers(0, runs, size=(size, runs, tasks))
            resampled.append(group[index, np.arange(tasks)])
        chunks.append(np.asarray(statistic(*resampled), dtype=float))
    replicates = np.concatenate(chunks)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail], axis=0)
    return point, low, high


def stratified_bootstrap_ci(
    statistic: Callable[..., np.ndarray],
    *groups: ArrayLike,
    n_resamples: int = DECISION_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> Estimate:
    """
    A statistic of one or more groups and its percentile-bootstrap CI, resampling runs within each task of each group.

    :param statistic: a function of the groups' score arrays, batched: it takes arrays of shape
        ``(..., runs, tasks)`` and returns shape ``(...)``, e.g. ``lambda x, y: iqm_of(x) - iqm_of(y)``
    :param groups: each ``(runs,)`` or ``(runs, tasks)``
    :param n_resamples: bootstrap resamples
    :param confidence: confidence level of the interval
    :param seed: seed of the resampling
    :return: the estimate on the data and its interval (NaN bounds when a group has fewer than two runs)
    """
    point, low, high = _stratified_bootstrap(statistic, [_clean(group) for group in groups], n_resamples, confidence, seed)
    return Estimate(float(point), float(low), float(high))


def iqm_ci(scores: ArrayLike, seed: int = 0, n_resamples: int = DECISION_RESAMPLES) -> Estimate:
    """
    The IQM and its 95% stratified-bootstrap CI.

    :param scores: ``(runs,)`` or ``(runs, tasks)``
    :param seed: seed of the resampling
    :param n_resamples: bootstrap resamples
    :return: the estimate
    """
    return stratified_bootstrap_ci(_iqm, scores, n_resamples=n_resamples, seed=seed)


def iqm_difference_ci(a: ArrayLike, b: ArrayLike, seed: int = 0, n_resamples: int = DECISION_RESAMPLES) -> Estimate:
    """
    IQM(a) - IQM(b) and its 95% stratified-bootstrap CI, the two groups resampled independently.

    :param a: the first group's scores
    :param b: the second group's scores
    :param seed: seed of the resampling
    :param n_resamples: bootstrap resamples
    :return: the estimate
    """
    return stratified_bootstrap_ci(lambda x, y: _iqm(x) - _iqm(y), a, b, n_resamples=n_resamples, seed=seed)


def probability_of_improvement_ci(
    x: ArrayLike, y: ArrayLike, seed: int = 0, n_resamples: int = DECISION_RESAMPLES
) -> Estimate:
    """
    :func:`probability_of_improvement` of ``x`` over ``y`` and its 95% stratified-bootstrap CI.

    :param x: the first group's scores
    :param y: the second group's scores
    :param seed: seed of the resampling
    :param n_resamples: bootstrap resamples
    :return: the estimate
    """
    return stratified_bootstrap_ci(_probability_of_improvement, x, y, n_resamples=n_resamples, seed=seed)


def performance_profile(
    scores: ArrayLike,
    taus: ArrayLike,
    seed: int = 0,
    n_resamples: int = 2_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The run-score distribution: for each threshold, the fraction of runs scoring above it, with 95% CIs.

    :param scores: ``(runs,)`` or ``(runs, tasks)``
    :param taus: thresholds
    :param seed: seed of the resampling
    :param n_resamples: bootstrap resamples (rliable's default for profiles: 2 000)
    :return: ``(fractions, low, high)``, each of the shape of ``taus`` (NaN bounds for fewer than two runs)
    """
    thresholds = np.asarray(taus, dtype=float)

    def above(x: np.ndarray) -> np.ndarray:
        return (x[..., None] > thresholds).mean(axis=(-3, -2))

    return _stratified_bootstrap(above, [_clean(scores)], n_resamples, CONFIDENCE, seed)


def _permutation_p(
    data: tuple[np.ndarray, ...], statistic: Callable, kind: str, seed: int, alternative: str = "two-sided"
) -> tuple[float, int]:
    # scipy enumerates every permutation when there are at most n_resamples of them
    result = stats.permutation_test(
        data,
        statistic,
        permutation_type=kind,
        vectorized=True,
        n_resamples=PERMUTATIONS,
        alternative=alternative,
        rng=np.random.default_rng(seed),
    )
    return float(result.pvalue), int(result.null_distribution.size)


def permutation_test(
    a: ArrayLike, b: ArrayLike, delta: float = 0.0, seed: int = 0, alternative: str = "two-sided"
) -> PermutationResult:
    """
    Permutation test of H0: mean(a) - mean(b) = ``delta`` (the runs of ``a - delta`` and ``b`` exchangeable),
    on the difference of means. Exact (every split of the pooled runs into groups of the two sizes) when there are at
    most :data:`PERMUTATIONS` splits, else :data:`PERMUTATIONS` random ones. The two-sided p-value is twice the
    smaller one-sided one, at most 1 (``scipy.stats.permutation_test``).

    :param a: one value per run of the first group
    :param b: one value per run of the second group
    :param delta: the difference under the null hypothesis
    :param seed: seed of the random permutations
    :param alternative: ``two-sided``, ``greater`` (H1: the difference above ``delta``) or ``less``
    :return: the test's outcome (NaN p-value when a group has fewer than two runs)
    """
    x, y = _clean(a)[:, 0], _clean(b)[:, 0]
    if len(x) < 2 or len(y) < 2:
        statistic = float(x.mean() - y.mean()) if len(x) and len(y) else float("nan")
        return PermutationResult(statistic, float("nan"), True, 0)
    count = comb(len(x) + len(y), len(x))
    p_value, size = _permutation_p((x - delta, y), _mean_difference, "independent", seed, alternative)
    return PermutationResult(float(x.mean() - y.mean()), p_value, count <= PERMUTATIONS, size)


def sign_flip_test(values: ArrayLike, bound: float, seed: int = 0, alternative: str = "two-sided") -> PermutationResult:
    """
    One-sample permutation test of H0: the values are symmetric about ``bound``, on their mean: the null
    distribution flips the sign of each ``value - bound``. Exact when ``2 ** n`` is at most :data:`PERMUTATIONS`.
    Paired runs: the per-pair differences against 0.

    :param values: one value per run
    :param bound: the value under the null hypothesis
    :param seed: seed of the random sign flips
    :param alternative: ``two-sided``, ``greater`` (H1: the mean above ``bound``) or ``less``
    :return: the test's outcome; ``statistic`` is ``mean(values) - bound`` (NaN p-value for fewer than two runs)
    """
    x = _clean(values)[:, 0]
    if len(x) < 2:
        return PermutationResult(float(x.mean() - bound) if len(x) else float("nan"), float("nan"), True, 0)
    count = 2 ** len(x)
    p_value, size = _permutation_p((x - bound,), lambda z, axis=-1: np.mean(z, axis=axis), "samples", seed, alternative)
    return PermutationResult(float(x.mean() - bound), p_value, count <= PERMUTATIONS, size)


def mean_ci(values: ArrayLike, seed: int = 0) -> Interval:
    """
    The mean of ``values`` and its 95% percentile-bootstrap interval (1 000 resamples).

    :param values: one value per independent run (seed)
    :param seed: seed of the resampling
    :return: the interval
    """
    array = np.asarray(values, dtype=float)
    array = array[~np.isnan(array)]
    if len(array) < 2:
        mean = float(array.mean()) if len(array) else float("nan")
        return Interval(mean, float("nan"), float("nan"), len(array))
    low, high = bootstrap_ci(array, n_resamples=N_RESAMPLES, confidence_level=CONFIDENCE, seed=seed)
    return Interval(float(array.mean()), low, high, len(array))


def difference_ci(a: ArrayLike, b: ArrayLike, seed: int = 0) -> Interval:
    """
    mean(a) - mean(b) and its 95% percentile-bootstrap interval, resampling each group independently.

    :param a: one value per run of the first group
    :param b: one value per run of the second group
    :param seed: seed of the resampling
    :return: the interval of the difference
    """
    x, y = _clean(a)[:, 0], _clean(b)[:, 0]
    if len(x) < 2 or len(y) < 2:
        mean = float(x.mean() - y.mean()) if len(x) and len(y) else float("nan")
        return Interval(mean, float("nan"), float("nan"), min(len(x), len(y)))
    result = stats.bootstrap(
        (x, y),
        _mean_difference,
        n_resamples=N_RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = result.confidence_interval
    return Interval(float(x.mean() - y.mean()), float(ci.low), float(ci.high), min(len(x), len(y)))
