"""norml.statistics against hand computations and brute-force loops."""

import numpy as np
import pytest
from scipy import stats

from norml.statistics import (
    bootstrap_band,
    interquartile_mean,
    interquartile_mean_ci,
    mean_and_half_width,
    per_task_mean_and_ci,
    probability_of_improvement,
    probability_of_improvement_ci,
    solve_fraction,
    stratified_bootstrap_ci,
)


def percentile_interval(values, confidence=0.95):
    tail = 100 * (1 - confidence) / 2
    return np.percentile(values, tail), np.percentile(values, 100 - tail)


def test_iqm_of_eight_values_is_the_mean_of_their_middle_four():
    x = [9.0, 1.0, 7.0, 3.0, 100.0, 5.0, -50.0, 2.0]  # sorted: -50 1 | 2 3 5 7 | 9 100
    assert interquartile_mean(x) == pytest.approx((2 + 3 + 5 + 7) / 4)
    assert interquartile_mean(np.reshape(x, (4, 2))) == pytest.approx(4.25)  # [runs, tasks]: over all entries


@pytest.mark.parametrize(
    "n, kept", [(10, slice(2, 8)), (7, slice(1, 6)), (5, slice(1, 4)), (3, slice(0, 3)), (1, slice(0, 1))]
)
def test_iqm_drops_floor_n_over_4_from_each_end_as_rliable(n, kept):
    x = np.random.default_rng(n).normal(size=n) * 10
    assert interquartile_mean(x) == pytest.approx(np.sort(x)[kept].mean(), rel=1e-12)
    assert interquartile_mean(x) == pytest.approx(stats.trim_mean(x, 0.25, axis=None), rel=1e-12)


def test_stratified_bootstrap_equals_a_loop_over_the_same_resampling_indices():
    scores = np.random.default_rng(0).normal(size=(5, 3))
    resamples, seed = 300, 11
    indices = np.random.default_rng(seed).integers(0, 5, size=(resamples, 5, 3))
    values = []
    for b in range(resamples):
        resample = np.empty((5, 3))
        for r in range(5):
            for t in range(3):
                resample[r, t] = scores[indices[b, r, t], t]
        values.append(np.median(resample))
    ci = stratified_bootstrap_ci(scores, np.median, resamples=resamples, seed=seed)
    assert ci.estimate == np.median(scores)
    assert (ci.low, ci.high) == pytest.approx(percentile_interval(values), rel=1e-12)


def test_stratified_resamples_keep_every_task_to_its_own_runs_drawn_independently():
    scores = np.array([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0]])  # task 0 holds run r as r, task 1 as 10 (r + 1)
    seen = []
    stratified_bootstrap_ci(scores, lambda s: seen.append(s.copy()) or 0.0, resamples=200, seed=3)
    resamples = seen[:-1]  # the last call is the estimate on the data
    np.testing.assert_array_equal(seen[-1], scores)
    assert len(resamples) == 200
    for s in resamples:
        assert s.shape == (3, 2)  # 3 runs per task in every resample
        assert set(s[:, 0]) <= {0.0, 1.0, 2.0} and set(s[:, 1]) <= {10.0, 20.0, 30.0}
    # runs are drawn per task, not as whole rows: the two tasks' run indices differ somewhere
    assert any(not np.array_equal(s[:, 0], s[:, 1] / 10 - 1) for s in resamples)


def test_one_task_is_the_ordinary_bootstrap_over_seeds():
    x = np.random.default_rng(1).normal(size=6)
    indices = np.random.default_rng(5).integers(0, 6, size=(400, 6))
    expected = percentile_interval(x[indices].mean(axis=1))
    for scores in (x, x[:, None]):
        ci = stratified_bootstrap_ci(scores, np.mean, resamples=400, seed=5)
        assert (ci.low, ci.high) == pytest.approx(expected, rel=1e-12)


def test_bootstrap_ci_of_the_mean_of_normal_data_matches_the_normal_approximation():
    x = np.random.default_rng(2).normal(3.0, 2.0, size=400)
    ci = stratified_bootstrap_ci(x, np.mean, resamples=10_000, seed=0)
    half_width = 1.96 * x.std() / np.sqrt(x.size)
    assert ci.estimate == pytest.approx(x.mean())
    assert ci.low == pytest.approx(x.mean() - half_width, abs=0.05 * half_width)
    assert ci.high == pytest.approx(x.mean() + half_width, abs=0.05 * half_width)


def test_vectorized_iqm_interval_equals_the_generic_one():
    scores = np.random.default_rng(4).exponential(size=(7, 2))
    fast = interquartile_mean_ci(scores, resamples=500, seed=9)
    generic = stratified_bootstrap_ci(scores, interquartile_mean, resamples=500, seed=9)
    assert fast == pytest.approx(generic, rel=1e-12)
    assert fast.low <= fast.estimate <= fast.high


def test_bootstraps_are_deterministic_given_the_seed():
    x, y = np.random.default_rng(6).normal(size=(2, 5, 2))
    assert stratified_bootstrap_ci(x, np.mean, resamples=200, seed=1) == stratified_bootstrap_ci(
        x, np.mean, resamples=200, seed=1
    )
    assert stratified_bootstrap_ci(x, np.mean, resamples=200, seed=1) != stratified_bootstrap_ci(
        x, np.mean, resamples=200, seed=2
    )
    assert probability_of_improvement_ci(x, y, resamples=200, seed=1) == probability_of_improvement_ci(
        x, y, resamples=200, seed=1
    )
    for a, b in zip(bootstrap_band(x, resamples=200, seed=1), bootstrap_band(x, resamples=200, seed=1), strict=True):
        np.testing.assert_array_equal(a, b)


def brute_force_improvement(x, y):
    per_task = []
    for t in range(x.shape[1]):
        wins = 0.0
        for a in x[:, t]:
            for b in y[:, t]:
                wins += 1.0 if a > b else 0.5 if a == b else 0.0
        per_task.append(wins / (x.shape[0] * y.shape[0]))
    return np.mean(per_task)


def test_probability_of_improvement_counts_pairs_and_half_of_the_ties():
    x = np.array([[1.0, 5.0], [2.0, 5.0], [3.0, 0.0]])
    y = np.array([[2.0, 5.0], [2.0, 1.0]])
    # task 0: pairs (1,2) (1,2) lose, (2,2) (2,2) tie, (3,2) (3,2) win -> 3/6;
    # task 1: 5 vs 5 tie x2, 5 vs 1 win x2, 0 loses -> 3/6
    assert probability_of_improvement(x, y) == pytest.approx(0.5)
    assert probability_of_improvement(x, y) == pytest.approx(brute_force_improvement(x, y))
    rng = np.random.default_rng(7)
    x, y = rng.integers(0, 4, size=(5, 3)).astype(float), rng.integers(0, 4, size=(4, 3)).astype(float)  # many ties
    assert probability_of_improvement(x, y) == pytest.approx(brute_force_improvement(x, y))
    u = [stats.mannwhitneyu(x[:, t], y[:, t]).statistic / (5 * 4) for t in range(3)]
    assert probability_of_improvement(x, y) == pytest.approx(np.mean(u))
    assert probability_of_improvement(x, y) + probability_of_improvement(y, x) == pytest.approx(1.0)
    assert probability_of_improvement(x, x) == pytest.approx(0.5)
    assert probability_of_improvement([3.0, 4.0], [1.0, 2.0]) == 1.0  # 1-D: one task


def test_probability_of_improvement_interval_resamples_x_then_y_stratified():
    rng = np.random.default_rng(8)
    x, y = rng.normal(0.5, 1.0, size=(4, 2)), rng.normal(0.0, 1.0, size=(6, 2))
    resamples, seed = 300, 4
    draw = np.random.default_rng(seed)
    ix, iy = draw.integers(0, 4, size=(resamples, 4, 2)), draw.integers(0, 6, size=(resamples, 6, 2))
    columns = np.arange(2)
    values = [brute_force_improvement(x[ix[b], columns], y[iy[b], columns]) for b in range(resamples)]
    ci = probability_of_improvement_ci(x, y, resamples=resamples, seed=seed)
    assert ci.estimate == pytest.approx(brute_force_improvement(x, y))
    assert (ci.low, ci.high) == pytest.approx(percentile_interval(values), rel=1e-12)
    assert 0.0 <= ci.low <= ci.estimate <= ci.high <= 1.0


def test_band_stays_inside_the_attainable_range_where_student_t_leaves_it():
    curves = np.array([[0.0, 500.0, 0.0, 500.0], [0.0, 500.0, 500.0, 500.0], [500.0, 500.0, 0.0, 0.0]])
    mean, low, high = bootstrap_band(curves, resamples=2000, seed=0)
    np.testing.assert_allclose(mean, curves.mean(axis=0))
    assert np.all(low >= curves.min(axis=0)) and np.all(high <= curves.max(axis=0))
    assert np.all(low <= mean) and np.all(mean <= high)
    assert low[1] == high[1] == 500.0  # every seed at 500: no spread
    t_low, t_high = zip(*[(m - h, m + h) for m, h in map(mean_and_half_width, curves.T)], strict=True)
    assert t_low[0] < 0.0 and t_high[2] > 500.0  # the Student-t band leaves [0, 500] on the same data


def test_band_equals_a_loop_over_resampled_whole_curves():
    curves = np.random.default_rng(10).normal(size=(5, 7)).cumsum(axis=1)
    indices = np.random.default_rng(3).integers(0, 5, size=(400, 5))
    means = np.array([curves[i].mean(axis=0) for i in indices])  # [resamples, points]
    mean, low, high = bootstrap_band(curves, resamples=400, seed=3)
    for j in range(7):
        assert (low[j], high[j]) == pytest.approx(percentile_interval(means[:, j]), rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(mean, curves.mean(axis=0))


def test_per_task_interval_is_the_student_t_over_task_means():
    rng = np.random.default_rng(12)
    returns = rng.normal(size=(6, 1)) * 5 + rng.normal(size=(6, 25))  # [tasks, episodes], strong task effect
    task_means = returns.mean(axis=1)
    expected = stats.t.ppf(0.975, 5) * task_means.std(ddof=1) / np.sqrt(6)
    mean, half_width = per_task_mean_and_ci(returns)
    assert mean == pytest.approx(returns.mean()) and half_width == pytest.approx(expected, rel=1e-12)
    assert half_width > 2 * mean_and_half_width(returns)[1]  # n = 150 episodes would claim a far narrower interval
    assert np.isnan(per_task_mean_and_ci([[1.0, 2.0, 3.0]])[1])  # one task: no interval


def test_solve_fraction_counts_returns_at_or_above_the_threshold():
    assert solve_fraction([-1.5, -2.0, -2.5], -2.0) == pytest.approx(2 / 3)
    assert solve_fraction([495.0, 500.0], 495.0) == 1.0
    assert solve_fraction([-np.inf, 0.0], -1.0) == 0.5


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: interquartile_mean([]), "empty"),
        (lambda: interquartile_mean([1.0, np.nan]), "NaN"),
        (lambda: interquartile_mean(["a"]), "numeric"),
        (lambda: stratified_bootstrap_ci(np.zeros((0, 2)), np.mean), "empty"),
        (lambda: stratified_bootstrap_ci(np.zeros((2, 2, 2)), np.mean), "[runs, tasks]"),
        (lambda: stratified_bootstrap_ci([[1.0, 2.0]], np.mean), "at least 2"),
        (lambda: stratified_bootstrap_ci([1.0, 2.0], np.mean, confidence=1.0), "confidence"),
        (lambda: stratified_bootstrap_ci([1.0, 2.0], np.mean, resamples=0), "resamples"),
        (lambda: interquartile_mean_ci([1.0, np.inf]), "infinite"),
        (lambda: probability_of_improvement(np.zeros((3, 2)), np.zeros((3, 3))), "same number of tasks"),
        (lambda: probability_of_improvement([], [1.0]), "x is empty"),
        (lambda: probability_of_improvement_ci([1.0], [1.0, 2.0]), "at least 2"),
        (lambda: bootstrap_band([1.0, 2.0, 3.0]), "[seeds, points]"),
        (lambda: bootstrap_band([[1.0, 2.0]]), "at least 2"),
        (lambda: per_task_mean_and_ci([1.0, 2.0]), "[tasks, episodes]"),
        (lambda: per_task_mean_and_ci(np.zeros((0, 3))), "empty"),
        (lambda: solve_fraction([[1.0]], 0.0), "[runs]"),
        (lambda: solve_fraction([np.nan], 0.0), "NaN"),
    ],
)
def test_bad_input_is_a_value_error_that_says_what_is_wrong(call, words):
    with pytest.raises(ValueError) as error:
        call()
    assert words in str(error.value)
