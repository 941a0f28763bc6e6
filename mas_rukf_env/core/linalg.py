"""Small dense linear algebra of the kernel: Cholesky factors (with the jitter fallback), the
unrolled 4x4 Cholesky of the lane blocks, the packed lower triangle, angle wrapping.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`), which re-exports its names.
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
    s = p00
    ok = s > 0.0
    l00 = math.sqrt(s)
    l10 = p10 / l00
    s = p11 - l10 * l10
    ok = ok & (s > 0.0)
    l11 = math.sqrt(s)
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


# packed lower triangle of a 4x4: (a, b), b <= a  ->  a (a + 1) / 2 + b
TRI_A = (0, 1, 1, 2, 2, 2, 3, 3, 3, 3)
TRI_B = (0, 0, 1, 0, 1, 2, 0, 1, 2, 3)
