"""mas_rukf_env.train.study.stats against synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mas_rukf_env.train.study.stats import (
    hierarchical_bootstrap_ci,
    iqm,
    iqm_weights,
    mean,
    probability_of_improvement,
    seed_range,
    stratified_bootstrap_ci,
    wilson_interval,
)
from scipy import stats as sps


def test_iqm_of_known_arrays() -> None:
    assert iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm([4.0, 1.0, 3.0, 2.0]) == pytest.approx(2.5)  # mean of 2, 3 (order does not matter)
    # n = 10: floor(10 / 4) = 2 cut from each end, the 3rd to the 8th smallest count equally
    x = np.array([9, 1000.0, 1, 2, 3, 4, 5, 6, 7, 8])
    assert iqm(x) == pytest.approx((3 + 4 + 5 + 6 + 7 + 8) / 6)
    assert iqm_weights(10).sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(iqm_weights(10) > 0, [False] * 2 + [True] * 6 + [False] * 2)
    # robust to a quarter of outliers, even infinite ones, unlike the mean
    y = np.r_[np.ones(6), np.full(2, np.inf)]
    assert iqm(y) == 1.0 and mean(y) == np.inf
    assert math.isnan(iqm([1.0, np.nan, 2.0, 3.0]))


def test_iqm_matches_scipy_trim_mean_and_broadcasts() -> None:
    rng = np.random.default_rng(0)
    # rliable's IQM; sizes that are not a multiple of 4 are where a quantile-weighted IQM differs
    for n in (1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 15, 4, 8, 20, 37, 100, 201):
        x = rng.standard_cauchy(n)
        assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25), rel=1e-12, abs=1e-12), n
        w = iqm_weights(n)
        assert w.sum() == pytest.approx(1.0) and np.sort(x) @ w == pytest.approx(iqm(x), rel=1e-12, abs=1e-12)
    # the case: n = 10 lognormal values, trim_mean 1.1732 (fractional weights gave 1.1595)
    y = np.random.default_rng(0).lognormal(size=10)
    assert iqm(y) == pytest.approx(sps.trim_mean(y, 0.25)) == pytest.approx(1.1732, abs=1e-4)
    for shape, axis in (((5, 10), 1), ((10, 3), 0), ((2, 7, 6), 1)):
        z = rng.normal(size=shape)
        np.testing.assert_allclose(iqm(z, axis=axis), sps.trim_mean(z, 0.25, axis=axis), rtol=1e-12)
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


def test_wilson_interval_known_values() -> None:
    p, lo, hi = wilson_interval(0, 10)
    assert p == 0.0 and lo == 0.0 and hi == pytest.approx(0.2775, abs=5e-4)  # not [0, 0]
    p, lo, hi = wilson_interval(5, 10)
    assert p == 0.5 and (lo, hi) == pytest.approx((0.2366, 0.7634), abs=5e-4)
    p, lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1.0 - 0.2775, abs=5e-4)
    # the closed form at another z and n: k=3, n=20, z=2.576 (99 %)
    z, n, ph = 2.576, 20, 3 / 20
    c = (ph + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n))
    assert wilson_interval(3, 20, z=z)[1:] == pytest.approx((c - h, c + h))
    # coverage of a binomial proportion (p = 0.2, n = 30) over many draws: close to 95 %
    rng = np.random.default_rng(5)
    ks = rng.binomial(30, 0.2, size=2000)
    cover = np.mean([lo <= 0.2 <= hi for _, lo, hi in (wilson_interval(int(k), 30) for k in ks)])
    assert 0.92 <= cover <= 0.98
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_hierarchical_bootstrap_equals_the_plain_one_for_one_seed() -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(1.0, 0.5, 20)
    for shared in (False, True):
        for stat in (mean, iqm):
            assert hierarchical_bootstrap_ci([x], stat, n_boot=500, seed=3, shared_episodes=shared) == (
                stratified_bootstrap_ci(x, stat, n_boot=500, seed=3)
            )
    strata = [rng.normal(0, 1, 8), rng.normal(2, 1, 12)]  # one seed, two conditions
    assert hierarchical_bootstrap_ci([strata], mean, n_boot=300, seed=1) == stratified_bootstrap_ci(
        strata, mean, n_boot=300, seed=1
    )


def test_hierarchical_bootstrap_is_wider_when_seeds_differ_systematically() -> None:
    rng = np.random.default_rng(11)
    offsets = np.array([0.0, 0.4, 0.8, 1.2, 1.6])  # training seeds that learnt different things
    per_seed = [o + rng.normal(0.0, 0.1, 20) for o in offsets]
    est, lo, hi = hierarchical_bootstrap_ci(per_seed, mean, n_boot=2000, seed=0)
    est_p, lo_p, hi_p = stratified_bootstrap_ci(np.concatenate(per_seed), mean, n_boot=2000, seed=0)
    assert est == pytest.approx(est_p)
    assert hi - lo > 3.0 * (hi_p - lo_p)
    # the seed level dominates: about the bootstrap interval of the 5 seed means
    _, lo_m, hi_m = stratified_bootstrap_ci(offsets, mean, n_boot=2000, seed=0)
    assert 0.7 < (hi - lo) / (hi_m - lo_m) < 1.4
    # seeds that do not differ: about the plain interval
    same = [rng.normal(0.0, 1.0, 20) for _ in offsets]
    _, lo, hi = hierarchical_bootstrap_ci(same, mean, n_boot=2000, seed=0)
    _, lo_p, hi_p = stratified_bootstrap_ci(np.concatenate(same), mean, n_boot=2000, seed=0)
    assert 0.8 < (hi - lo) / (hi_p - lo_p) < 1.7
    assert seed_range(per_seed) == pytest.approx((per_seed[0].mean(), per_seed[-1].mean()))


def test_hierarchical_bootstrap_shared_episodes_keeps_the_episode_variance() -> None:
    # every training seed ran the same 20 evaluation episodes, whose difficulty dominates
    rng = np.random.default_rng(13)
    episode = rng.normal(0.0, 1.0, 20)
    per_seed = [episode + rng.normal(0.0, 0.05, 20) for _ in range(5)]
    _, lo_n, hi_n = hierarchical_bootstrap_ci(per_seed, mean, n_boot=2000, seed=0)
    _, lo_c, hi_c = hierarchical_bootstrap_ci(per_seed, mean, n_boot=2000, seed=0, shared_episodes=True)
    _, lo_e, hi_e = stratified_bootstrap_ci(episode, mean, n_boot=2000, seed=0)
    # crossed: about the interval over the 20 episodes; nested: too narrow by about sqrt(5)
    assert 0.8 < (hi_c - lo_c) / (hi_e - lo_e) < 1.25
    assert (hi_n - lo_n) < 0.6 * (hi_c - lo_c)
    with pytest.raises(ValueError):
        hierarchical_bootstrap_ci([np.ones(3), np.ones(4)], mean, shared_episodes=True)
    # unequal sizes still work in the nested design
    est, lo, hi = hierarchical_bootstrap_ci([np.zeros(3), np.ones(5)], mean, n_boot=200)
    assert est == pytest.approx(5 / 8) and 0.0 <= lo <= hi <= 1.0
