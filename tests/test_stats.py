"""Leaderboard statistics against hand-computed values and exact enumeration."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from offbench.report import stats


def test_iqm_hand_computed():
    # n = 4: the 25%-trimmed mean, mean(2, 3)
    assert stats.iqm([100.0, 1.0, 3.0, 2.0]) == pytest.approx(2.5)
    # n = 5: masses 0.2 each; x(2), x(3), x(4) overlap [0.25, 0.75] by 0.15, 0.2, 0.15
    assert stats.iqm([1.0, 2.0, 3.0, 4.0, 100.0]) == pytest.approx(0.3 * 2 + 0.4 * 3 + 0.3 * 4)
    # n = 6: half of x(2), all of x(3) and x(4), half of x(5): (0 + 0 + 10 + 5) / 3
    assert stats.iqm([0, 0, 0, 10, 10, 10]) == pytest.approx(5.0)
    assert stats.iqm([1, 2, 3, 4, 5, 60]) == pytest.approx((0.5 * 2 + 3 + 4 + 0.5 * 5) / 3)
    assert stats.iqm([7.0]) == 7.0
    assert stats.iqm([3.0, 3.0, 3.0]) == pytest.approx(3.0)


def test_iqm_of_a_score_matrix_pools_or_goes_per_column():
    m = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [100.0, 40.0]])
    # pooled, sorted: 1 2 3 10 20 30 40 100 -> middle four 3 10 20 30
    assert stats.iqm(m) == pytest.approx((3 + 10 + 20 + 30) / 4)
    np.testing.assert_allclose(stats.iqm(m, axis=0), [2.5, 25.0])
    with pytest.raises(ValueError):
        stats.iqm([])


def test_stratified_bootstrap_keeps_each_task_intact():
    # runs x tasks: task 0 always scores 0, task 1 always 10. Resampling seeds within
    # each task keeps three 0s and three 10s in every sample: IQM is always 5 exactly.
    m = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]])
    assert stats.stratified_bootstrap_ci(m) == (5.0, 5.0)
    # the same scores as one stratum mix the tasks and give a wide interval
    lo, hi = stats.stratified_bootstrap_ci(m.T.ravel())
    assert lo < 5.0 < hi
    # a list of per-task vectors of different lengths is accepted too
    assert stats.stratified_bootstrap_ci([[0.0, 0.0], [10.0, 10.0, 10.0, 10.0]],
                                         statistic=stats.mean) == (pytest.approx(20 / 3),) * 2


@pytest.mark.parametrize("name", ["mean", "iqm"])
def test_bootstrap_ci_matches_exact_enumeration(name):
    """All 5^5 resamples of 5 seeds, enumerated: the exact 2.5% / 97.5% quantiles."""
    statistic = getattr(stats, name)
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    every = np.array([statistic(x[list(i)]) for i in itertools.product(range(5), repeat=5)])
    values, counts = np.unique(np.round(every, 9), return_counts=True)
    cdf = np.cumsum(counts) / counts.sum()
    exact = (values[np.searchsorted(cdf, 0.025)], values[np.searchsorted(cdf, 0.975)])
    # hand check of the mean's lower end: P(mean < 0.8) = P(sum <= 3) = 56/3125 < 2.5%
    if name == "mean":
        assert exact == (pytest.approx(0.8), pytest.approx(3.2))
    ci = stats.stratified_bootstrap_ci(x, statistic=statistic, reps=20000)
    assert ci == (pytest.approx(exact[0]), pytest.approx(exact[1]))


def test_bootstrap_is_reproducible_and_seeded():
    x = [1.0, 5.0, 2.0, 8.0, 3.0]
    assert stats.stratified_bootstrap_ci(x) == stats.stratified_bootstrap_ci(x)
    one, two = (stats.bootstrap_distribution(x, seed=s, reps=50) for s in (1, 2))
    assert one.shape == (50,) and not np.array_equal(one, two)


def test_probability_of_improvement_counts_ties_half():
    # pairs (a, b): 1 beats 0; 2 ties 2, 2 and beats 0; 3 beats all -> (1 + 2 + 3) / 9
    assert stats.probability_of_improvement([1, 2, 3], [2, 2, 0]) == pytest.approx(6 / 9)
    a, b = [0.3, 0.9, 0.5, 0.5], [0.5, 0.1, 0.7]
    assert stats.probability_of_improvement(a, b) + stats.probability_of_improvement(
        b, a) == pytest.approx(1.0)
    assert stats.probability_of_improvement([5, 6], [1, 2]) == 1.0
    assert stats.probability_of_improvement([1, 1], [1]) == 0.5


def test_difference_ci():
    assert stats.difference_ci([5, 5, 5], [2, 2]) == (3.0, 3.0)
    # a resampled from {0, 10} (2 seeds): mean in {0, 5, 10} w.p. 1/4, 1/2, 1/4
    assert stats.difference_ci([0.0, 10.0], [0.0]) == (0.0, 10.0)


def test_moving_average_trailing_and_shrinking():
    np.testing.assert_allclose(stats.moving_average([1, 2, 3, 4, 5], 3), [1, 1.5, 2, 3, 4])
    np.testing.assert_allclose(stats.moving_average([4, 2, 9], 1), [4, 2, 9])
    np.testing.assert_allclose(stats.moving_average([2, 4, 6], 10), [2, 3, 4])
    with pytest.raises(ValueError):
        stats.moving_average([1.0], 0)


def test_mean_std_uses_sample_std():
    assert stats.mean_std([1.0, 3.0]) == (2.0, pytest.approx(np.sqrt(2.0)))
    assert stats.mean_std([4.0]) == (4.0, None)


@pytest.mark.parametrize("reps", [0, 99, 100_001, 10**9, True, 2.5])
def test_bootstrap_size_is_bounded(reps):
    from offbench.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="--reps must be from 100 to 100000"):
        stats.check_reps(reps)


def test_bootstrap_size_bounds_are_inclusive():
    stats.check_reps(stats.MIN_REPS)
    stats.check_reps(stats.MAX_REPS)


def test_centred_moving_average_ends_at_the_last_evaluation():
    # 3 evaluations, window 5: the window shrinks to the point itself at both ends
    np.testing.assert_allclose(stats.centred_moving_average([0, 36, 72], 5), [0, 36, 72])
    # the trailing average these curves used to draw ended at 36, half the final score
    assert stats.moving_average([0, 36, 72], 5)[-1] == 36.0
    # k = min(1, i, n - 1 - i): y1 = mean(1, 5, 3), y2 = mean(5, 3, 7), y3 = mean(3, 7, 9)
    np.testing.assert_allclose(stats.centred_moving_average([1, 5, 3, 7, 9], 3),
                               [1, 3, 5, 19 / 3, 9])
    np.testing.assert_allclose(stats.centred_moving_average([4, 2, 9], 1), [4, 2, 9])
    assert stats.centred_moving_average([], 3).size == 0
    with pytest.raises(ValueError):
        stats.centred_moving_average([1.0], 0)


def test_stratified_difference_keeps_each_task_and_each_side_apart():
    # Degenerate: every resample of either side is the same, so is the difference.
    assert stats.stratified_difference_ci([[5.0, 5.0], [5.0]], [[3.0], [3.0, 3.0]],
                                          statistic=stats.mean) == (2.0, 2.0)
    # Stratified: each task's seeds stay in their task, so the pooled IQM of
    # [0, 0 | 10, 10] is 5 in every resample and the difference of equal sides is 0.
    tasks = [[0.0, 0.0], [10.0, 10.0]]
    assert stats.stratified_difference_ci(tasks, tasks) == (0.0, 0.0)
    # Known interval: mean of two resampled seeds [0, 1] is 0, 1/2 or 1 (1/4, 1/2, 1/4)
    # against a constant 0: the 95% percentile interval is [0, 1].
    assert stats.stratified_difference_ci([[0.0, 1.0]], [[0.0]], statistic=stats.mean,
                                          reps=20000) == (0.0, 1.0)
    with pytest.raises(ValueError, match="same tasks"):
        stats.stratified_difference_ci([[1.0], [2.0]], [[1.0]])
