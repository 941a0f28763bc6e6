"""Small dense linear algebra of the kernel: Cholesky factors (with the jitter fallback), the
unrolled 2x2 and 4x4 Cholesky of the lane blocks, weighted means, the packed lower triangle,
angle wrapping.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    return a + 2.0 * math.pi * math.floor((math.pi - a) / (2.0 * math.pi))


@njit(cache=True)
def cholesky(P: np.ndarray, L: np.ndarray) -> bool:
    """Lower Cholesky factor of a small SPD matrix; returns False when P is not SPD."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def cholesky_jitter(P: np.ndarray, L: np.ndarray, jitter: float) -> bool:
    """Cholesky with a fallback: symmetrise, then add growing diagonal jitter (x10, 6 tries)."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m
    if cholesky(P, L):
        return True
    tr = 0.0
    for i in range(n):
        tr += abs(P[i, i])
    eps = jitter * max(tr / n, 1e-12)
    added = 0.0
    for _ in range(6):
        for i in range(n):
            P[i, i] += eps - added
        added = eps
        if cholesky(P, L):
            return True
        eps *= 10.0
    return False


@njit(cache=True, inline="always", error_model="numpy")
def chol2(p00: float, p10: float, p11: float) -> tuple[bool, float, float, float]:
    """:func:`cholesky` of a 2x2 given by its lower triangle, without branches: the leading
    block of :func:`chol4`, and the innovation covariance S of the lane blocks.

    Returns (ok, l00, l10, l11); where ``ok`` the factor is bit-identical to :func:`cholesky`'s,
    elsewhere it is garbage (NaN).
    """
    ok = p00 > 0.0
    l00 = math.sqrt(p00)
    l10 = p10 / l00
    s = p11 - l10 * l10
    ok = ok & (s > 0.0)
    return ok, l00, l10, math.sqrt(s)


@njit(cache=True, inline="always", error_model="numpy")
def chol2_forward(l00: float, l10: float, l11: float, b0: float, b1: float) -> tuple[float, float]:
    """L^-1 b for the 2x2 factor L = [[l00, 0], [l10, l11]] (the whitened innovation)."""
    w0 = b0 / l00
    return w0, (b1 - l10 * w0) / l11


@njit(cache=True, inline="always", error_model="numpy")
def chol2_solve(l00: float, l10: float, l11: float, b0: float, b1: float) -> tuple[float, float]:
    """S^-1 b for S = L L', L = [[l00, 0], [l10, l11]]: forward, then back substitution (a row
    of the gain K = Pxz S^-1)."""
    g0, g1 = chol2_forward(l00, l10, l11, b0, b1)
    x1 = g1 / l11
    return (g0 - l10 * x1) / l00, x1


@njit(cache=True, inline="always", error_model="numpy")
def chol4(
    p00: float,
    p10: float,
    p11: float,
    p20: float,
    p21: float,
    p22: float,
    p30: float,
    p31: float,
    p32: float,
    p33: float,
) -> tuple[bool, float, float, float, float, float, float, float, float, float, float]:
    """:func:`cholesky` of a 4x4 given by its lower triangle, without branches.

    Returns (ok, l00, l10, l11, l20, l21, l22, l30, l31, l32, l33); where ``ok`` the factor is
    bit-identical to :func:`cholesky`'s, elsewhere it is garbage (NaN).
    """
    ok, l00, l10, l11 = chol2(p00, p10, p11)
    l20 = p20 / l00
    l21 = (p21 - l20 * l10) / l11
    s = p22 - l20 * l20 - l21 * l21
    ok = ok & (s > 0.0)
    l22 = math.sqrt(s)
    l30 = p30 / l00
    l31 = (p31 - l30 * l10) / l11
    l32 = (p32 - l30 * l20 - l31 * l21) / l22
    s = p33 - l30 * l30 - l31 * l31 - l32 * l32
    ok = ok & (s > 0.0)
    l33 = math.sqrt(s)
    return ok, l00, l10, l11, l20, l21, l22, l30, l31, l32, l33


@njit(cache=True)
def weighted_mean(w: np.ndarray, X: np.ndarray, x: np.ndarray) -> None:
    """x = sum_i w_i X_i over the rows of ``X (m, n)`` into ``x (n,)``, summed in row order: the
    sigma-point mean of the UKF (Eq. (A.5)) and the bank's probability-weighted estimate."""
    for k in range(X.shape[1]):
        s = 0.0
        for i in range(X.shape[0]):
            s += w[i] * X[i, k]
        x[k] = s


# packed lower triangle of a 4x4: (a, b), b <= a  ->  a (a + 1) / 2 + b
TRI_A = (0, 1, 1, 2, 2, 2, 3, 3, 3, 3)
TRI_B = (0, 0, 1, 0, 1, 2, 0, 1, 2, 3)
