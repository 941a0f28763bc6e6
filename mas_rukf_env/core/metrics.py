"""Error metrics of Section IV, Eqs. (28)-(29), and their true-state counterparts.

All take positions ``(..., A, 2)`` (or states ``(..., A, 4)``; only the first two components are
used) and the leader position ``(..., 2)``.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

__all__ = [
    "aem",
    "leader",
    "period_metrics",
    "rem",
    "rmse",
    "sanitise",
    "tracking_error",
    "trajectory_metrics",
]


def leader(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x0 = 0.5 [cos t, sin t] and its derivative, each ``(..., 2)``."""
    t = np.asarray(t, dtype=np.float64)
    return (0.5 * np.stack([np.cos(t), np.sin(t)], -1), 0.5 * np.stack([-np.sin(t), np.cos(t)], -1))


def aem(pos: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """AEM = sqrt(sum_i ||x_i - x0||^2), Eq. (28) (on estimates: AEM_est). inf for inf inputs."""
    with np.errstate(invalid="ignore", over="ignore"):
        d = pos[..., :2] - x0[..., None, :]
        return np.sqrt((d**2).sum(axis=(-1, -2)))


def rem(pos: np.ndarray) -> np.ndarray:
    """REM = sqrt(sum_{i<j} ||x_i - x_j||^2), Eq. (29). nan/inf for non-finite inputs."""
    p = pos[..., :2]
    with np.errstate(invalid="ignore", over="ignore"):
        d = p[..., :, None, :] - p[..., None, :, :]
        return np.sqrt(0.5 * (d**2).sum(axis=(-1, -2, -3)))


def rmse(x_true: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """True position estimation RMSE over agents: sqrt(mean_i ||x_i - x_hat_i||^2)."""
    d = x_true[..., :2] - x_hat[..., :2]
    return np.sqrt((d**2).sum(-1).mean(-1))


def tracking_error(x_true: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """True tracking error over agents: sqrt(mean_i ||x_i - x0||^2)."""
    d = x_true[..., :2] - x0[..., None, :]
    return np.sqrt((d**2).sum(-1).mean(-1))


@njit(cache=True, error_model="numpy")
def _trajectory_metrics(x: np.ndarray, xh: np.ndarray, x0: np.ndarray, out: np.ndarray) -> None:
    N, A = x.shape[0], x.shape[1]
    for n in range(N):
        a_est = 0.0
        a_true = 0.0
        e = 0.0
        for i in range(A):
            d0 = xh[n, i, 0] - x0[n, 0]
            d1 = xh[n, i, 1] - x0[n, 1]
            a_est += d0 * d0 + d1 * d1
            d0 = x[n, i, 0] - x0[n, 0]
            d1 = x[n, i, 1] - x0[n, 1]
            a_true += d0 * d0 + d1 * d1
            d0 = x[n, i, 0] - xh[n, i, 0]
            d1 = x[n, i, 1] - xh[n, i, 1]
            e += d0 * d0 + d1 * d1
        r_est = 0.0
        r_true = 0.0
        for i in range(A):
            for j in range(i + 1, A):
                d0 = xh[n, i, 0] - xh[n, j, 0]
                d1 = xh[n, i, 1] - xh[n, j, 1]
                r_est += d0 * d0 + d1 * d1
                d0 = x[n, i, 0] - x[n, j, 0]
                d1 = x[n, i, 1] - x[n, j, 1]
                r_true += d0 * d0 + d1 * d1
        out[0, n] = math.sqrt(a_est)
        out[1, n] = math.sqrt(r_est)
        out[2, n] = math.sqrt(a_true)
        out[3, n] = math.sqrt(r_true)
        out[4, n] = math.sqrt(e / A)
        out[5, n] = math.sqrt(a_true / A)


def trajectory_metrics(x: np.ndarray, x_hat: np.ndarray, x0: np.ndarray) -> dict[str, np.ndarray]:
    """Every metric of an episode's records in one compiled pass: ``aem``, ``rem`` (on the
    estimates), ``aem_true``, ``rem_true``, ``rmse``, ``tracking``, each ``(N,)``.

    ``x``, ``x_hat`` ``(N, A, 4)`` (or ``(N, A, 2)``), ``x0`` ``(N, 2)``. Equal to :func:`aem`,
    :func:`rem`, :func:`rmse` and :func:`tracking_error` up to rounding (they sum in numpy's
    order); ~30x faster on a 50 s episode, where the numpy forms cost more than the episode's
    records."""
    out = np.empty((6, x.shape[0]))
    _trajectory_metrics(
        np.ascontiguousarray(x, dtype=np.float64),
        np.ascontiguousarray(x_hat, dtype=np.float64),
        np.ascontiguousarray(x0, dtype=np.float64),
        out,
    )
    return dict(zip(("aem", "rem", "aem_true", "rem_true", "rmse", "tracking"), out, strict=True))


_BIG = 1e12


@njit(cache=True, error_model="numpy")
def sanitise(v: float) -> float:
    """``v`` with nan and inf replaced by +-1e12 (``rewards.clip_nonfinite``)."""
    if math.isnan(v):
        return _BIG
    if math.isinf(v):
        return _BIG if v > 0 else -_BIG
    return v


@njit(cache=True, error_model="numpy")
def _period_metrics(k, dt, x, xf, f, track, aem_est, rem_est):  # type: ignore[no-untyped-def]
    B, A = x.shape[0], x.shape[1]
    for b in range(B):
        t = k[b] * dt
        c0 = 0.5 * math.cos(t)
        c1 = 0.5 * math.sin(t)
        s_aem = 0.0
        s_rem = 0.0
        for i in range(A):
            d0 = x[b, i, 0] - c0
            d1 = x[b, i, 1] - c1
            track[b, i] = sanitise(math.sqrt(d0 * d0 + d1 * d1))
            e0 = xf[b, i, f, 0] - c0
            e1 = xf[b, i, f, 1] - c1
            s_aem += e0 * e0 + e1 * e1
            for j in range(A):
                g0 = xf[b, i, f, 0] - xf[b, j, f, 0]
                g1 = xf[b, i, f, 1] - xf[b, j, f, 1]
                s_rem += g0 * g0 + g1 * g1
        aem_est[b] = sanitise(math.sqrt(s_aem))
        rem_est[b] = sanitise(math.sqrt(0.5 * s_rem))


def period_metrics(k: np.ndarray, dt: float, x: np.ndarray, xf: np.ndarray, f: int) -> tuple[np.ndarray, ...]:
    """At each scenario's time ``k dt``: the true tracking error of every agent ``(B, A)``, and
    the AEM and REM of filter ``f``'s estimates ``(B,)`` (Eqs. 28-29), non-finite values as
    +-1e12: the env's per-period infos in one compiled pass (the numpy forms above, tested)."""
    B, A = x.shape[:2]
    track, aem_est, rem_est = np.empty((B, A)), np.empty(B), np.empty(B)
    _period_metrics(k, float(dt), x, xf, int(f), track, aem_est, rem_est)
    return track, aem_est, rem_est
