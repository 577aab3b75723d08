"""Statistics for reporting RL results over few seeds (pure numpy and scipy).

Follows Agarwal et al., "Deep RL at the edge of the statistical precipice" (NeurIPS 2021), whose
rliable library lays scores out as [runs, tasks]: the interquartile mean (IQM), stratified
percentile-bootstrap confidence intervals and the probability of improvement. Plus Student-t
intervals for held-out returns [tasks, episodes] that treat a task's episodes as one sample.

The bootstraps resample in numpy (not `scipy.stats.bootstrap`, which cannot stratify by task):
`stratified_resample_indices` draws every index from `np.random.default_rng(seed)`, so a result
is a deterministic function of its inputs and seed. Intervals are percentile intervals
(`np.percentile`, linear interpolation) of the resampled statistic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy import stats

DEFAULT_RESAMPLES = 10_000


class Interval(NamedTuple):
    """A point estimate and the bounds of its confidence interval."""

    estimate: float
    low: float
    high: float


def _array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric") from None
    if a.size == 0:
        raise ValueError(f"{name} is empty")
    return a


def _scores(x, name: str, min_runs: int = 1) -> np.ndarray:
    """float64 [runs, tasks] (a 1-D [runs] is one task), finite, with at least `min_runs` runs."""
    a = _array(x, name)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be shaped [runs, tasks] or [runs], got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    if a.shape[0] < min_runs:
        raise ValueError(f"{name} has {a.shape[0]} run(s); a bootstrap over runs needs at least {min_runs}")
    return a


def _check_bootstrap(confidence: float, resamples: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)) or resamples < 1:
        raise ValueError(f"resamples must be an integer >= 1, got {resamples!r}")


def _percentiles(values: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """The percentile interval of resampled statistics along axis 0."""
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(values, [tail, 100.0 - tail], axis=0)
    return low, high


def mean_and_half_width(values, confidence: float = 0.95) -> tuple[float, float]:
    """Sample mean of `values` (any shape, flattened) and the half-width of its Student-t
    confidence interval, treating every entry as an independent sample; (nan, nan) when empty,
    nan half-width for one value."""
    x = np.asarray(values, dtype=np.float64).ravel()
    n = x.size
    if n == 0:
        return math.nan, math.nan
    mean = float(x.mean())
    if n < 2:
        return mean, math.nan
    sem = float(x.std(ddof=1)) / math.sqrt(n)
    return mean, float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * sem


def per_task_mean_and_ci(returns, confidence: float = 0.95) -> tuple[float, float]:
    """Mean held-out return and its Student-t half-width with the task as the sample unit.

    `returns` is [tasks, episodes]. Each task's episodes are averaged first (they share the
    task, so they are correlated); the half-width runs over the `tasks` task means (n = tasks,
    nan for one task). Returns (mean over tasks, half-width) as floats; a NaN return gives NaN.
    """
    a = _array(returns, "returns")
    if a.ndim != 2:
        raise ValueError(f"returns must be shaped [tasks, episodes], got shape {a.shape}")
    return mean_and_half_width(a.mean(axis=1), confidence)


def interquartile_mean(x) -> float:
    """The interquartile mean (IQM) of all entries of `x` (any shape, e.g. [runs, tasks]).

    rliable's definition, `scipy.stats.trim_mean(x, 0.25, axis=None)`: sort the n values, drop
    floor(n / 4) from each end and average the rest (so for n < 4 it is the plain mean, and
    for n = 10 the mean of the 6 middle values).
    """
    a = _array(x, "x")
    if not np.isfinite(a).all():
        raise ValueError("x holds NaN or infinite values")
    return float(stats.trim_mean(a, 0.25, axis=None))


def stratified_resample_indices(runs: int, tasks: int, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Run indices [resamples, runs, tasks], drawn uniformly with replacement from 0..runs-1
    independently for each resample and task: resample b of task t takes runs
    indices[b, :, t] of that task, so every resample keeps `runs` runs per task."""
    return rng.integers(0, runs, size=(resamples, runs, tasks))


def _indices_for(scores: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """`stratified_resample_indices` for scores [runs, tasks]."""
    runs, tasks = scores.shape
    return stratified_resample_indices(runs, tasks, resamples, rng)


def _resample(scores: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """scores [runs, tasks] resampled by indices [B, runs, tasks] -> [B, runs, tasks]."""
    return scores[indices, np.arange(scores.shape[1])]


def stratified_bootstrap_ci(
    scores,
    statistic: Callable[[np.ndarray], float],
    confidence: float = 0.95,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
) -> Interval:
    """Percentile-bootstrap confidence interval of `statistic` over runs, stratified by task.

    `scores` is [runs, tasks] (or [runs]: one task, the ordinary bootstrap over seeds), with at
    least 2 runs; `statistic` maps a [runs, tasks] array to a float. Each resample redraws the
    runs of every task with replacement, independently per task (rliable's stratified
    bootstrap; indices from `stratified_resample_indices` with `np.random.default_rng(seed)`).
    Returns Interval(statistic(scores), low, high).
    """
    a = _scores(scores, "scores", min_runs=2)
    _check_bootstrap(confidence, resamples)
    indices = _indices_for(a, resamples, np.random.default_rng(seed))
    values = np.array([float(statistic(s)) for s in _resample(a, indices)])
    low, high = _percentiles(values, confidence)
    return Interval(float(statistic(a)), float(low), float(high))


def interquartile_mean_ci(
    scores, confidence: float = 0.95, resamples: int = DEFAULT_RESAMPLES, seed: int = 0
) -> Interval:
    """`stratified_bootstrap_ci(scores, interquartile_mean, ...)`, the same numbers, with the
    IQM of all resamples computed in one vectorized call."""
    a = _scores(scores, "scores", min_runs=2)
    _check_bootstrap(confidence, resamples)
    indices = _indices_for(a, resamples, np.random.default_rng(seed))
    values = stats.trim_mean(_resample(a, indices).reshape(resamples, -1), 0.25, axis=1)
    low, high = _percentiles(values, confidence)
    return Interval(interquartile_mean(a), float(low), float(high))


def _improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 per task over all run pairs, averaged over tasks."""
    greater = np.mean(x[:, None, :] > y[None, :, :], axis=(0, 1))
    ties = np.mean(x[:, None, :] == y[None, :, :], axis=(0, 1))
    return float(np.mean(greater + 0.5 * ties))


def _paired_scores(x, y, min_runs: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = _scores(x, "x", min_runs), _scores(y, "y", min_runs)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks, got {a.shape[1]} and {b.shape[1]}")
    return a, b


def probability_of_improvement(x, y) -> float:
    """Probability that algorithm X scores higher than Y on a task, averaged over tasks.

    x is [runs_x, tasks], y [runs_y, tasks] (1-D: one task). Per task, the fraction of the
    runs_x * runs_y pairs with x > y plus half the fraction of ties: the Mann-Whitney U
    statistic of x divided by runs_x * runs_y. Returns a float in [0, 1].
    """
    return _improvement(*_paired_scores(x, y, min_runs=1))


def probability_of_improvement_ci(
    x, y, confidence: float = 0.95, resamples: int = DEFAULT_RESAMPLES, seed: int = 0
) -> Interval:
    """Percentile-bootstrap interval of `probability_of_improvement(x, y)`.

    x [runs_x, tasks] and y [runs_y, tasks], each with at least 2 runs, are resampled
    independently, each stratified by task (from `np.random.default_rng(seed)`: the x indices
    first, then the y indices). Returns Interval(estimate, low, high).
    """
    a, b = _paired_scores(x, y, min_runs=2)
    _check_bootstrap(confidence, resamples)
    rng = np.random.default_rng(seed)
    xs = _resample(a, _indices_for(a, resamples, rng))
    ys = _resample(b, _indices_for(b, resamples, rng))
    values = np.array([_improvement(xr, yr) for xr, yr in zip(xs, ys, strict=True)])
    low, high = _percentiles(values, confidence)
    return Interval(_improvement(a, b), float(low), float(high))


def bootstrap_band(
    curves, confidence: float = 0.95, resamples: int = DEFAULT_RESAMPLES, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point percentile-bootstrap confidence band of the mean learning curve over seeds.

    `curves` is [seeds, points] with at least 2 seeds. A resample draws `seeds` whole curves
    with replacement (indices `stratified_resample_indices(seeds, 1, ...)[:, :, 0]` from
    `np.random.default_rng(seed)`). Returns (mean, low, high), each [points]. A resampled mean
    is a mean of observed values, so the band lies within each point's [min, max] over seeds:
    it never leaves the range of attainable returns, as mean +- t * sem can.
    """
    a = _array(curves, "curves")
    if a.ndim != 2:
        raise ValueError(f"curves must be shaped [seeds, points], got shape {a.shape}")
    a = _scores(a, "curves", min_runs=2)
    _check_bootstrap(confidence, resamples)
    seeds = a.shape[0]
    indices = stratified_resample_indices(seeds, 1, resamples, np.random.default_rng(seed))[:, :, 0]
    counts = np.zeros((resamples, seeds))
    np.add.at(counts, (np.arange(resamples)[:, None], indices), 1.0)
    means = counts @ a / seeds  # [resamples, points], without materializing every resample
    low, high = _percentiles(means, confidence)
    # the matmul may round a constant column's mean a hair outside [min, max]
    return a.mean(axis=0), np.clip(low, a.min(0), a.max(0)), np.clip(high, a.min(0), a.max(0))


def solve_fraction(final_returns, threshold: float) -> float:
    """Fraction of the runs whose final return (`final_returns`, [runs]) is >= `threshold`."""
    a = _array(final_returns, "final_returns")
    if a.ndim != 1:
        raise ValueError(f"final_returns must be shaped [runs], got shape {a.shape}")
    if np.isnan(a).any():
        raise ValueError("final_returns holds NaN values")
    if not math.isfinite(threshold):
        raise ValueError(f"threshold must be finite, got {threshold}")
    return float(np.mean(a >= threshold))
