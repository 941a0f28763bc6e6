"""Aggregate statistics for RL evaluations (numpy only).

Following Agarwal et al., *Deep RL at the Edge of the Statistical Precipice* (NeurIPS 2021,
the ``rliable`` library), without the dependency:

* :func:`iqm`: the interquartile mean, rliable's definition: ``scipy.stats.trim_mean(x, 0.25)``,
  the mean of the sorted values left after cutting ``floor(n / 4)`` from each end (at
  ``n = 10``: the 3rd to the 8th smallest). Where ``n`` is not a multiple of 4 this keeps a
  little more than the middle half; it is what the RL literature's IQM tables use.
* :func:`stratified_bootstrap_ci`: a percentile-bootstrap interval of a statistic of pooled
  values, resampling with replacement *within* each stratum (task), so that every bootstrap
  sample has as many values from each task as the data.
* :func:`probability_of_improvement`: ``P(X > Y)`` (ties count one half, the Mann-Whitney
  statistic divided by ``n_x * n_y``) averaged over strata, with a stratified-bootstrap interval.
* :func:`hierarchical_bootstrap_ci`: for a learner trained on several training seeds, resample
  the training seeds, then the evaluation episodes of each (stratified), so that the interval
  covers the spread between training runs and not only between evaluation episodes.
* :func:`wilson_interval`: the Wilson score interval of a proportion (a win rate); unlike a
  percentile bootstrap it does not collapse to a point at 0 or n successes.

All functions are deterministic given ``seed``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "hierarchical_bootstrap_ci",
    "iqm",
    "iqm_weights",
    "mean",
    "probability_of_improvement",
    "seed_range",
    "stratified_bootstrap_ci",
    "wilson_interval",
]

Statistic = Callable[[np.ndarray], np.ndarray]


def iqm_weights(n: int) -> np.ndarray:
    """Weights ``(n,)`` (summing to 1) of the sorted values in the interquartile mean.

    ``scipy.stats.trim_mean(x, 0.25)``'s rule: ``g = floor(n / 4)`` values are cut from each
    end, the other ``n - 2 g`` count equally.
    """
    if n < 1:
        raise ValueError(f"n={n!r}: need at least one value")
    g = int(0.25 * n)  # scipy: int(proportiontocut * nobs)
    w = np.zeros(n)
    w[g : n - g] = 1.0 / (n - 2 * g)
    return w


def iqm(x: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray:
    """Interquartile mean of ``x`` along ``axis``: ``scipy.stats.trim_mean(x, 0.25, axis)``
    (a float for a 1-d input; ``nan`` if any value is)."""
    a = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    n = a.shape[-1]
    if n < 1:
        raise ValueError(f"n={n!r}: need at least one value")
    g = int(0.25 * n)
    # the cut quarters never enter (so an infinite outlier there does no harm)
    out = np.sort(a, axis=-1)[..., g : n - g].mean(axis=-1)
    out = np.where(np.isnan(a).any(axis=-1), np.nan, out)
    return out if out.ndim else float(out)  # type: ignore[return-value]


def mean(x: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray:
    """The arithmetic mean along ``axis`` (same calling convention as :func:`iqm`)."""
    out = np.mean(np.asarray(x, dtype=np.float64), axis=axis)
    return out if np.ndim(out) else float(out)  # type: ignore[return-value]


def _strata(values: Sequence[np.ndarray | Sequence[float]] | np.ndarray) -> list[np.ndarray]:
    if (isinstance(values, np.ndarray) and values.ndim == 1) or all(np.ndim(v) == 0 for v in values):
        values = [np.asarray(values)]  # one stratum (a 1-d array or a list of numbers)
    strata = [np.asarray(v, dtype=np.float64).reshape(-1) for v in values]
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("every stratum needs at least one value")
    return strata


def stratified_bootstrap_ci(
    strata: Sequence[np.ndarray | Sequence[float]] | np.ndarray,
    statistic: Statistic = iqm,  # type: ignore[assignment]
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Point estimate and percentile-bootstrap interval of ``statistic`` of the pooled values.

    Args:
        strata: one array of values per stratum (task); a single 1-d array is one stratum (the
            ordinary bootstrap).
        statistic: maps ``(..., N)`` pooled values to ``(...)`` along the last axis
            (:func:`iqm`, :func:`mean`).
        n_boot: bootstrap resamples; ``0`` gives the point estimate with a nan interval.
        level: coverage of the interval.
        seed: seed of the resampling generator.

    Returns ``(estimate, low, high)``.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level={level!r}: must lie in (0, 1)")
    st = _strata(strata)
    point = float(statistic(np.concatenate(st)))
    if n_boot <= 0:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    samples = np.concatenate([s[rng.integers(0, s.size, size=(n_boot, s.size))] for s in st], axis=1)
    boot = np.asarray(statistic(samples), dtype=np.float64)
    lo, hi = np.quantile(boot, [(1.0 - level) / 2.0, 1.0 - (1.0 - level) / 2.0])
    return point, float(lo), float(hi)


def _p_greater(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X == Y) over all pairs of ``x`` and ``y`` (O((n + m) log m))."""
    ys = np.sort(y)
    below = np.searchsorted(ys, x, side="left")
    below_or_eq = np.searchsorted(ys, x, side="right")
    return float((below + 0.5 * (below_or_eq - below)).sum() / (x.size * ys.size))


def probability_of_improvement(
    x: Sequence[np.ndarray | Sequence[float]] | np.ndarray,
    y: Sequence[np.ndarray | Sequence[float]] | np.ndarray,
    lower_is_better: bool = False,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Probability that a run of X improves on a run of Y, with a stratified-bootstrap interval.

    Per stratum (task) m: ``P_m = P(X_m > Y_m) + 0.5 P(X_m == Y_m)`` over all pairs of X's and
    Y's values (``<`` instead of ``>`` with ``lower_is_better``, e.g. for errors); the result is
    the mean of ``P_m`` over strata. ``x`` and ``y`` give one array per stratum (the same
    strata in the same order) or one array each. The bootstrap resamples X's and Y's values
    independently within each stratum. Returns ``(estimate, low, high)``.
    """
    xs, ys = _strata(x), _strata(y)
    if len(xs) != len(ys):
        raise ValueError(f"x has {len(xs)} strata, y has {len(ys)}: they must match")
    if lower_is_better:
        xs, ys = [-v for v in xs], [-v for v in ys]

    def estimate(xx: list[np.ndarray], yy: list[np.ndarray]) -> float:
        return float(np.mean([_p_greater(a, b) for a, b in zip(xx, yy)]))

    point = estimate(xs, ys)
    if n_boot <= 0:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boot = np.empty(n_boot)
    for b in range(n_boot):
        bx = [v[rng.integers(0, v.size, v.size)] for v in xs]
        by = [v[rng.integers(0, v.size, v.size)] for v in ys]
        boot[b] = estimate(bx, by)
    lo, hi = np.quantile(boot, [(1.0 - level) / 2.0, 1.0 - (1.0 - level) / 2.0])
    return point, float(lo), float(hi)


def wilson_interval(k: float, n: int, z: float = 1.96) -> tuple[float, float, float]:
    """Proportion ``k / n`` and its Wilson score interval ``(estimate, low, high)``.

    ``k`` may be fractional (a tie counted as half a win). ``z = 1.96`` gives 95 %. With
    ``n = 0`` everything is ``nan``.
    """
    if n < 0 or not 0.0 <= k <= max(n, 0):
        raise ValueError(f"k={k!r}, n={n!r}: need 0 <= k <= n")
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return p, max(0.0, centre - half), min(1.0, centre + half)


def seed_range(
    values_per_seed: Sequence[Any],
    statistic: Statistic = mean,  # type: ignore[assignment]
) -> tuple[float, float]:
    """``(min, max)`` over training seeds of ``statistic`` of each seed's pooled values."""
    per = [float(statistic(np.concatenate(_strata(v)))) for v in values_per_seed]
    if not per:
        raise ValueError("need at least one seed")
    return min(per), max(per)


def hierarchical_bootstrap_ci(
    values_per_seed: Sequence[Any],
    statistic: Statistic = mean,  # type: ignore[assignment]
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
    shared_episodes: bool = False,
) -> tuple[float, float, float]:
    """Point estimate and two-stage percentile-bootstrap interval of ``statistic`` of the pooled
    values of several training seeds.

    Args:
        values_per_seed: per training seed, its evaluation values: one 1-d array, or one array per
            stratum (condition); every seed needs the same number of strata.
        statistic: maps ``(..., N)`` pooled values to ``(...)`` (:func:`mean`, :func:`iqm`).
        n_boot: bootstrap resamples; ``0`` gives the point estimate with a nan interval.
        seed: seed of the resampling generator.
        level: coverage of the interval.
        shared_episodes: ``False`` (nested design): each resampled training seed resamples its
            own episodes. ``True`` (crossed design): value ``k`` of a stratum is the same
            evaluation episode for every training seed (the same evaluation seeds, as in
            ``mas-rukf evaluate``), so one resample of episode indices per stratum is shared by
            all the resampled seeds; this keeps the between-episode variance that all seeds
            share, which the nested resample divides by the number of seeds. Needs equal sizes.

    Each resample draws ``S`` training seeds with replacement, then the episodes. With one
    training seed (either design) the draws and the interval are exactly
    :func:`stratified_bootstrap_ci`'s with the same ``seed``. Returns ``(estimate, low, high)``.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level={level!r}: must lie in (0, 1)")
    seeds = [_strata(v) for v in values_per_seed]
    if not seeds:
        raise ValueError("need at least one training seed")
    K, S = len(seeds[0]), len(seeds)
    if any(len(s) != K for s in seeds):
        raise ValueError("every training seed needs the same number of strata")
    point = float(statistic(np.concatenate([a for s in seeds for a in s])))
    if n_boot <= 0:
        return point, float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    equal = all(s[k].size == seeds[0][k].size for s in seeds for k in range(K))
    if shared_episodes and not equal:
        raise ValueError("shared_episodes=True: every training seed needs the same episodes per stratum")
    q = [(1.0 - level) / 2.0, 1.0 - (1.0 - level) / 2.0]
    if equal:
        # episode indices first, stratum by stratum (with S = 1 exactly the stratified bootstrap's)
        idx = []
        for k in range(K):
            n = seeds[0][k].size
            if shared_episodes:
                idx.append(rng.integers(0, n, size=(n_boot, n))[:, None, :])
            else:
                idx.append(rng.integers(0, n, size=(n_boot, S * n)).reshape(n_boot, S, n))
        pick = rng.integers(0, S, size=(n_boot, S))[:, :, None]
        parts = []
        for k in range(K):
            data = np.stack([s[k] for s in seeds])  # (S, n)
            parts.append(data[pick, idx[k]].reshape(n_boot, -1))
        boot = np.asarray(statistic(np.concatenate(parts, axis=1)), dtype=np.float64)
    else:
        boot = np.empty(n_boot)
        for b in range(n_boot):
            chosen = rng.integers(0, S, size=S)
            vals = [
                seeds[s][k][rng.integers(0, seeds[s][k].size, seeds[s][k].size)]
                for s in chosen
                for k in range(K)
            ]
            boot[b] = float(statistic(np.concatenate(vals)))
    lo, hi = np.quantile(boot, q)
    return point, float(lo), float(hi)
