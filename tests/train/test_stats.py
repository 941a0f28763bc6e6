"""train.stats against synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from train.stats import iqm, iqm_weights, mean, probability_of_improvement, stratified_bootstrap_ci


def test_iqm_of_known_arrays() -> None:
    assert iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm([4.0, 1.0, 3.0, 2.0]) == pytest.approx(2.5)  # mean of 2, 3 (order does not matter)
    # n = 10: the 3rd and 8th smallest values count half (quantile interval [0.25, 0.75])
    x = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9, 1000.0])
    assert iqm(x) == pytest.approx(0.1 * 3 + 0.2 * (4 + 5 + 6 + 7) + 0.1 * 8)
    assert iqm_weights(10).sum() == pytest.approx(1.0)
    # robust to a quarter of outliers, even infinite ones, unlike the mean
    y = np.r_[np.ones(6), np.full(2, np.inf)]
    assert iqm(y) == 1.0 and mean(y) == np.inf
    assert math.isnan(iqm([1.0, np.nan, 2.0, 3.0]))


def test_iqm_matches_scipy_trim_mean_and_broadcasts() -> None:
    rng = np.random.default_rng(0)
    for n in (4, 8, 20, 100):
        x = rng.standard_cauchy(n)
        assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25))
    m = rng.normal(size=(7, 12))
    np.testing.assert_allclose(iqm(m), [iqm(r) for r in m])
    np.testing.assert_allclose(iqm(m, axis=0), [iqm(c) for c in m.T])


def test_bootstrap_ci_covers_the_true_mean_in_most_repetitions() -> None:
    rng = np.random.default_rng(1)
    reps, hits_mean, hits_iqm = 300, 0, 0
    for k in range(reps):
        x = rng.normal(3.0, 2.0, size=30)
        _, lo, hi = stratified_bootstrap_ci(x, mean, n_boot=1000, seed=k)
        hits_mean += lo <= 3.0 <= hi
        _, lo, hi = stratified_bootstrap_ci(x, iqm, n_boot=1000, seed=k)  # symmetric: IQM = mean
        hits_iqm += lo <= 3.0 <= hi
    assert 0.88 <= hits_mean / reps <= 0.99
    assert 0.85 <= hits_iqm / reps <= 0.99


def test_stratified_bootstrap_keeps_the_strata_sizes() -> None:
    # 5 zeros and 15 ones: every stratified resample has mean 0.75, a pooled one would not
    est, lo, hi = stratified_bootstrap_ci([np.zeros(5), np.ones(15)], mean, n_boot=500)
    assert est == lo == hi == pytest.approx(0.75)
    _, lo1, hi1 = stratified_bootstrap_ci(np.r_[np.zeros(5), np.ones(15)], mean, n_boot=500)
    assert lo1 < 0.75 < hi1
    est, lo, hi = stratified_bootstrap_ci([1.0, 2.0, 3.0], mean, n_boot=0)
    assert est == 2.0 and math.isnan(lo) and math.isnan(hi)
    with pytest.raises(ValueError):
        stratified_bootstrap_ci([np.ones(3), np.zeros(0)], mean)


@pytest.mark.parametrize("d", [0.0, 0.5, 1.5])
def test_probability_of_improvement_matches_the_closed_form(d: float) -> None:
    rng = np.random.default_rng(20)
    x = rng.normal(d, 1.0, 20_000)
    y = rng.normal(0.0, 1.0, 20_000)
    truth = sps.norm.cdf(d / math.sqrt(2.0))  # P(X > Y) for X - Y ~ N(d, 2)
    p, _, _ = probability_of_improvement(x, y, n_boot=0)
    assert p == pytest.approx(truth, abs=0.01)  # the estimate's standard deviation is ~0.003
    q, _, _ = probability_of_improvement(x, y, lower_is_better=True, n_boot=0)
    assert q == pytest.approx(1.0 - p)


def test_probability_of_improvement_ties_strata_and_interval() -> None:
    assert probability_of_improvement([1.0, 1.0], [1.0, 1.0], n_boot=0)[0] == 0.5
    assert probability_of_improvement([2.0, 3.0], [1.0, 2.0], n_boot=0)[0] == pytest.approx(0.875)
    # one stratum X always wins, in the other always loses: the mean over strata
    p, _, _ = probability_of_improvement([[5.0, 6.0], [0.0]], [[1.0], [3.0, 4.0]], n_boot=0)
    assert p == 0.5
    rng = np.random.default_rng(3)
    x, y = rng.normal(1.0, 1.0, 15), rng.normal(0.0, 1.0, 15)
    p, lo, hi = probability_of_improvement(x, y, n_boot=500)
    assert 0.0 <= lo <= p <= hi <= 1.0 and hi - lo < 0.6
    with pytest.raises(ValueError):
        probability_of_improvement([[1.0], [2.0]], [[1.0]])
