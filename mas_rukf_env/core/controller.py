"""The controller's helpers: the Chebyshev neural network basis, the terminal sliding mode's
signed power and its patch near 0, the weight projection (Eq. (7), (27), (C.20)-(C.21)).

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def cheb_basis(
    x1: float, x2: float, v1: float, v2: float, norm: float, order: int, clip: bool, xi: np.ndarray
) -> None:
    """Chebyshev basis (C.32)-(C.33) of (x, v) / norm: [1, T1..TN(X1), ..., T1..TN(X4)]."""
    xi[0] = 1.0
    idx = 1
    for comp in range(4):
        if comp == 0:
            z = x1 / norm
        elif comp == 1:
            z = x2 / norm
        elif comp == 2:
            z = v1 / norm
        else:
            z = v2 / norm
        if clip:
            z = min(1.0, max(-1.0, z))
        tm1 = 1.0
        t = z
        for _ in range(order):
            xi[idx] = t
            idx += 1
            tn = 2.0 * z * t - tm1
            tm1 = t
            t = tn


@njit(cache=True)
def spow(s: float, nu: float) -> float:
    """sign(s) |s|^nu, the real fractional power."""
    if s > 0.0:
        return s**nu
    if s < 0.0:
        return -((-s) ** nu)
    return 0.0


@njit(cache=True)
def beta_patch(a: float, nu: float, mu: float) -> float:
    """beta of (C.21): sign(a)|a|^nu outside |a| <= mu, the C1 patch l1 a + l2 sign(a) a^2 inside."""
    if abs(a) > mu:
        return spow(a, nu)
    l1 = (2.0 - nu) * mu ** (nu - 1.0)
    l2 = (nu - 1.0) * mu ** (nu - 2.0)
    sg = 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    return l1 * a + l2 * sg * a * a


@njit(cache=True)
def project(w: float, wmin: float, wmax: float, epsw: float) -> float:
    """Smooth non-decreasing projection (C.35)-(C.36): identity on [wmin, wmax], into +-epsw."""
    if w > wmax:
        return wmax + epsw * math.tanh((w - wmax) / epsw)
    if w < wmin:
        return wmin + epsw * math.tanh((w - wmin) / epsw)
    return w


@njit(cache=True, error_model="numpy")
def beta_fast(a: float, nu: float, mu: float, l1: float, l2: float) -> float:
    """:func:`beta_patch` with its patch coefficients l1, l2 computed once per call."""
    if abs(a) > mu:
        return spow(a, nu)
    sg = 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    return l1 * a + l2 * sg * a * a
