"""The fused closed-loop kernel: T plant steps of plant, controller, faults and 3 UKFs per agent.

Everything that runs once per plant step lives here, compiled by numba, so that a decision
period costs one Python call for a whole batch of scenarios. The small ``@njit`` helpers
(Cholesky, sigma points, RK4, the unscented update) are also callable from Python and are tested
on their own against FilterPy and closed forms.

Layout (batch first, agents next): true states ``x (B, A, 4)``, filters ``xf (B, A, 3, 4)`` and
``Pf (B, A, 3, 4, 4)`` with filter index ``NOM = 0`` (nominal UKF), ``PROBE = 1`` (grid UKF),
``OUT = 2`` (the output filter whose estimate feeds the controller).

Arrays passed in are modified in place; :mod:`mas_rukf_env.core.sim` copies the state first, so
the public ``step`` is pure.

Inside :func:`run_period` the filters of one scenario step run as *lanes* (agent, filter) in
structure-of-arrays blocks (:func:`_predict_block`, :func:`_update_block`) whose loops LLVM
vectorises; the RK4 of the sigma points uses the branch-free :func:`fast_sin` /
:func:`fast_cos` (``fast_trig``), or libm, with which the kernel is bit-identical to a loop over
the scalar helpers. A lane that needs the jitter fallback, a large sin/cos argument, the
range-bearing measurement or no sigma-point redraw is redone by the scalar helpers. See
``docs/performance.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numpy as np
from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic

from ._jit import njit
from .layout import FAULT_DELAY as FAULT_DELAY  # re-exported: the kernel contract's constants and records
from .layout import FAULT_NONE as FAULT_NONE
from .layout import FAULT_PHASE as FAULT_PHASE
from .layout import FAULT_UNCERTAINTY as FAULT_UNCERTAINTY
from .layout import FM_KINEMATIC as FM_KINEMATIC
from .layout import FM_NOMINAL as FM_NOMINAL
from .layout import FM_TRUE as FM_TRUE
from .layout import LINEAR as LINEAR
from .layout import NOM as NOM
from .layout import NSIG as NSIG
from .layout import NX as NX
from .layout import NZ as NZ
from .layout import OUT as OUT
from .layout import POSITION as POSITION
from .layout import PROBE as PROBE
from .layout import RANGE_BEARING as RANGE_BEARING
from .layout import ST_BOUND as ST_BOUND
from .layout import ST_NONFINITE as ST_NONFINITE
from .layout import ST_OK as ST_OK
from .layout import Draws as Draws
from .layout import EpisodeConst as EpisodeConst
from .layout import FilterCov as FilterCov
from .layout import KernelOptions as KernelOptions
from .layout import KernelParams as KernelParams
from .layout import KernelState as KernelState
from .layout import PeriodBuffers as PeriodBuffers

# H of the position model, the default of measure()/ukf_update()
_H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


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


@njit(cache=True)
def ut_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Scaled unscented weights (Wm, Wc) and the spread sqrt(n + lambda)."""
    lam = alpha * alpha * (n + kappa) - n
    Wm = np.empty(2 * n + 1)
    Wc = np.empty(2 * n + 1)
    Wm[0] = lam / (n + lam)
    Wc[0] = Wm[0] + (1.0 - alpha * alpha + beta)
    for i in range(1, 2 * n + 1):
        Wm[i] = 1.0 / (2.0 * (n + lam))
        Wc[i] = Wm[i]
    return Wm, Wc, math.sqrt(n + lam)


@njit(cache=True)
def sigma_points(x: np.ndarray, L: np.ndarray, c: float, X: np.ndarray) -> None:
    """X[0] = x, X[1+i] = x + c L[:, i], X[1+n+i] = x - c L[:, i] (A.1)-(A.3)."""
    n = x.shape[0]
    for k in range(n):
        X[0, k] = x[k]
    for i in range(n):
        for k in range(n):
            d = c * L[k, i]
            X[1 + i, k] = x[k] + d
            X[1 + n + i, k] = x[k] - d


@njit(cache=True)
def plant_f(
    x1: float, x2: float, v1: float, v2: float, a1: float, a2: float, h1: float, h2: float
) -> tuple[float, float]:
    """Table 1: f = [a1 x2 sin(pi/4 + h1 v1 / 2), a2 x1 cos(h2 v2 / 2)]."""
    return (a1 * x2 * math.sin(0.25 * math.pi + 0.5 * h1 * v1), a2 * x1 * math.cos(0.5 * h2 * v2))


@njit(cache=True)
def interval(t: float, switch: np.ndarray) -> int:
    if t <= switch[0]:
        return 0
    if t <= switch[1]:
        return 1
    if t <= switch[2]:
        return 2
    return 3


@njit(cache=True)
def stage_inputs(
    t: float,
    dt: float,
    gains: np.ndarray,
    switch: np.ndarray,
    fmode: int,
    damp: float,
    dfreq: float,
    G: np.ndarray,
    D: np.ndarray,
) -> None:
    """Per-stage Table 1 gains ``G (3, 2)`` and disturbance ``D (3, 2)`` at t, t + dt/2, t + dt.

    They are the same for every sigma point and agent, so they are computed once per step.
    ``fmode``: 0 = Table 1 row 1 always, 1 = switching rows, 2 = f = 0. ``damp = 0`` drops d.
    """
    for st in range(3):
        ts = t + 0.5 * dt * st
        if fmode == 2:
            G[st, 0] = 0.0
            G[st, 1] = 0.0
        else:
            r = 0 if fmode == 0 else interval(ts, switch)
            G[st, 0] = gains[r, 0]
            G[st, 1] = gains[r, 1]
        if damp != 0.0:
            D[st, 0] = damp * math.sin(dfreq * ts)
            D[st, 1] = damp * math.cos(dfreq * ts)
        else:
            D[st, 0] = 0.0
            D[st, 1] = 0.0


@njit(cache=True)
def rk4_staged(
    X: np.ndarray,
    out: np.ndarray,
    dt: float,
    u1: float,
    u2: float,
    h1: float,
    h2: float,
    G: np.ndarray,
    D: np.ndarray,
) -> None:
    """RK4 of x' = v, v' = f(x, v) + u + d with the stage inputs of :func:`stage_inputs`."""
    x1, x2, v1, v2 = X[0], X[1], X[2], X[3]
    hh1 = 0.5 * h1
    hh2 = 0.5 * h2
    q = 0.25 * math.pi
    # stage 1 (t)
    a1 = v1
    a2 = v2
    b1 = G[0, 0] * x2 * math.sin(q + hh1 * v1) + u1 + D[0, 0]
    b2 = G[0, 1] * x1 * math.cos(hh2 * v2) + u2 + D[0, 1]
    # stage 2 (t + dt/2)
    y1 = x1 + 0.5 * dt * a1
    y2 = x2 + 0.5 * dt * a2
    w1 = v1 + 0.5 * dt * b1
    w2 = v2 + 0.5 * dt * b2
    c1 = w1
    c2 = w2
    d1 = G[1, 0] * y2 * math.sin(q + hh1 * w1) + u1 + D[1, 0]
    d2 = G[1, 1] * y1 * math.cos(hh2 * w2) + u2 + D[1, 1]
    # stage 3 (t + dt/2)
    y1 = x1 + 0.5 * dt * c1
    y2 = x2 + 0.5 * dt * c2
    w1 = v1 + 0.5 * dt * d1
    w2 = v2 + 0.5 * dt * d2
    e1 = w1
    e2 = w2
    f1 = G[1, 0] * y2 * math.sin(q + hh1 * w1) + u1 + D[1, 0]
    f2 = G[1, 1] * y1 * math.cos(hh2 * w2) + u2 + D[1, 1]
    # stage 4 (t + dt)
    y1 = x1 + dt * e1
    y2 = x2 + dt * e2
    w1 = v1 + dt * f1
    w2 = v2 + dt * f2
    g1 = w1
    g2 = w2
    k1 = G[2, 0] * y2 * math.sin(q + hh1 * w1) + u1 + D[2, 0]
    k2 = G[2, 1] * y1 * math.cos(hh2 * w2) + u2 + D[2, 1]
    h6 = dt / 6.0
    out[0] = x1 + h6 * (a1 + 2.0 * c1 + 2.0 * e1 + g1)
    out[1] = x2 + h6 * (a2 + 2.0 * c2 + 2.0 * e2 + g2)
    out[2] = v1 + h6 * (b1 + 2.0 * d1 + 2.0 * f1 + k1)
    out[3] = v2 + h6 * (b2 + 2.0 * d2 + 2.0 * f2 + k2)


@njit(cache=True)
def rk4(
    X: np.ndarray,
    out: np.ndarray,
    t: float,
    dt: float,
    u1: float,
    u2: float,
    h1: float,
    h2: float,
    gains: np.ndarray,
    switch: np.ndarray,
    fmode: int,
    damp: float,
    dfreq: float,
) -> None:
    """One RK4 step of x' = v, v' = f(x, v, t) + u + d(t) with u held over the step (ZOH).

    ``fmode``: 0 = Table 1 row 1 always, 1 = switching rows, 2 = f = 0. ``damp`` = 0 drops d.
    """
    G = np.empty((3, 2))
    D = np.empty((3, 2))
    stage_inputs(t, dt, gains, switch, fmode, damp, dfreq, G, D)
    rk4_staged(X, out, dt, u1, u2, h1, h2, G, D)


@njit(cache=True)
def measure_h(X: np.ndarray, mtype: int, H: np.ndarray, z: np.ndarray) -> None:
    """h(x): position, range and bearing from the origin, or a linear y = H x (``H (2, 4)``)."""
    if mtype == 0:
        z[0] = X[0]
        z[1] = X[1]
    elif mtype == 2:
        z[0] = H[0, 0] * X[0] + H[0, 1] * X[1] + H[0, 2] * X[2] + H[0, 3] * X[3]
        z[1] = H[1, 0] * X[0] + H[1, 1] * X[1] + H[1, 2] * X[2] + H[1, 3] * X[3]
    else:
        z[0] = math.sqrt(X[0] * X[0] + X[1] * X[1])
        z[1] = math.atan2(X[1], X[0])


@njit(cache=True)
def measure(X: np.ndarray, mtype: int, z: np.ndarray) -> None:
    """h(x) of the built-in models (see :func:`measure_h`; the linear model uses H = [I 0])."""
    measure_h(X, mtype, _H_POS, z)


@njit(cache=True)
def ukf_predict_staged(
    x: np.ndarray,
    P: np.ndarray,
    Q: np.ndarray,
    fade: float,
    dt: float,
    u1: float,
    u2: float,
    h1: float,
    h2: float,
    G: np.ndarray,
    D: np.ndarray,
    Wm: np.ndarray,
    Wc: np.ndarray,
    c: float,
    jitter: float,
    L: np.ndarray,
    X: np.ndarray,
    Xf: np.ndarray,
) -> bool:
    """Unscented time update in place: (x, P) <- (x^-, P^-), Eqs. (A.4)-(A.6).

    P^- = fade * sum_i Wc_i dX_i dX_i' + Q. Returns False when P cannot be factorised.
    """
    if not cholesky_jitter(P, L, jitter):
        return False
    sigma_points(x, L, c, X)
    for i in range(NSIG):
        rk4_staged(X[i], Xf[i], dt, u1, u2, h1, h2, G, D)
    for k in range(NX):
        s = 0.0
        for i in range(NSIG):
            s += Wm[i] * Xf[i, k]
        x[k] = s
    for a in range(NX):
        for b in range(a + 1):
            s = 0.0
            for i in range(NSIG):
                s += Wc[i] * (Xf[i, a] - x[a]) * (Xf[i, b] - x[b])
            s = fade * s + 0.5 * (Q[a, b] + Q[b, a])
            P[a, b] = s
            P[b, a] = s
    return True


@njit(cache=True)
def ukf_predict(
    x: np.ndarray,
    P: np.ndarray,
    Q: np.ndarray,
    fade: float,
    t: float,
    dt: float,
    u1: float,
    u2: float,
    h1: float,
    h2: float,
    gains: np.ndarray,
    switch: np.ndarray,
    fmode: int,
    damp: float,
    dfreq: float,
    Wm: np.ndarray,
    Wc: np.ndarray,
    c: float,
    jitter: float,
    L: np.ndarray,
    X: np.ndarray,
    Xf: np.ndarray,
) -> bool:
    """:func:`ukf_predict_staged` with the stage inputs computed from t (see :func:`rk4`)."""
    G = np.empty((3, 2))
    D = np.empty((3, 2))
    stage_inputs(t, dt, gains, switch, fmode, damp, dfreq, G, D)
    return ukf_predict_staged(x, P, Q, fade, dt, u1, u2, h1, h2, G, D, Wm, Wc, c, jitter, L, X, Xf)


@njit(cache=True)
def ukf_update_h(
    x: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    mtype: int,
    Wm: np.ndarray,
    Wc: np.ndarray,
    c: float,
    jitter: float,
    redraw: bool,
    L: np.ndarray,
    X: np.ndarray,
    Z: np.ndarray,
    K: np.ndarray,
    nu: np.ndarray,
    S: np.ndarray,
    Pzz: np.ndarray,
    dx: np.ndarray,
    post: np.ndarray,
    H: np.ndarray,
) -> tuple[bool, float]:
    """Unscented measurement update in place, Algorithm 1 line 11 step 4.

    With ``redraw`` the sigma points are drawn anew from (x^-, P^-); otherwise ``X`` must hold
    the propagated points. Fills the innovation ``nu``, its covariance ``S``, the sigma-point
    part ``Pzz = S - R``, the correction ``dx = K nu`` and the post-fit residual ``post``.
    Returns (ok, NIS). K = Pxz S^-1 is formed by a Cholesky solve, P is updated as
    P - K S K' and symmetrised.
    """
    if redraw:
        if not cholesky_jitter(P, L, jitter):
            return False, 0.0
        sigma_points(x, L, c, X)
    for i in range(NSIG):
        measure_h(X[i], mtype, H, Z[i])
    zh0 = 0.0
    zh1 = 0.0
    if mtype == 0:
        for i in range(NSIG):
            zh0 += Wm[i] * Z[i, 0]
            zh1 += Wm[i] * Z[i, 1]
    else:
        sn = 0.0
        cs = 0.0
        for i in range(NSIG):
            zh0 += Wm[i] * Z[i, 0]
            sn += Wm[i] * math.sin(Z[i, 1])
            cs += Wm[i] * math.cos(Z[i, 1])
        zh1 = math.atan2(sn, cs)
    # residuals of sigma points (reuse Z)
    for i in range(NSIG):
        Z[i, 0] -= zh0
        Z[i, 1] = Z[i, 1] - zh1
        if mtype == 1:
            Z[i, 1] = wrap_angle(Z[i, 1])
    s00 = 0.0
    s01 = 0.0
    s11 = 0.0
    for i in range(NSIG):
        s00 += Wc[i] * Z[i, 0] * Z[i, 0]
        s01 += Wc[i] * Z[i, 0] * Z[i, 1]
        s11 += Wc[i] * Z[i, 1] * Z[i, 1]
    Pzz[0, 0] = s00
    Pzz[0, 1] = s01
    Pzz[1, 0] = s01
    Pzz[1, 1] = s11
    S[0, 0] = s00 + R[0, 0]
    S[0, 1] = s01 + 0.5 * (R[0, 1] + R[1, 0])
    S[1, 0] = S[0, 1]
    S[1, 1] = s11 + R[1, 1]
    # Cholesky of the 2x2 S
    if not S[0, 0] > 0.0:
        return False, 0.0
    l00 = math.sqrt(S[0, 0])
    l10 = S[1, 0] / l00
    d = S[1, 1] - l10 * l10
    if not d > 0.0:
        return False, 0.0
    l11 = math.sqrt(d)
    nu[0] = y[0] - zh0
    nu[1] = y[1] - zh1
    if mtype == 1:
        nu[1] = wrap_angle(nu[1])
    # whitened innovation
    w0 = nu[0] / l00
    w1 = (nu[1] - l10 * w0) / l11
    nis = w0 * w0 + w1 * w1
    # Pxz, then K = Pxz S^-1 row by row via the Cholesky factor
    for a in range(NX):
        p0 = 0.0
        p1 = 0.0
        for i in range(NSIG):
            da = Wc[i] * (X[i, a] - x[a])
            p0 += da * Z[i, 0]
            p1 += da * Z[i, 1]
        # solve K_a S = Pxz_a  <=>  S K_a' = Pxz_a'
        g0 = p0 / l00
        g1 = (p1 - l10 * g0) / l11
        k1 = g1 / l11
        k0 = (g0 - l10 * k1) / l00
        K[a, 0] = k0
        K[a, 1] = k1
    for a in range(NX):
        dx[a] = K[a, 0] * nu[0] + K[a, 1] * nu[1]
        x[a] += dx[a]
    for a in range(NX):
        for b in range(a + 1):
            ks = K[a, 0] * (S[0, 0] * K[b, 0] + S[0, 1] * K[b, 1]) + K[a, 1] * (
                S[1, 0] * K[b, 0] + S[1, 1] * K[b, 1]
            )
            v = P[a, b] - ks
            P[a, b] = v
            P[b, a] = v
    zp = Z[0]  # scratch: the sigma residuals are no longer needed
    measure_h(x, mtype, H, zp)
    post[0] = y[0] - zp[0]
    post[1] = y[1] - zp[1]
    if mtype == 1:
        post[1] = wrap_angle(post[1])
    return True, nis


@njit(cache=True)
def ukf_update(
    x: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    mtype: int,
    Wm: np.ndarray,
    Wc: np.ndarray,
    c: float,
    jitter: float,
    redraw: bool,
    L: np.ndarray,
    X: np.ndarray,
    Z: np.ndarray,
    K: np.ndarray,
    nu: np.ndarray,
    S: np.ndarray,
    Pzz: np.ndarray,
    dx: np.ndarray,
    post: np.ndarray,
) -> tuple[bool, float]:
    """:func:`ukf_update_h` for the built-in measurement models (H = [I 0] for ``LINEAR``)."""
    return ukf_update_h(
        x, P, R, y, mtype, Wm, Wc, c, jitter, redraw, L, X, Z, K, nu, S, Pzz, dx, post, _H_POS
    )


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


@njit(cache=True)
def fault_value(amp: float, freq: float, phase: float, t: float) -> float:
    return amp * math.sin(freq * t + phase)


@njit(cache=True)
def hph_trace(Pzz: np.ndarray, S: np.ndarray, R: np.ndarray) -> float:
    """tr(Pzz S^-1 R): the measurement-space posterior covariance H P+ H' of a 2-D update."""
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    si00 = S[1, 1] / det
    si11 = S[0, 0] / det
    si01 = -S[0, 1] / det
    m00 = Pzz[0, 0] * si00 + Pzz[0, 1] * si01
    m01 = Pzz[0, 0] * si01 + Pzz[0, 1] * si11
    m10 = Pzz[1, 0] * si00 + Pzz[1, 1] * si01
    m11 = Pzz[1, 0] * si01 + Pzz[1, 1] * si11
    return m00 * R[0, 0] + m01 * R[1, 0] + m10 * R[0, 1] + m11 * R[1, 1]


@njit(cache=True)
def delayed_read(hist: np.ndarray, k: int, lag: float, j: int, out: np.ndarray) -> None:
    """Agent j's entry of the ring buffer ``hist (H, A, 4)`` at step ``k - lag``.

    Slot ``s % H`` holds the value written at step s. Fractional lags interpolate linearly
    between the two neighbouring steps; a lag reaching before step 0 returns step 0's value.
    """
    H = hist.shape[0]
    kk = k - lag
    if kk < 0.0:
        kk = 0.0
    i0 = int(math.floor(kk))
    fr = kk - i0
    if i0 >= k:
        i0 = k
        fr = 0.0
    s0 = i0 % H
    s1 = (i0 + 1) % H
    for q in range(out.shape[0]):
        if fr > 0.0:
            out[q] = (1.0 - fr) * hist[s0, j, q] + fr * hist[s1, j, q]
        else:
            out[q] = hist[s0, j, q]


# ---------------------------------------------------------------------------------------------
# Fast path: branch-free sin/cos and lane-block passes that LLVM vectorises
# ---------------------------------------------------------------------------------------------
# numba here has no SVML, so a loop that calls math.sin stays scalar (one libm call per value).
# fast_sin/fast_cos have no branches, so a loop over them vectorises: reduction by pi with a
# four-part Cody-Waite split of pi (SLEEF's constants; fused multiply-adds keep each step exact),
# then SLEEF's degree-19 odd minimax polynomial for sin on [-pi/2, pi/2], with the sign from the
# quotient's parity. Measured against mpmath over |x| <= 1e5: within 1 ulp of the correctly
# rounded value (libm too); they differ from glibc's result in about a quarter of arguments, by
# 1 ulp. The fused loop redoes a filter with libm when any RK4 argument exceeds FAST_TRIG_LIMIT.

_ROUND = 6755399441055744.0  # 1.5 * 2^52: (v + _ROUND) - _ROUND rounds v to the nearest integer
_INV_PI = 0.318309886183790671537767526745028724
_PI_A = 3.1415926218032836914  # pi = _PI_A + _PI_B + _PI_C + _PI_D, each with few bits
_PI_B = 3.1786509424591713469e-08
_PI_C = 1.2246467864107188502e-16
_PI_D = 1.2736634327021899816e-24
_SP0 = -7.97255955009037868891952e-18
_SP1 = 2.81009972710863200091251e-15
_SP2 = -7.64712219118158833288484e-13
_SP3 = 1.60590430605664501629054e-10
_SP4 = -2.50521083763502045810755e-08
_SP5 = 2.75573192239198747630416e-06
_SP6 = -0.000198412698412696162806809
_SP7 = 0.00833333333333332974823815
_SP8 = -0.166666666666666657414808
FAST_TRIG_LIMIT = 1e5


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a * b + c rounded once (``llvm.fma``): the same result in scalar and in vector code."""
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None
    sig = types.float64(a, b, c)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        vals = [context.cast(builder, v, t, types.float64) for v, t in zip(args, signature.args)]
        return builder.call(fn, vals)

    return sig, codegen


fma = cast("Callable[[float, float, float], float]", _fma)


@njit(cache=True, error_model="numpy")
def _reduce_pi(x: float, q: float) -> float:
    """x - q pi for an integer (or half-integer) q, exact to far below an ulp of the result."""
    r = fma(q, -_PI_A, x)
    r = fma(q, -_PI_B, r)
    r = fma(q, -_PI_C, r)
    return fma(q, -_PI_D, r)


@njit(cache=True, error_model="numpy")
def _sin_poly(r: float) -> float:
    """sin(r) for |r| <= pi/2 (SLEEF's minimax polynomial)."""
    s = r * r
    u = fma(_SP0, s, _SP1)
    u = fma(u, s, _SP2)
    u = fma(u, s, _SP3)
    u = fma(u, s, _SP4)
    u = fma(u, s, _SP5)
    u = fma(u, s, _SP6)
    u = fma(u, s, _SP7)
    u = fma(u, s, _SP8)
    return fma(s, u * r, r)


@njit(cache=True, error_model="numpy")
def fast_sin(x: float) -> float:
    """sin(x) without branches (vectorisable); within 1 ulp for |x| <= FAST_TRIG_LIMIT."""
    q = (x * _INV_PI + _ROUND) - _ROUND
    r = _reduce_pi(x, q)
    odd = q - 2.0 * np.floor(0.5 * q) != 0.0
    return _sin_poly(-r if odd else r)


@njit(cache=True, error_model="numpy")
def fast_cos(x: float) -> float:
    """cos(x) without branches (vectorisable); within 1 ulp for |x| <= FAST_TRIG_LIMIT."""
    # cos x = sin(x - (m + 1/2) pi) (-1)^(m + 1) with m = round(x / pi - 1/2)
    m = (x * _INV_PI - 0.5 + _ROUND) - _ROUND
    r = _reduce_pi(x, m + 0.5)
    even = m - 2.0 * np.floor(0.5 * m) == 0.0
    return _sin_poly(-r if even else r)


@njit(cache=True, error_model="numpy")
def _sin(x: float, fast: bool) -> float:
    return fast_sin(x) if fast else math.sin(x)


@njit(cache=True, error_model="numpy")
def _cos(x: float, fast: bool) -> float:
    return fast_cos(x) if fast else math.cos(x)


@njit(cache=True, error_model="numpy")
def _amax(a: float, b: float) -> float:
    return a if a > b else b


@njit(cache=True, inline="always", error_model="numpy")
def _rk4_point(
    x1: float,
    x2: float,
    v1: float,
    v2: float,
    u1: float,
    u2: float,
    hh1: float,
    hh2: float,
    G: tuple[float, float, float, float, float, float],
    D: tuple[float, float, float, float, float, float],
    dt: float,
    fast: bool,
) -> tuple[float, float, float, float, float]:
    """:func:`rk4_staged` on scalars (same operations in the same order), with hh = h / 2.

    ``G``, ``D``: the stage inputs flattened row-major. Also returns the largest |sin/cos
    argument| (compared with :data:`FAST_TRIG_LIMIT` by the caller).
    """
    q = 0.25 * math.pi
    # stage 1 (t)
    a1 = v1
    a2 = v2
    s1 = q + hh1 * v1
    s2 = hh2 * v2
    b1 = G[0] * x2 * _sin(s1, fast) + u1 + D[0]
    b2 = G[1] * x1 * _cos(s2, fast) + u2 + D[1]
    big = _amax(abs(s1), abs(s2))
    # stage 2 (t + dt/2)
    y1 = x1 + 0.5 * dt * a1
    y2 = x2 + 0.5 * dt * a2
    w1 = v1 + 0.5 * dt * b1
    w2 = v2 + 0.5 * dt * b2
    c1 = w1
    c2 = w2
    s1 = q + hh1 * w1
    s2 = hh2 * w2
    d1 = G[2] * y2 * _sin(s1, fast) + u1 + D[2]
    d2 = G[3] * y1 * _cos(s2, fast) + u2 + D[3]
    big = _amax(big, _amax(abs(s1), abs(s2)))
    # stage 3 (t + dt/2)
    y1 = x1 + 0.5 * dt * c1
    y2 = x2 + 0.5 * dt * c2
    w1 = v1 + 0.5 * dt * d1
    w2 = v2 + 0.5 * dt * d2
    e1 = w1
    e2 = w2
    s1 = q + hh1 * w1
    s2 = hh2 * w2
    f1 = G[2] * y2 * _sin(s1, fast) + u1 + D[2]
    f2 = G[3] * y1 * _cos(s2, fast) + u2 + D[3]
    big = _amax(big, _amax(abs(s1), abs(s2)))
    # stage 4 (t + dt)
    y1 = x1 + dt * e1
    y2 = x2 + dt * e2
    w1 = v1 + dt * f1
    w2 = v2 + dt * f2
    g1 = w1
    g2 = w2
    s1 = q + hh1 * w1
    s2 = hh2 * w2
    k1 = G[4] * y2 * _sin(s1, fast) + u1 + D[4]
    k2 = G[5] * y1 * _cos(s2, fast) + u2 + D[5]
    big = _amax(big, _amax(abs(s1), abs(s2)))
    h6 = dt / 6.0
    return (
        x1 + h6 * (a1 + 2.0 * c1 + 2.0 * e1 + g1),
        x2 + h6 * (a2 + 2.0 * c2 + 2.0 * e2 + g2),
        v1 + h6 * (b1 + 2.0 * d1 + 2.0 * f1 + k1),
        v2 + h6 * (b2 + 2.0 * d2 + 2.0 * f2 + k2),
        big,
    )


@njit(cache=True, error_model="numpy")
def _rk4_point_libm(x1, x2, v1, v2, u1, u2, hh1, hh2, G, D, dt):  # type: ignore[no-untyped-def]
    """:func:`_rk4_point` with libm sin/cos, not inlined (the exact mode needs no speed)."""
    return _rk4_point(x1, x2, v1, v2, u1, u2, hh1, hh2, G, D, dt, False)


@njit(cache=True, error_model="numpy")
def rk4_soa(
    n: int,
    X: np.ndarray,
    Y: np.ndarray,
    U: np.ndarray,
    HH: np.ndarray,
    dt: float,
    G: np.ndarray,
    D: np.ndarray,
    fast: bool,
    big: np.ndarray,
) -> None:
    """:func:`rk4_staged` of n points in structure-of-arrays layout, one vectorisable loop.

    X, Y ``(4, N)`` states in and out; U ``(2, N)`` inputs; HH ``(2, N)`` half of (h1, h2);
    big ``(N,)`` the largest |sin/cos argument| per point. ``fast`` uses
    :func:`fast_sin`/:func:`fast_cos` (vectorised), else libm (bit-identical to rk4_staged).
    """
    Gt = (G[0, 0], G[0, 1], G[1, 0], G[1, 1], G[2, 0], G[2, 1])
    Dt = (D[0, 0], D[0, 1], D[1, 0], D[1, 1], D[2, 0], D[2, 1])
    if fast:
        for p in range(n):
            o1, o2, o3, o4, bg = _rk4_point(
                X[0, p], X[1, p], X[2, p], X[3, p], U[0, p], U[1, p], HH[0, p], HH[1, p], Gt, Dt, dt, True
            )
            Y[0, p] = o1
            Y[1, p] = o2
            Y[2, p] = o3
            Y[3, p] = o4
            big[p] = bg
    else:
        for p in range(n):
            o1, o2, o3, o4, bg = _rk4_point_libm(
                X[0, p], X[1, p], X[2, p], X[3, p], U[0, p], U[1, p], HH[0, p], HH[1, p], Gt, Dt, dt
            )
            Y[0, p] = o1
            Y[1, p] = o2
            Y[2, p] = o3
            Y[3, p] = o4
            big[p] = bg


@njit(cache=True, inline="always", error_model="numpy")
def _chol4(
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
_TRI_A = (0, 1, 1, 2, 2, 2, 3, 3, 3, 3)
_TRI_B = (0, 0, 1, 0, 1, 2, 0, 1, 2, 3)


# ---- lane blocks ------------------------------------------------------------------------------
# The filters of a scenario step are lanes: (agent, filter) pairs, agent-major, filter order
# NOM, PROBE, OUT, in blocks of at most NB lanes whose loops run over the block's lanes padded
# to a multiple of 4 with benign lanes. Lane data live in 1-D arrays, field e of lane l at
# e * NB + l; sigma point s of lane l is point p = _pofs(s, nlp) + l of 1-D point arrays,
# coordinate k at k * NPT + p. NB and NPT are compile-time constants, so the accesses of one array in a loop
# differ by constant offsets and LLVM's loop vectoriser can prove them independent (with 2-D
# arrays, whose row stride is a run-time value, it gives up: "too many memory checks").
NB = 32
NPT = NSIG * NB
# lane inputs
LI_X = 0  # x (4)
LI_P = 4  # P, symmetrised, packed lower triangle (10)
LI_Q = 14  # (Q + Q') / 2, packed (10)
LI_FADE = 24
LI_R = 25  # R00, (R01 + R10) / 2, R11
LI_Y = 28  # measurement (2)
LI_U = 30  # control (2)
LI_HH = 32  # h / 2 (2)
N_LI = 34
# lane outputs
LO_OKA = 0  # 1.0 where the fast time update is valid
LO_BIG = 1  # the largest |sin/cos argument| of the lane's RK4s
LO_XM = 2  # prior x (4)
LO_PM = 6  # prior P, packed (10)
LO_OKB = 16  # 1.0 where the fast measurement update is valid
LO_XP = 17  # posterior x (4)
LO_PP = 21  # posterior P, packed (10)
LO_NU = 31  # innovation (2)
LO_S = 33  # S00, S01, S11
LO_PZZ = 36  # Pzz00, Pzz01, Pzz11
LO_DX = 39  # K nu (4)
LO_POST = 43  # post-fit residual (2)
LO_NIS = 45
LO_L = 46  # Cholesky factor, row-major 4x4 with its zero upper triangle (16)
LO_AC = 62  # update accumulators: predicted measurement (2), Pzz (3), Pxz[:, 0] (4), Pxz[:, 1] (4)
N_LO = 75


@njit(cache=True, inline="always", error_model="numpy")
def _chol_lanes(nlp: int, src: np.ndarray, o: int, LO: np.ndarray, ok_field: int) -> None:
    """:func:`cholesky` of the packed lower triangles ``src[o + e NB + l]`` of every lane."""
    for l in range(nlp):
        Lt = _chol4(
            src[o + l],
            src[o + NB + l],
            src[o + 2 * NB + l],
            src[o + 3 * NB + l],
            src[o + 4 * NB + l],
            src[o + 5 * NB + l],
            src[o + 6 * NB + l],
            src[o + 7 * NB + l],
            src[o + 8 * NB + l],
            src[o + 9 * NB + l],
        )
        LO[ok_field * NB + l] = 1.0 if Lt[0] else 0.0
        z = 0.0
        LO[LO_L * NB + l] = Lt[1]
        LO[(LO_L + 1) * NB + l] = z
        LO[(LO_L + 2) * NB + l] = z
        LO[(LO_L + 3) * NB + l] = z
        LO[(LO_L + 4) * NB + l] = Lt[2]
        LO[(LO_L + 5) * NB + l] = Lt[3]
        LO[(LO_L + 6) * NB + l] = z
        LO[(LO_L + 7) * NB + l] = z
        LO[(LO_L + 8) * NB + l] = Lt[4]
        LO[(LO_L + 9) * NB + l] = Lt[5]
        LO[(LO_L + 10) * NB + l] = Lt[6]
        LO[(LO_L + 11) * NB + l] = z
        LO[(LO_L + 12) * NB + l] = Lt[7]
        LO[(LO_L + 13) * NB + l] = Lt[8]
        LO[(LO_L + 14) * NB + l] = Lt[9]
        LO[(LO_L + 15) * NB + l] = Lt[10]


@njit(cache=True, inline="always", error_model="numpy")
def _sigma_lanes(nlp: int, xs: np.ndarray, xo: int, LO: np.ndarray, c: float, SX: np.ndarray) -> None:
    """:func:`sigma_points` of every lane: x from ``xs[xo + k NB + l]``, factor from LO_L."""
    for s in range(NSIG):
        o = _pofs(s, nlp)
        if s == 0:
            for l in range(nlp):
                SX[o + l] = xs[xo + l]
                SX[NPT + o + l] = xs[xo + NB + l]
                SX[2 * NPT + o + l] = xs[xo + 2 * NB + l]
                SX[3 * NPT + o + l] = xs[xo + 3 * NB + l]
        else:
            # X[1 + j] = x + c L[:, j], X[1 + n + j] = x - c L[:, j]; x + (-d) is x - d exactly
            j = (s - 1) % NX
            sg = 1.0 if s <= NX else -1.0
            lo = (LO_L + j) * NB
            for l in range(nlp):
                SX[o + l] = xs[xo + l] + sg * (c * LO[lo + l])
                SX[NPT + o + l] = xs[xo + NB + l] + sg * (c * LO[lo + 4 * NB + l])
                SX[2 * NPT + o + l] = xs[xo + 2 * NB + l] + sg * (c * LO[lo + 8 * NB + l])
                SX[3 * NPT + o + l] = xs[xo + 3 * NB + l] + sg * (c * LO[lo + 12 * NB + l])


@njit(cache=True, inline="always", error_model="numpy")
def _rk4_x3(
    xa1,
    xa2,
    va1,
    va2,
    ua1,
    ua2,
    ha1,
    ha2,
    xb1,
    xb2,
    vb1,
    vb2,
    ub1,
    ub2,
    hb1,
    hb2,
    xc1,
    xc2,
    vc1,
    vc2,
    uc1,
    uc2,
    hc1,
    hc2,
    G,
    D,
    dt,
    fast,
):  # type: ignore[no-untyped-def]
    """3 independent :func:`rk4_staged` steps, interleaved stage by stage for ILP.

    Arguments per point: x1, x2, v1, v2, u1, u2, h1 / 2, h2 / 2; returns (x1, x2, v1, v2, largest
    |sin/cos argument|) per point."""
    q = 0.25 * math.pi
    sa1 = q + ha1 * va1
    sa2 = ha2 * va2
    sb1 = q + hb1 * vb1
    sb2 = hb2 * vb2
    sc1 = q + hc1 * vc1
    sc2 = hc2 * vc2
    ta1 = _sin(sa1, fast)
    ta2 = _cos(sa2, fast)
    tb1 = _sin(sb1, fast)
    tb2 = _cos(sb2, fast)
    tc1 = _sin(sc1, fast)
    tc2 = _cos(sc2, fast)
    ma = _amax(abs(sa1), abs(sa2))
    ba1 = G[0] * xa2 * ta1 + ua1 + D[0]
    ba2 = G[1] * xa1 * ta2 + ua2 + D[1]
    mb = _amax(abs(sb1), abs(sb2))
    bb1 = G[0] * xb2 * tb1 + ub1 + D[0]
    bb2 = G[1] * xb1 * tb2 + ub2 + D[1]
    mc = _amax(abs(sc1), abs(sc2))
    bc1 = G[0] * xc2 * tc1 + uc1 + D[0]
    bc2 = G[1] * xc1 * tc2 + uc2 + D[1]
    ya1 = xa1 + 0.5 * dt * va1
    ya2 = xa2 + 0.5 * dt * va2
    ca1 = va1 + 0.5 * dt * ba1
    ca2 = va2 + 0.5 * dt * ba2
    sa1 = q + ha1 * ca1
    sa2 = ha2 * ca2
    yb1 = xb1 + 0.5 * dt * vb1
    yb2 = xb2 + 0.5 * dt * vb2
    cb1 = vb1 + 0.5 * dt * bb1
    cb2 = vb2 + 0.5 * dt * bb2
    sb1 = q + hb1 * cb1
    sb2 = hb2 * cb2
    yc1 = xc1 + 0.5 * dt * vc1
    yc2 = xc2 + 0.5 * dt * vc2
    cc1 = vc1 + 0.5 * dt * bc1
    cc2 = vc2 + 0.5 * dt * bc2
    sc1 = q + hc1 * cc1
    sc2 = hc2 * cc2
    ta1 = _sin(sa1, fast)
    ta2 = _cos(sa2, fast)
    tb1 = _sin(sb1, fast)
    tb2 = _cos(sb2, fast)
    tc1 = _sin(sc1, fast)
    tc2 = _cos(sc2, fast)
    ma = _amax(ma, _amax(abs(sa1), abs(sa2)))
    da1 = G[2] * ya2 * ta1 + ua1 + D[2]
    da2 = G[3] * ya1 * ta2 + ua2 + D[3]
    mb = _amax(mb, _amax(abs(sb1), abs(sb2)))
    db1 = G[2] * yb2 * tb1 + ub1 + D[2]
    db2 = G[3] * yb1 * tb2 + ub2 + D[3]
    mc = _amax(mc, _amax(abs(sc1), abs(sc2)))
    dc1 = G[2] * yc2 * tc1 + uc1 + D[2]
    dc2 = G[3] * yc1 * tc2 + uc2 + D[3]
    ya1 = xa1 + 0.5 * dt * ca1
    ya2 = xa2 + 0.5 * dt * ca2
    ea1 = va1 + 0.5 * dt * da1
    ea2 = va2 + 0.5 * dt * da2
    sa1 = q + ha1 * ea1
    sa2 = ha2 * ea2
    yb1 = xb1 + 0.5 * dt * cb1
    yb2 = xb2 + 0.5 * dt * cb2
    eb1 = vb1 + 0.5 * dt * db1
    eb2 = vb2 + 0.5 * dt * db2
    sb1 = q + hb1 * eb1
    sb2 = hb2 * eb2
    yc1 = xc1 + 0.5 * dt * cc1
    yc2 = xc2 + 0.5 * dt * cc2
    ec1 = vc1 + 0.5 * dt * dc1
    ec2 = vc2 + 0.5 * dt * dc2
    sc1 = q + hc1 * ec1
    sc2 = hc2 * ec2
    ta1 = _sin(sa1, fast)
    ta2 = _cos(sa2, fast)
    tb1 = _sin(sb1, fast)
    tb2 = _cos(sb2, fast)
    tc1 = _sin(sc1, fast)
    tc2 = _cos(sc2, fast)
    ma = _amax(ma, _amax(abs(sa1), abs(sa2)))
    fa1 = G[2] * ya2 * ta1 + ua1 + D[2]
    fa2 = G[3] * ya1 * ta2 + ua2 + D[3]
    mb = _amax(mb, _amax(abs(sb1), abs(sb2)))
    fb1 = G[2] * yb2 * tb1 + ub1 + D[2]
    fb2 = G[3] * yb1 * tb2 + ub2 + D[3]
    mc = _amax(mc, _amax(abs(sc1), abs(sc2)))
    fc1 = G[2] * yc2 * tc1 + uc1 + D[2]
    fc2 = G[3] * yc1 * tc2 + uc2 + D[3]
    ya1 = xa1 + dt * ea1
    ya2 = xa2 + dt * ea2
    ga1 = va1 + dt * fa1
    ga2 = va2 + dt * fa2
    sa1 = q + ha1 * ga1
    sa2 = ha2 * ga2
    yb1 = xb1 + dt * eb1
    yb2 = xb2 + dt * eb2
    gb1 = vb1 + dt * fb1
    gb2 = vb2 + dt * fb2
    sb1 = q + hb1 * gb1
    sb2 = hb2 * gb2
    yc1 = xc1 + dt * ec1
    yc2 = xc2 + dt * ec2
    gc1 = vc1 + dt * fc1
    gc2 = vc2 + dt * fc2
    sc1 = q + hc1 * gc1
    sc2 = hc2 * gc2
    ta1 = _sin(sa1, fast)
    ta2 = _cos(sa2, fast)
    tb1 = _sin(sb1, fast)
    tb2 = _cos(sb2, fast)
    tc1 = _sin(sc1, fast)
    tc2 = _cos(sc2, fast)
    ma = _amax(ma, _amax(abs(sa1), abs(sa2)))
    ka1 = G[4] * ya2 * ta1 + ua1 + D[4]
    ka2 = G[5] * ya1 * ta2 + ua2 + D[5]
    mb = _amax(mb, _amax(abs(sb1), abs(sb2)))
    kb1 = G[4] * yb2 * tb1 + ub1 + D[4]
    kb2 = G[5] * yb1 * tb2 + ub2 + D[5]
    mc = _amax(mc, _amax(abs(sc1), abs(sc2)))
    kc1 = G[4] * yc2 * tc1 + uc1 + D[4]
    kc2 = G[5] * yc1 * tc2 + uc2 + D[5]
    h6 = dt / 6.0
    return (
        xa1 + h6 * (va1 + 2.0 * ca1 + 2.0 * ea1 + ga1),
        xa2 + h6 * (va2 + 2.0 * ca2 + 2.0 * ea2 + ga2),
        va1 + h6 * (ba1 + 2.0 * da1 + 2.0 * fa1 + ka1),
        va2 + h6 * (ba2 + 2.0 * da2 + 2.0 * fa2 + ka2),
        ma,
        xb1 + h6 * (vb1 + 2.0 * cb1 + 2.0 * eb1 + gb1),
        xb2 + h6 * (vb2 + 2.0 * cb2 + 2.0 * eb2 + gb2),
        vb1 + h6 * (bb1 + 2.0 * db1 + 2.0 * fb1 + kb1),
        vb2 + h6 * (bb2 + 2.0 * db2 + 2.0 * fb2 + kb2),
        mb,
        xc1 + h6 * (vc1 + 2.0 * cc1 + 2.0 * ec1 + gc1),
        xc2 + h6 * (vc2 + 2.0 * cc2 + 2.0 * ec2 + gc2),
        vc1 + h6 * (bc1 + 2.0 * dc1 + 2.0 * fc1 + kc1),
        vc2 + h6 * (bc2 + 2.0 * dc2 + 2.0 * fc2 + kc2),
        mc,
    )


@njit(cache=True, error_model="numpy")
def _pofs(s: int, nlp: int) -> int:
    """Offset of sigma point s in the point arrays: three chains of three points, NPT // 3 apart."""
    return (s // 3) * (3 * NB) + (s % 3) * nlp


@njit(cache=True, error_model="numpy")
def _rk4_points(
    nlp: int, SX: np.ndarray, SU: np.ndarray, SY: np.ndarray, SB: np.ndarray, dt: float, Gt, Dt, fast: bool
) -> None:  # type: ignore[no-untyped-def]
    """:func:`rk4_staged` of the 9 nlp sigma points of a block (``SU``: u1, u2, h1/2, h2/2).

    Three independent points per iteration (chains NPT // 3 apart, see :func:`_pofs`) give
    the out-of-order core independent work while one RK4's sin/cos chain is in flight.
    ``SB`` receives each point's largest |sin/cos argument|.
    """
    T3 = 3 * NB
    if fast:
        for p in range(3 * nlp):
            r = _rk4_x3(
                SX[p], SX[NPT + p], SX[2 * NPT + p], SX[3 * NPT + p],
                SU[p], SU[NPT + p], SU[2 * NPT + p], SU[3 * NPT + p],
                SX[T3 + p], SX[NPT + T3 + p], SX[2 * NPT + T3 + p], SX[3 * NPT + T3 + p],
                SU[T3 + p], SU[NPT + T3 + p], SU[2 * NPT + T3 + p], SU[3 * NPT + T3 + p],
                SX[2 * T3 + p], SX[NPT + 2 * T3 + p], SX[2 * NPT + 2 * T3 + p], SX[3 * NPT + 2 * T3 + p],
                SU[2 * T3 + p], SU[NPT + 2 * T3 + p], SU[2 * NPT + 2 * T3 + p], SU[3 * NPT + 2 * T3 + p],
                Gt, Dt, dt, True,
            )  # fmt: skip
            for c in range(3):
                o = c * T3 + p
                SY[o] = r[5 * c]
                SY[NPT + o] = r[5 * c + 1]
                SY[2 * NPT + o] = r[5 * c + 2]
                SY[3 * NPT + o] = r[5 * c + 3]
                SB[o] = r[5 * c + 4]
    else:
        for s in range(NSIG):
            for l in range(nlp):
                o = _pofs(s, nlp) + l
                y0, y1, y2, y3, big = _rk4_point_libm(
                    SX[o], SX[NPT + o], SX[2 * NPT + o], SX[3 * NPT + o],
                    SU[o], SU[NPT + o], SU[2 * NPT + o], SU[3 * NPT + o],
                    Gt, Dt, dt,
                )  # fmt: skip
                SY[o] = y0
                SY[NPT + o] = y1
                SY[2 * NPT + o] = y2
                SY[3 * NPT + o] = y3
                SB[o] = big


@njit(cache=True, error_model="numpy")
def _predict_block(
    nlp: int,
    LI: np.ndarray,
    LO: np.ndarray,
    SX: np.ndarray,
    SY: np.ndarray,
    SU: np.ndarray,
    SB: np.ndarray,
    csig: float,
    Wm: np.ndarray,
    Wc: np.ndarray,
    dt: float,
    G: np.ndarray,
    D: np.ndarray,
    fast: bool,
) -> None:
    """:func:`ukf_predict_staged` of the ``nlp`` lanes of a block, in vectorisable loops.

    Reads the LI_* fields of ``LI (N_LI * NB,)``; writes LO_OKA, LO_BIG, LO_XM, LO_PM (and
    LO_L) of ``LO (N_LO * NB,)``. LO_OKA is 0 where P is not positive definite or a sin/cos
    argument exceeded :data:`FAST_TRIG_LIMIT`: such a lane must be redone by
    :func:`ukf_predict_staged` (jitter fallback, libm). ``SY (4 * NPT,)`` receives the
    propagated sigma points; ``SX``, ``SU (4 * NPT,)`` and ``SB (NPT,)`` are scratch.
    """
    _chol_lanes(nlp, LI, LI_P * NB, LO, LO_OKA)
    _sigma_lanes(nlp, LI, LI_X * NB, LO, csig, SX)
    for s in range(NSIG):
        o = _pofs(s, nlp)
        for l in range(nlp):
            SU[o + l] = LI[LI_U * NB + l]
            SU[NPT + o + l] = LI[(LI_U + 1) * NB + l]
            SU[2 * NPT + o + l] = LI[LI_HH * NB + l]
            SU[3 * NPT + o + l] = LI[(LI_HH + 1) * NB + l]
    Gt = (G[0, 0], G[0, 1], G[1, 0], G[1, 1], G[2, 0], G[2, 1])
    Dt = (D[0, 0], D[0, 1], D[1, 0], D[1, 1], D[2, 0], D[2, 1])
    _rk4_points(nlp, SX, SU, SY, SB, dt, Gt, Dt, fast)
    # x^- = sum_i Wm_i X_i, in the scalar loop's order; the largest trig argument
    xo = LO_XM * NB
    for l in range(nlp):
        LO[xo + l] = 0.0
        LO[xo + NB + l] = 0.0
        LO[xo + 2 * NB + l] = 0.0
        LO[xo + 3 * NB + l] = 0.0
        LO[LO_BIG * NB + l] = 0.0
    for s in range(NSIG):
        w = Wm[s]
        o = _pofs(s, nlp)
        for l in range(nlp):
            LO[xo + l] += w * SY[o + l]
            LO[xo + NB + l] += w * SY[NPT + o + l]
            LO[xo + 2 * NB + l] += w * SY[2 * NPT + o + l]
            LO[xo + 3 * NB + l] += w * SY[3 * NPT + o + l]
            bg = SB[o + l]
            cur = LO[LO_BIG * NB + l]
            LO[LO_BIG * NB + l] = bg if bg > cur else cur
    # P^- = fade sum_i Wc_i dX_i dX_i' + (Q + Q') / 2
    po = LO_PM * NB
    for l in range(nlp):
        LO[po + l] = 0.0
        LO[po + NB + l] = 0.0
        LO[po + 2 * NB + l] = 0.0
        LO[po + 3 * NB + l] = 0.0
        LO[po + 4 * NB + l] = 0.0
        LO[po + 5 * NB + l] = 0.0
        LO[po + 6 * NB + l] = 0.0
        LO[po + 7 * NB + l] = 0.0
        LO[po + 8 * NB + l] = 0.0
        LO[po + 9 * NB + l] = 0.0
    for s in range(NSIG):
        w = Wc[s]
        o = _pofs(s, nlp)
        for l in range(nlp):
            e0 = SY[o + l] - LO[xo + l]
            e1 = SY[NPT + o + l] - LO[xo + NB + l]
            e2 = SY[2 * NPT + o + l] - LO[xo + 2 * NB + l]
            e3 = SY[3 * NPT + o + l] - LO[xo + 3 * NB + l]
            LO[po + l] += w * e0 * e0
            LO[po + NB + l] += w * e1 * e0
            LO[po + 2 * NB + l] += w * e1 * e1
            LO[po + 3 * NB + l] += w * e2 * e0
            LO[po + 4 * NB + l] += w * e2 * e1
            LO[po + 5 * NB + l] += w * e2 * e2
            LO[po + 6 * NB + l] += w * e3 * e0
            LO[po + 7 * NB + l] += w * e3 * e1
            LO[po + 8 * NB + l] += w * e3 * e2
            LO[po + 9 * NB + l] += w * e3 * e3
    for l in range(nlp):
        fd = LI[LI_FADE * NB + l]
        LO[po + l] = fd * LO[po + l] + LI[LI_Q * NB + l]
        LO[po + NB + l] = fd * LO[po + NB + l] + LI[(LI_Q + 1) * NB + l]
        LO[po + 2 * NB + l] = fd * LO[po + 2 * NB + l] + LI[(LI_Q + 2) * NB + l]
        LO[po + 3 * NB + l] = fd * LO[po + 3 * NB + l] + LI[(LI_Q + 3) * NB + l]
        LO[po + 4 * NB + l] = fd * LO[po + 4 * NB + l] + LI[(LI_Q + 4) * NB + l]
        LO[po + 5 * NB + l] = fd * LO[po + 5 * NB + l] + LI[(LI_Q + 5) * NB + l]
        LO[po + 6 * NB + l] = fd * LO[po + 6 * NB + l] + LI[(LI_Q + 6) * NB + l]
        LO[po + 7 * NB + l] = fd * LO[po + 7 * NB + l] + LI[(LI_Q + 7) * NB + l]
        LO[po + 8 * NB + l] = fd * LO[po + 8 * NB + l] + LI[(LI_Q + 8) * NB + l]
        LO[po + 9 * NB + l] = fd * LO[po + 9 * NB + l] + LI[(LI_Q + 9) * NB + l]
        # not (big <= limit): a NaN argument also goes to the libm path
        if not LO[LO_BIG * NB + l] <= FAST_TRIG_LIMIT:
            LO[LO_OKA * NB + l] = 0.0


@njit(cache=True, error_model="numpy")
def _update_block(
    nlp: int,
    LI: np.ndarray,
    LO: np.ndarray,
    SX: np.ndarray,
    csig: float,
    Wm: np.ndarray,
    Wc: np.ndarray,
) -> None:
    """:func:`ukf_update` (position measurement, redrawn sigma points) of the lanes of a block.

    Reads LO_XM, LO_PM and the LI_R, LI_Y fields; writes LO_OKB, LO_XP, LO_PP, LO_NU, LO_S,
    LO_PZZ, LO_DX, LO_POST, LO_NIS. LO_OKB is 0 where P^- or S is not positive definite (the
    lane must be redone by :func:`ukf_update`). ``SX (4 * NPT,)`` is scratch.
    """
    xo = LO_XM * NB
    po = LO_PM * NB
    pp = LO_PP * NB
    # cholesky_jitter first symmetrises P^- in place: LO_PP holds the symmetrised prior
    for l in range(nlp):
        LO[pp + l] = LO[po + l]
        LO[pp + NB + l] = 0.5 * (LO[po + NB + l] + LO[po + NB + l])
        LO[pp + 2 * NB + l] = LO[po + 2 * NB + l]
        LO[pp + 3 * NB + l] = 0.5 * (LO[po + 3 * NB + l] + LO[po + 3 * NB + l])
        LO[pp + 4 * NB + l] = 0.5 * (LO[po + 4 * NB + l] + LO[po + 4 * NB + l])
        LO[pp + 5 * NB + l] = LO[po + 5 * NB + l]
        LO[pp + 6 * NB + l] = 0.5 * (LO[po + 6 * NB + l] + LO[po + 6 * NB + l])
        LO[pp + 7 * NB + l] = 0.5 * (LO[po + 7 * NB + l] + LO[po + 7 * NB + l])
        LO[pp + 8 * NB + l] = 0.5 * (LO[po + 8 * NB + l] + LO[po + 8 * NB + l])
        LO[pp + 9 * NB + l] = LO[po + 9 * NB + l]
    _chol_lanes(nlp, LO, pp, LO, LO_OKB)
    _sigma_lanes(nlp, LO, xo, LO, csig, SX)
    # predicted measurement h(x) = (x1, x2), then Pzz and Pxz from the residuals
    ac = LO_AC * NB
    for l in range(nlp):
        for e in range(13):
            LO[ac + e * NB + l] = 0.0
    for s in range(NSIG):
        w = Wm[s]
        o = _pofs(s, nlp)
        for l in range(nlp):
            LO[ac + l] += w * SX[o + l]
            LO[ac + NB + l] += w * SX[NPT + o + l]
    for s in range(NSIG):
        w = Wc[s]
        o = _pofs(s, nlp)
        for l in range(nlp):
            z0 = SX[o + l] - LO[ac + l]
            z1 = SX[NPT + o + l] - LO[ac + NB + l]
            LO[ac + 2 * NB + l] += w * z0 * z0
            LO[ac + 3 * NB + l] += w * z0 * z1
            LO[ac + 4 * NB + l] += w * z1 * z1
            d0 = w * (SX[o + l] - LO[xo + l])
            d1 = w * (SX[NPT + o + l] - LO[xo + NB + l])
            d2 = w * (SX[2 * NPT + o + l] - LO[xo + 2 * NB + l])
            d3 = w * (SX[3 * NPT + o + l] - LO[xo + 3 * NB + l])
            LO[ac + 5 * NB + l] += d0 * z0
            LO[ac + 6 * NB + l] += d1 * z0
            LO[ac + 7 * NB + l] += d2 * z0
            LO[ac + 8 * NB + l] += d3 * z0
            LO[ac + 9 * NB + l] += d0 * z1
            LO[ac + 10 * NB + l] += d1 * z1
            LO[ac + 11 * NB + l] += d2 * z1
            LO[ac + 12 * NB + l] += d3 * z1
    for l in range(nlp):
        zh0 = LO[ac + l]
        zh1 = LO[ac + NB + l]
        s00 = LO[ac + 2 * NB + l]
        s01 = LO[ac + 3 * NB + l]
        s11 = LO[ac + 4 * NB + l]
        S00 = s00 + LI[LI_R * NB + l]
        S01 = s01 + LI[(LI_R + 1) * NB + l]
        S11 = s11 + LI[(LI_R + 2) * NB + l]
        ok = S00 > 0.0
        l00 = math.sqrt(S00)
        l10 = S01 / l00
        dd = S11 - l10 * l10
        ok = ok & (dd > 0.0)
        l11 = math.sqrt(dd)
        if not ok:
            LO[LO_OKB * NB + l] = 0.0
        y0 = LI[LI_Y * NB + l]
        y1 = LI[(LI_Y + 1) * NB + l]
        nu0 = y0 - zh0
        nu1 = y1 - zh1
        w0 = nu0 / l00
        w1 = (nu1 - l10 * w0) / l11
        LO[LO_NIS * NB + l] = w0 * w0 + w1 * w1
        LO[LO_NU * NB + l] = nu0
        LO[(LO_NU + 1) * NB + l] = nu1
        LO[LO_S * NB + l] = S00
        LO[(LO_S + 1) * NB + l] = S01
        LO[(LO_S + 2) * NB + l] = S11
        LO[LO_PZZ * NB + l] = s00
        LO[(LO_PZZ + 1) * NB + l] = s01
        LO[(LO_PZZ + 2) * NB + l] = s11
        # K = Pxz S^-1 row by row, via the Cholesky factor of S
        g0 = LO[ac + 5 * NB + l] / l00
        g1 = (LO[ac + 9 * NB + l] - l10 * g0) / l11
        k01 = g1 / l11
        k00 = (g0 - l10 * k01) / l00
        g0 = LO[ac + 6 * NB + l] / l00
        g1 = (LO[ac + 10 * NB + l] - l10 * g0) / l11
        k11 = g1 / l11
        k10 = (g0 - l10 * k11) / l00
        g0 = LO[ac + 7 * NB + l] / l00
        g1 = (LO[ac + 11 * NB + l] - l10 * g0) / l11
        k21 = g1 / l11
        k20 = (g0 - l10 * k21) / l00
        g0 = LO[ac + 8 * NB + l] / l00
        g1 = (LO[ac + 12 * NB + l] - l10 * g0) / l11
        k31 = g1 / l11
        k30 = (g0 - l10 * k31) / l00
        dx0 = k00 * nu0 + k01 * nu1
        dx1 = k10 * nu0 + k11 * nu1
        dx2 = k20 * nu0 + k21 * nu1
        dx3 = k30 * nu0 + k31 * nu1
        LO[LO_DX * NB + l] = dx0
        LO[(LO_DX + 1) * NB + l] = dx1
        LO[(LO_DX + 2) * NB + l] = dx2
        LO[(LO_DX + 3) * NB + l] = dx3
        xp0 = LO[xo + l] + dx0
        xp1 = LO[xo + NB + l] + dx1
        LO[LO_XP * NB + l] = xp0
        LO[(LO_XP + 1) * NB + l] = xp1
        LO[(LO_XP + 2) * NB + l] = LO[xo + 2 * NB + l] + dx2
        LO[(LO_XP + 3) * NB + l] = LO[xo + 3 * NB + l] + dx3
        # P+ = P^- - K S K' (S10 = S01)
        t00 = S00 * k00 + S01 * k01
        t01 = S01 * k00 + S11 * k01
        t10 = S00 * k10 + S01 * k11
        t11 = S01 * k10 + S11 * k11
        t20 = S00 * k20 + S01 * k21
        t21 = S01 * k20 + S11 * k21
        t30 = S00 * k30 + S01 * k31
        t31 = S01 * k30 + S11 * k31
        LO[pp + l] = LO[pp + l] - (k00 * t00 + k01 * t01)
        LO[pp + NB + l] = LO[pp + NB + l] - (k10 * t00 + k11 * t01)
        LO[pp + 2 * NB + l] = LO[pp + 2 * NB + l] - (k10 * t10 + k11 * t11)
        LO[pp + 3 * NB + l] = LO[pp + 3 * NB + l] - (k20 * t00 + k21 * t01)
        LO[pp + 4 * NB + l] = LO[pp + 4 * NB + l] - (k20 * t10 + k21 * t11)
        LO[pp + 5 * NB + l] = LO[pp + 5 * NB + l] - (k20 * t20 + k21 * t21)
        LO[pp + 6 * NB + l] = LO[pp + 6 * NB + l] - (k30 * t00 + k31 * t01)
        LO[pp + 7 * NB + l] = LO[pp + 7 * NB + l] - (k30 * t10 + k31 * t11)
        LO[pp + 8 * NB + l] = LO[pp + 8 * NB + l] - (k30 * t20 + k31 * t21)
        LO[pp + 9 * NB + l] = LO[pp + 9 * NB + l] - (k30 * t30 + k31 * t31)
        LO[LO_POST * NB + l] = y0 - xp0
        LO[(LO_POST + 1) * NB + l] = y1 - xp1


@njit(cache=True, error_model="numpy")
def _lane_qr(LI, bk, ll, i, f, b, use_aukf, Qnom, Rnom, Qa, Ra, fade, Q_probe, Q_out, R_probe, R_out):  # type: ignore[no-untyped-def]
    """Lane (bk, ll)'s (Q + Q') / 2, R and fading factor: filter f of agent i in scenario b."""
    for e in range(10):
        pa = _TRI_A[e]
        pb = _TRI_B[e]
        if f == NOM:
            qv = 0.5 * (Qnom[pa, pb] + Qnom[pb, pa])
        elif use_aukf:
            qv = 0.5 * (Qa[b, i, pa, pb] + Qa[b, i, pb, pa])
        elif f == PROBE:
            qv = 0.5 * (Q_probe[b, i, pa, pb] + Q_probe[b, i, pb, pa])
        else:
            qv = 0.5 * (Q_out[b, i, pa, pb] + Q_out[b, i, pb, pa])
        LI[bk, (LI_Q + e) * NB + ll] = qv
    if f == NOM:
        r00 = Rnom[0, 0]
        r01 = 0.5 * (Rnom[0, 1] + Rnom[1, 0])
        r11 = Rnom[1, 1]
    elif use_aukf:
        r00 = Ra[b, i, 0, 0]
        r01 = 0.5 * (Ra[b, i, 0, 1] + Ra[b, i, 1, 0])
        r11 = Ra[b, i, 1, 1]
    elif f == PROBE:
        r00 = R_probe[b, i, 0, 0]
        r01 = 0.5 * (R_probe[b, i, 0, 1] + R_probe[b, i, 1, 0])
        r11 = R_probe[b, i, 1, 1]
    else:
        r00 = R_out[b, i, 0, 0]
        r01 = 0.5 * (R_out[b, i, 0, 1] + R_out[b, i, 1, 0])
        r11 = R_out[b, i, 1, 1]
    LI[bk, LI_R * NB + ll] = r00
    LI[bk, (LI_R + 1) * NB + ll] = r01
    LI[bk, (LI_R + 2) * NB + ll] = r11
    LI[bk, LI_FADE * NB + ll] = fade[b, i] if use_aukf else 1.0


@njit(cache=True, error_model="numpy")
def _filter_qr(Qf, Rf, want_q, i, f, b, use_aukf, Qnom, Rnom, Qa, Ra, Q_probe, Q_out, R_probe, R_out):  # type: ignore[no-untyped-def]
    """Filter f of agent i's (Q, R) into the scratch ``Qf`` (only ``want_q``) and ``Rf``."""
    if want_q:
        for p in range(NX):
            for q in range(NX):
                if f == NOM:
                    Qf[p, q] = Qnom[p, q]
                elif use_aukf:
                    Qf[p, q] = Qa[b, i, p, q]
                elif f == PROBE:
                    Qf[p, q] = Q_probe[b, i, p, q]
                else:
                    Qf[p, q] = Q_out[b, i, p, q]
    for p in range(NZ):
        for q in range(NZ):
            if f == NOM:
                Rf[p, q] = Rnom[p, q]
            elif use_aukf:
                Rf[p, q] = Ra[b, i, p, q]
            elif f == PROBE:
                Rf[p, q] = R_probe[b, i, p, q]
            else:
                Rf[p, q] = R_out[b, i, p, q]


@njit(cache=True, error_model="numpy")
def _clean(v: float) -> float:
    """``np.nan_to_num(v, nan=1e12, posinf=1e12, neginf=-1e12)``."""
    if math.isnan(v):
        return 1e12
    if v == math.inf:
        return 1e12
    if v == -math.inf:
        return -1e12
    return v


@njit(cache=True, error_model="numpy")
def _finish_scenario(
    b: int,
    n: int,
    energy: np.ndarray,
    nis: np.ndarray,
    logdet: np.ndarray,
    n_meas: np.ndarray,
    postfit: np.ndarray,
    hph: np.ndarray,
    rmse: np.ndarray,
    nees: np.ndarray,
    rec_x: np.ndarray,
    rec_xh: np.ndarray,
    rec_u: np.ndarray,
    record: bool,
) -> None:
    """Scenario b's period sums -> the reported means (``sim.step`` of old did this in numpy)."""
    st = float(max(n, 1))
    for i in range(n_meas.shape[1]):
        nm = max(n_meas[b, i], 1.0)
        for f in range(3):
            energy[b, i, f] = _clean(energy[b, i, f])
            nis[b, i, f] = _clean(nis[b, i, f] / nm)
            logdet[b, i, f] = _clean(logdet[b, i, f] / nm)
        postfit[b, i] = _clean(postfit[b, i] / nm)
        hph[b, i] = _clean(hph[b, i] / nm)
        se = rmse[b, i]
        rmse[b, i] = _clean(math.sqrt((0.0 if se < 0.0 else se) / st))  # np.maximum keeps NaN
        nees[b, i] = _clean(nees[b, i] / st)
    if record:
        for s in range(rec_x.shape[1]):
            for i in range(rec_x.shape[2]):
                for q in range(NX):
                    rec_x[b, s, i, q] = _clean(rec_x[b, s, i, q])
                    rec_xh[b, s, i, q] = _clean(rec_xh[b, s, i, q])
                for q in range(2):
                    rec_u[b, s, i, q] = _clean(rec_u[b, s, i, q])


@njit(cache=True, error_model="numpy")
def _beta(a: float, nu: float, mu: float, l1: float, l2: float) -> float:
    """:func:`beta_patch` with its patch coefficients l1, l2 computed once per call."""
    if abs(a) > mu:
        return spow(a, nu)
    sg = 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)
    return l1 * a + l2 * sg * a * a


@njit(cache=True, error_model="numpy")
def run_period(
    T: int,
    prm: KernelParams,
    ep: EpisodeConst,
    cov: FilterCov,
    drw: Draws,
    kst: KernelState,
    buf: PeriodBuffers,
    opt: KernelOptions,
) -> None:
    """Advance every live scenario of the batch by T plant steps.

    The records are those of :mod:`mas_rukf_env.core.layout`: ``prm`` what the config fixes,
    ``ep`` the episode constants, ``cov`` the period's covariances of the grid UKF and the
    output filter, ``drw`` the period's draws, ``kst`` the state (advanced in place; ``k`` by
    the steps run), ``buf`` the outputs, ``opt`` what the call runs. The outputs are as
    :class:`mas_rukf_env.core.sim.PeriodOutput` reports them (sums over the period divided by
    the measurements received or the steps run, non-finite values replaced by +-1e12):
    energy (B, A, 3) sum of nu'nu; nis (B, A, 3) mean NIS; logdet (B, A, 3) mean log det S (so
    that nis + logdet is the mean innovation NLL without 2 log 2 pi); n_meas, msgs (B, A)
    measurements and neighbour messages received; postfit, hph (B, A) output filter's mean
    post-fit residual energy and tr(H P+ H') = tr(Pzz S^-1 R); rmse, nees (B, A) its true
    position RMSE and mean NEES; steps (B,) plant steps run; rec_x, rec_xh (B, T, A, 4);
    rec_u (B, T, A, 2).

    ``fast_trig`` evaluates the RK4's sin/cos with :func:`fast_sin`/:func:`fast_cos` (within 1
    ulp of libm); ``False`` gives results bit-identical to a loop over the scalar helpers
    (:func:`rk4_staged`, :func:`ukf_predict_staged`, :func:`ukf_update`).

    The filters of one scenario step run as lanes (agent-major, filter order NOM, PROBE, OUT)
    in blocks of :data:`NB` through :func:`_predict_block` and :func:`_update_block`, whose
    loops LLVM vectorises; their results are then committed lane by lane in that order,
    so a side filter that broke restarts from the output filter's previous posterior exactly as
    in the scalar loop. A lane whose fast path failed (P or S not positive definite, a large
    sin/cos argument, range-bearing measurement, no sigma-point redraw) is redone by the scalar
    helpers, which carry the jitter fallback.
    """
    # the records' fields as locals (the body reads them as plain variables)
    dt = prm.dt
    n_total = prm.n_total
    h1 = prm.h1
    h2 = prm.h2
    gains = prm.gains
    switch = prm.switch
    damp = prm.damp
    dfreq = prm.dfreq
    fmode = prm.fmode
    fdist = prm.fdist
    bound = prm.bound
    mtype = prm.mtype
    Hm = prm.Hm
    p_meas_drop = prm.p_meas_drop
    adj = prm.adj
    bl = prm.bl
    fault_mode = prm.fault_mode
    fprof = prm.fprof
    p_link_drop = prm.p_link_drop
    nu_c = prm.nu_c
    sigma1 = prm.sigma1
    sigma2 = prm.sigma2
    mu = prm.mu
    K1 = prm.K1
    K2 = prm.K2
    krob = prm.krob
    eps = prm.eps
    k_u = prm.k_u
    delta = prm.delta
    order = prm.order
    cnorm = prm.cnorm
    cclip = prm.cclip
    wmin = prm.wmin
    wmax = prm.wmax
    epsw = prm.epsw
    true_fb = prm.true_fb
    Wm = prm.Wm
    Wc = prm.Wc
    csig = prm.csig
    jitter = prm.jitter
    redraw = prm.redraw
    cgain = prm.cgain
    Qnom = prm.Qnom
    Rnom = prm.Rnom
    a_win = prm.a_win
    a_thr = prm.a_thr
    a_fmax = prm.a_fmax
    LQ = ep.LQ
    LR = ep.LR
    fscale = ep.fscale
    dscale = ep.dscale
    aukf = ep.aukf
    Q_probe = cov.Q_probe
    Q_out = cov.Q_out
    R_probe = cov.R_probe
    R_out = cov.R_out
    wz = drw.wz
    vz = drw.vz
    mu_drop = drw.mu_drop
    lu_drop = drw.lu_drop
    k = kst.k
    x = kst.x
    W = kst.W
    xf = kst.xf
    Pf = kst.Pf
    hist = kst.hist
    recv = kst.recv
    Qa = kst.Qa
    Ra = kst.Ra
    win = kst.win
    wcount = kst.wcount
    fade = kst.fade
    status = kst.status
    t_div = kst.t_div
    resets = kst.resets
    energy = buf.energy
    nis = buf.nis
    logdet = buf.logdet
    n_meas = buf.n_meas
    msgs = buf.msgs
    postfit = buf.postfit
    hph = buf.hph
    rmse = buf.rmse
    nees = buf.nees
    steps = buf.steps
    rec_x = buf.rec_x
    rec_xh = buf.rec_xh
    rec_u = buf.rec_u
    run_nom = opt.run_nom
    run_probe = opt.run_probe
    record = opt.record
    fast_trig = opt.fast_trig
    B = x.shape[0]
    A = x.shape[1]
    H = hist.shape[1]
    Nb = W.shape[3]
    L = np.empty((NX, NX))
    Xs = np.empty((NSIG, NX))
    Xf = np.empty((NSIG, NX))
    Z = np.empty((NSIG, NZ))
    Kg = np.empty((NX, NZ))
    nu = np.empty(NZ)
    S = np.empty((NZ, NZ))
    Pzz = np.empty((NZ, NZ))
    dxv = np.empty(NX)
    post = np.empty(NZ)
    y = np.empty(NZ)
    ya = np.empty((A, NZ))
    xn = np.empty(NX)
    xi = np.empty(Nb)
    xc = np.empty((A, NX))  # what each agent's controller uses for itself
    u = np.empty((A, 2))
    delta_f = np.empty(A)
    csum = np.empty((A, NX))
    ncount = np.empty(A)
    Qf = np.empty((NX, NX))
    Rf = np.empty((NZ, NZ))
    Gp = np.empty((3, 2))
    Dp = np.empty((3, 2))
    Gf = np.empty((3, 2))
    Df = np.empty((3, 2))
    for a in range(A):
        c = 0.0
        for j in range(A):
            if adj[a, j] > 0.0:
                c += 1.0
        ncount[a] = c
    slope = 2.0 * k_u * krob / eps  # m k_u k / eps with m = 2, Eq. (8)
    bl1 = (2.0 - nu_c) * mu ** (nu_c - 1.0)
    bl2 = (nu_c - 1.0) * mu ** (nu_c - 2.0)

    # ---- filter lanes: (agent, filter) pairs in blocks of NB; a block's loops run over its
    # lanes padded to a multiple of 4 with benign lanes (x = 0, P = I, R = I) ----------------
    nl = A * (1 + int(run_nom) + int(run_probe))
    nblk = (nl + NB - 1) // NB
    lane_i = np.zeros(nl, dtype=np.int64)
    lane_f = np.zeros(nl, dtype=np.int64)
    nl = 0
    for i in range(A):
        for f in range(3):
            if (f == NOM and not run_nom) or (f == PROBE and not run_probe):
                continue
            lane_i[nl] = i
            lane_f[nl] = f
            nl += 1
    nlp = np.empty(nblk, dtype=np.int64)
    for bk in range(nblk):
        cnt = min(NB, nl - bk * NB)
        nlp[bk] = ((cnt + 3) // 4) * 4
    vec_update = mtype == POSITION and redraw
    LI = np.zeros((nblk, N_LI * NB))
    LO = np.zeros((nblk, N_LO * NB))
    SX = np.zeros(NX * NPT)
    SY = np.zeros((nblk, NX * NPT))
    SU = np.zeros(NX * NPT)
    SB = np.zeros(NPT)
    for bk in range(nblk):
        for ll in range(NB):
            for e in (0, 2, 5, 9):
                LI[bk, (LI_P + e) * NB + ll] = 1.0
            LI[bk, LI_FADE * NB + ll] = 1.0
            LI[bk, LI_R * NB + ll] = 1.0
            LI[bk, (LI_R + 2) * NB + ll] = 1.0
    for l in range(nl):
        bk = l // NB
        ll = l - bk * NB
        LI[bk, LI_HH * NB + ll] = 0.5 * h1[lane_i[l]]
        LI[bk, (LI_HH + 1) * NB + ll] = 0.5 * h2[lane_i[l]]
    # the plant's A points
    NA = ((A + 7) // 8) * 8
    PX = np.zeros((NX, NA))
    PY = np.empty((NX, NA))
    PU = np.zeros((2, NA))
    PH = np.zeros((2, NA))
    pbig = np.zeros(NA)
    for i in range(A):
        PH[0, i] = 0.5 * h1[i]
        PH[1, i] = 0.5 * h2[i]

    for b in range(B):
        for a in range(A):
            n_meas[b, a] = 0.0
            msgs[b, a] = 0.0
            postfit[b, a] = 0.0
            hph[b, a] = 0.0
            rmse[b, a] = 0.0
            nees[b, a] = 0.0
            for f in range(3):
                energy[b, a, f] = 0.0
                nis[b, a, f] = 0.0
                logdet[b, a, f] = 0.0
        steps[b] = 0
        if status[b] != ST_OK:
            _finish_scenario(
                b, 0, energy, nis, logdet, n_meas, postfit, hph, rmse, nees, rec_x, rec_xh, rec_u, record
            )
            continue
        k0 = k[b]
        for l in range(nl):
            bk = l // NB
            _lane_qr(
                LI, bk, l - bk * NB, lane_i[l], lane_f[l], b, lane_f[l] == OUT and aukf[b],
                Qnom, Rnom, Qa, Ra, fade, Q_probe, Q_out, R_probe, R_out,
            )  # fmt: skip
        for step in range(T):
            kk = k0 + step
            if kk >= n_total:
                break
            t = kk * dt
            sc = fscale[b]
            # ---- communication: delayed, possibly dropped neighbour data -------------------
            for i in range(A):
                tau = 0.0
                if fault_mode == FAULT_DELAY:
                    tau = abs(fault_value(fprof[i, 0], fprof[i, 1], fprof[i, 2], t)) * sc
                for j in range(A):
                    if adj[i, j] <= 0.0:
                        continue
                    if p_link_drop > 0.0:
                        jj = j if j > i else i
                        ii = i if j > i else j
                        if lu_drop[b, step, ii, jj] < p_link_drop:
                            continue
                    # delayed_read(hist[b], kk, tau / dt, j, recv[b, i, j]) without the views
                    kl = kk - tau / dt
                    if kl < 0.0:
                        kl = 0.0
                    i0 = int(math.floor(kl))
                    fr = kl - i0
                    if i0 >= kk:
                        i0 = kk
                        fr = 0.0
                    s0 = i0 % H
                    s1 = (i0 + 1) % H
                    for q in range(NX):
                        if fr > 0.0:
                            recv[b, i, j, q] = (1.0 - fr) * hist[b, s0, j, q] + fr * hist[b, s1, j, q]
                        else:
                            recv[b, i, j, q] = hist[b, s0, j, q]
                    msgs[b, i] += 1.0
                if fault_mode == FAULT_UNCERTAINTY or fault_mode == FAULT_PHASE:
                    delta_f[i] = fault_value(fprof[i, 0], fprof[i, 1], fprof[i, 2], t) * sc
                else:
                    delta_f[i] = 0.0
            # ---- controller, Eq. (7), on estimates (or true states) ---------------------------
            x0_1 = 0.5 * math.cos(t)
            x0_2 = 0.5 * math.sin(t)
            dx0_1 = -0.5 * math.sin(t)
            dx0_2 = 0.5 * math.cos(t)
            for i in range(A):
                for q in range(NX):
                    xc[i, q] = x[b, i, q] if true_fb else xf[b, i, OUT, q]
            for i in range(A):
                ax1 = bl[i] * (xc[i, 0] - x0_1)
                ax2 = bl[i] * (xc[i, 1] - x0_2)
                av1 = bl[i] * (xc[i, 2] - dx0_1)
                av2 = bl[i] * (xc[i, 3] - dx0_2)
                for j in range(A):
                    aij = adj[i, j]
                    if aij <= 0.0:
                        continue
                    if true_fb:
                        ax1 += aij * (xc[i, 0] - x[b, j, 0])
                        ax2 += aij * (xc[i, 1] - x[b, j, 1])
                        av1 += aij * (xc[i, 2] - x[b, j, 2])
                        av2 += aij * (xc[i, 3] - x[b, j, 3])
                    else:
                        ax1 += aij * (xc[i, 0] - recv[b, i, j, 0])
                        ax2 += aij * (xc[i, 1] - recv[b, i, j, 1])
                        av1 += aij * (xc[i, 2] - recv[b, i, j, 2])
                        av2 += aij * (xc[i, 3] - recv[b, i, j, 3])
                g = 1.0 + delta_f[i]  # Eq. (4)-(5): lumped errors times (1 + Delta_i)
                ax1 *= g
                ax2 *= g
                av1 *= g
                av2 *= g
                # Eq. (C.20)-(C.21)
                s1 = av1 + sigma1 * ax1 + sigma2 * _beta(ax1, nu_c, mu, bl1, bl2)
                s2 = av2 + sigma1 * ax2 + sigma2 * _beta(ax2, nu_c, mu, bl1, bl2)
                cheb_basis(xc[i, 0], xc[i, 1], xc[i, 2], xc[i, 3], cnorm, order, cclip, xi)
                wx1 = 0.0
                wx2 = 0.0
                for n in range(Nb):
                    wx1 += project(W[b, i, 0, n], wmin, wmax, epsw) * xi[n]
                    wx2 += project(W[b, i, 1, n], wmin, wmax, epsw) * xi[n]
                psi1 = krob * math.tanh(slope * s1)
                psi2 = krob * math.tanh(slope * s2)
                u[i, 0] = -wx1 - K1[0] * s1 - K2[0] * spow(s1, nu_c) - psi1
                u[i, 1] = -wx2 - K1[1] * s2 - K2[1] * spow(s2, nu_c) - psi2
                # Eq. (27), explicit Euler
                for n in range(Nb):
                    W[b, i, 0, n] += dt * delta * s1 * xi[n]
                    W[b, i, 1, n] += dt * delta * s2 * xi[n]
            # ---- NEES of the output posterior at t_k ---------------------------------------
            for i in range(A):
                ok, l00, l10, l11, l20, l21, l22, l30, l31, l32, l33 = _chol4(
                    Pf[b, i, OUT, 0, 0],
                    Pf[b, i, OUT, 1, 0],
                    Pf[b, i, OUT, 1, 1],
                    Pf[b, i, OUT, 2, 0],
                    Pf[b, i, OUT, 2, 1],
                    Pf[b, i, OUT, 2, 2],
                    Pf[b, i, OUT, 3, 0],
                    Pf[b, i, OUT, 3, 1],
                    Pf[b, i, OUT, 3, 2],
                    Pf[b, i, OUT, 3, 3],
                )
                if ok:
                    e0 = x[b, i, 0] - xf[b, i, OUT, 0]
                    e1 = x[b, i, 1] - xf[b, i, OUT, 1]
                    e2 = x[b, i, 2] - xf[b, i, OUT, 2]
                    e3 = x[b, i, 3] - xf[b, i, OUT, 3]
                    z0 = e0 / l00
                    z1 = (e1 - l10 * z0) / l11
                    z2 = (e2 - l20 * z0 - l21 * z1) / l22
                    z3 = (e3 - l30 * z0 - l31 * z1 - l32 * z2) / l33
                    nees[b, i] += z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3
            # ---- plant and filter time updates, vectorised ----------------------------------
            stage_inputs(t, dt, gains, switch, FM_TRUE, damp, dfreq, Gp, Dp)
            ds = dscale[b]
            if ds != 1.0:
                # the episode's dynamics scale: the Table-1 fault (the switching rows' deviation
                # from row 1) and the disturbance of the true plant, both times ds
                for st_ in range(3):
                    for c_ in range(2):
                        Gp[st_, c_] = gains[0, c_] + ds * (Gp[st_, c_] - gains[0, c_])
                        Dp[st_, c_] *= ds
            stage_inputs(t, dt, gains, switch, fmode, damp if fdist else 0.0, dfreq, Gf, Df)
            for i in range(A):
                for q in range(NX):
                    PX[q, i] = x[b, i, q]
                PU[0, i] = u[i, 0]
                PU[1, i] = u[i, 1]
            rk4_soa(NA, PX, PY, PU, PH, dt, Gp, Dp, fast_trig, pbig)
            for l in range(nl):
                i = lane_i[l]
                f = lane_f[l]
                bk = l // NB
                ll = l - bk * NB
                for q in range(NX):
                    LI[bk, (LI_X + q) * NB + ll] = xf[b, i, f, q]
                # cholesky_jitter symmetrises P first (in place; the result is overwritten)
                for e in range(10):
                    pa = _TRI_A[e]
                    pb = _TRI_B[e]
                    if pa == pb:
                        LI[bk, (LI_P + e) * NB + ll] = Pf[b, i, f, pa, pa]
                    else:
                        LI[bk, (LI_P + e) * NB + ll] = 0.5 * (Pf[b, i, f, pa, pb] + Pf[b, i, f, pb, pa])
                if f == OUT and aukf[b]:  # the AUKF's Q, R and fading factor change every step
                    _lane_qr(
                        LI, bk, ll, i, f, b, True, Qnom, Rnom, Qa, Ra, fade, Q_probe, Q_out, R_probe, R_out
                    )
                LI[bk, LI_U * NB + ll] = u[i, 0]
                LI[bk, (LI_U + 1) * NB + ll] = u[i, 1]
            for bk in range(nblk):
                _predict_block(
                    nlp[bk], LI[bk], LO[bk], SX, SY[bk], SU, SB, csig, Wm, Wc, dt, Gf, Df, fast_trig
                )
            # ---- plant: process noise ---------------------------------------------------------
            bad = False
            for i in range(A):
                if not pbig[i] <= FAST_TRIG_LIMIT:
                    for q in range(NX):
                        Xs[0, q] = x[b, i, q]
                    rk4_staged(Xs[0], xn, dt, u[i, 0], u[i, 1], h1[i], h2[i], Gp, Dp)
                    for q in range(NX):
                        PY[q, i] = xn[q]
                for p in range(NX):
                    w = 0.0
                    for q in range(p + 1):
                        w += LQ[b, p, q] * wz[b, step, i, q]
                    x[b, i, p] = PY[p, i] + w
                    if not math.isfinite(x[b, i, p]):
                        bad = True
            tn = t + dt
            # consensus sums over received neighbour estimates (x_j(k-1))
            if cgain > 0.0:
                for i in range(A):
                    for q in range(NX):
                        csum[i, q] = 0.0
                    for j in range(A):
                        if adj[i, j] > 0.0:
                            for q in range(NX):
                                csum[i, q] += recv[b, i, j, q]
            # ---- measurements, then the filters' measurement updates, vectorised --------------
            for i in range(A):
                measure_h(x[b, i], mtype, Hm, y)
                y[0] += LR[b, 0, 0] * vz[b, step, i, 0]
                y[1] += LR[b, 1, 0] * vz[b, step, i, 0] + LR[b, 1, 1] * vz[b, step, i, 1]
                if mtype == RANGE_BEARING:
                    y[1] = wrap_angle(y[1])
                ya[i, 0] = y[0]
                ya[i, 1] = y[1]
            if vec_update:
                for l in range(nl):
                    bk = l // NB
                    ll = l - bk * NB
                    LI[bk, LI_Y * NB + ll] = ya[lane_i[l], 0]
                    LI[bk, (LI_Y + 1) * NB + ll] = ya[lane_i[l], 1]
                for bk in range(nblk):
                    _update_block(nlp[bk], LI[bk], LO[bk], SX, csig, Wm, Wc)
            # ---- commit lane by lane, in the scalar loop's order -------------------------------
            l = 0
            for i in range(A):
                has_y = not (p_meas_drop > 0.0 and mu_drop[b, step, i] < p_meas_drop)
                y[0] = ya[i, 0]
                y[1] = ya[i, 1]
                for f in range(3):
                    if f == NOM and not run_nom:
                        continue
                    if f == PROBE and not run_probe:
                        continue
                    use_aukf = f == OUT and aukf[b]
                    fd = fade[b, i] if use_aukf else 1.0
                    ok = True
                    nis_v = 0.0
                    bk = l // NB
                    ll = l - bk * NB
                    if LO[bk, LO_OKA * NB + ll] == 0.0:
                        # the scalar time update: jitter fallback, libm sin/cos
                        _filter_qr(
                            Qf,
                            Rf,
                            True,
                            i,
                            f,
                            b,
                            use_aukf,
                            Qnom,
                            Rnom,
                            Qa,
                            Ra,
                            Q_probe,
                            Q_out,
                            R_probe,
                            R_out,
                        )
                        ok = ukf_predict_staged(
                            xf[b, i, f],
                            Pf[b, i, f],
                            Qf,
                            fd,
                            dt,
                            u[i, 0],
                            u[i, 1],
                            h1[i],
                            h2[i],
                            Gf,
                            Df,
                            Wm,
                            Wc,
                            csig,
                            jitter,
                            L,
                            Xs,
                            Xf,
                        )
                        scalar_update = True
                    else:
                        scalar_update = not (vec_update and LO[bk, LO_OKB * NB + ll] != 0.0)
                        if scalar_update or f == OUT:
                            _filter_qr(
                                Qf,
                                Rf,
                                False,
                                i,
                                f,
                                b,
                                use_aukf,
                                Qnom,
                                Rnom,
                                Qa,
                                Ra,
                                Q_probe,
                                Q_out,
                                R_probe,
                                R_out,
                            )
                        if scalar_update or not has_y:  # else the posterior overwrites the prior
                            for q in range(NX):
                                xf[b, i, f, q] = LO[bk, (LO_XM + q) * NB + ll]
                            for e in range(10):
                                v = LO[bk, (LO_PM + e) * NB + ll]
                                Pf[b, i, f, _TRI_A[e], _TRI_B[e]] = v
                                Pf[b, i, f, _TRI_B[e], _TRI_A[e]] = v
                        if scalar_update and not redraw:
                            for s in range(NSIG):
                                for q in range(NX):
                                    Xf[s, q] = SY[bk, q * NPT + _pofs(s, nlp[bk]) + ll]
                    if ok and has_y:
                        if scalar_update:
                            ok, nis_v = ukf_update_h(
                                xf[b, i, f],
                                Pf[b, i, f],
                                Rf,
                                y,
                                mtype,
                                Wm,
                                Wc,
                                csig,
                                jitter,
                                redraw,
                                L,
                                Xf if not redraw else Xs,
                                Z,
                                Kg,
                                nu,
                                S,
                                Pzz,
                                dxv,
                                post,
                                Hm,
                            )
                        else:
                            for q in range(NX):
                                xf[b, i, f, q] = LO[bk, (LO_XP + q) * NB + ll]
                                dxv[q] = LO[bk, (LO_DX + q) * NB + ll]
                            for e in range(10):
                                v = LO[bk, (LO_PP + e) * NB + ll]
                                Pf[b, i, f, _TRI_A[e], _TRI_B[e]] = v
                                Pf[b, i, f, _TRI_B[e], _TRI_A[e]] = v
                            nu[0] = LO[bk, LO_NU * NB + ll]
                            nu[1] = LO[bk, (LO_NU + 1) * NB + ll]
                            S[0, 0] = LO[bk, LO_S * NB + ll]
                            S[0, 1] = LO[bk, (LO_S + 1) * NB + ll]
                            S[1, 0] = LO[bk, (LO_S + 1) * NB + ll]
                            S[1, 1] = LO[bk, (LO_S + 2) * NB + ll]
                            Pzz[0, 0] = LO[bk, LO_PZZ * NB + ll]
                            Pzz[0, 1] = LO[bk, (LO_PZZ + 1) * NB + ll]
                            Pzz[1, 0] = LO[bk, (LO_PZZ + 1) * NB + ll]
                            Pzz[1, 1] = LO[bk, (LO_PZZ + 2) * NB + ll]
                            post[0] = LO[bk, LO_POST * NB + ll]
                            post[1] = LO[bk, (LO_POST + 1) * NB + ll]
                            nis_v = LO[bk, LO_NIS * NB + ll]
                    l += 1
                    if ok and cgain > 0.0:
                        # Algorithm 1 line 11: + C_k sum_j (x_j(k-1) - x^-), x^- = x+ - K nu
                        for q in range(NX):
                            xprior = xf[b, i, f, q] - dxv[q] if has_y else xf[b, i, f, q]
                            xf[b, i, f, q] += cgain * (csum[i, q] - ncount[i] * xprior)
                    fin = ok
                    for p in range(NX):
                        if not math.isfinite(xf[b, i, f, p]):
                            fin = False
                        for q in range(NX):
                            if not math.isfinite(Pf[b, i, f, p, q]):
                                fin = False
                    if not fin:
                        if f == OUT:
                            bad = True
                        else:
                            # a side filter that broke restarts from the output filter
                            resets[b, i, f] += 1
                            for p in range(NX):
                                xf[b, i, f, p] = xf[b, i, OUT, p]
                                for q in range(NX):
                                    Pf[b, i, f, p, q] = Pf[b, i, OUT, p, q]
                        continue
                    if has_y:
                        energy[b, i, f] += nu[0] * nu[0] + nu[1] * nu[1]
                        nis[b, i, f] += nis_v
                        # log det S of the innovation covariance (S is positive definite here)
                        logdet[b, i, f] += math.log(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
                        if f == OUT:
                            postfit[b, i] += post[0] * post[0] + post[1] * post[1]
                            hph[b, i] += hph_trace(Pzz, S, Rf)
                    if use_aukf and has_y:
                        # windowed covariance matching (diagonal), then the fading factor
                        slot = int(wcount[b, i]) % a_win
                        win[b, i, slot, 0] = nu[0]
                        win[b, i, slot, 1] = nu[1]
                        win[b, i, slot, 2] = post[0]
                        win[b, i, slot, 3] = post[1]
                        for q in range(NX):
                            win[b, i, slot, 4 + q] = dxv[q]
                        wcount[b, i] += 1
                        nw = min(int(wcount[b, i]), a_win)
                        if nw >= a_win:
                            cn0 = 0.0
                            cn1 = 0.0
                            ce0 = 0.0
                            ce1 = 0.0
                            nis_w = 0.0
                            for s_ in range(nw):
                                cn0 += win[b, i, s_, 0] ** 2
                                cn1 += win[b, i, s_, 1] ** 2
                                ce0 += win[b, i, s_, 2] ** 2
                                ce1 += win[b, i, s_, 3] ** 2
                            cn0 /= nw
                            cn1 /= nw
                            ce0 /= nw
                            ce1 /= nw
                            # R = C_eps + Pzz S^-1 R (post-fit residual matching), diagonal
                            det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
                            si00 = S[1, 1] / det
                            si11 = S[0, 0] / det
                            si01 = -S[0, 1] / det
                            m00 = Pzz[0, 0] * si00 + Pzz[0, 1] * si01
                            m01 = Pzz[0, 0] * si01 + Pzz[0, 1] * si11
                            m10 = Pzz[1, 0] * si00 + Pzz[1, 1] * si01
                            m11 = Pzz[1, 0] * si01 + Pzz[1, 1] * si11
                            r0 = ce0 + m00 * Rf[0, 0] + m01 * Rf[1, 0]
                            r1 = ce1 + m10 * Rf[0, 1] + m11 * Rf[1, 1]
                            Ra[b, i, 0, 0] = max(r0, 1e-8)
                            Ra[b, i, 1, 1] = max(r1, 1e-8)
                            Ra[b, i, 0, 1] = 0.0
                            Ra[b, i, 1, 0] = 0.0
                            for q in range(NX):
                                cq = 0.0
                                for s_ in range(nw):
                                    cq += win[b, i, s_, 4 + q] ** 2
                                for p in range(NX):
                                    Qa[b, i, p, q] = 0.0
                                Qa[b, i, q, q] = max(cq / nw, 1e-12)
                            # fading factor (strong-tracking form), used when the window's
                            # innovations are too large for their predicted covariance
                            nis_w = (cn0 + cn1) / (S[0, 0] + S[1, 1]) * 2.0
                            if nis_w > a_thr * 2.0:
                                lam = (cn0 + cn1 - Ra[b, i, 0, 0] - Ra[b, i, 1, 1]) / max(
                                    Pzz[0, 0] + Pzz[1, 1], 1e-300
                                )
                                fade[b, i] = min(max(lam, 1.0), a_fmax)
                            else:
                                fade[b, i] = 1.0
                if has_y:
                    n_meas[b, i] += 1.0
                e0 = x[b, i, 0] - xf[b, i, OUT, 0]
                e1 = x[b, i, 1] - xf[b, i, OUT, 1]
                rmse[b, i] += e0 * e0 + e1 * e1
            # ---- history, records, divergence ------------------------------------------------
            slot = (kk + 1) % H
            x0n1 = 0.5 * math.cos(tn)
            x0n2 = 0.5 * math.sin(tn)
            for i in range(A):
                for q in range(NX):
                    hist[b, slot, i, q] = xf[b, i, OUT, q]
                d1 = x[b, i, 0] - x0n1
                d2 = x[b, i, 1] - x0n2
                if not (d1 * d1 + d2 * d2 <= bound * bound):
                    status[b] |= ST_BOUND
                if record:
                    for q in range(NX):
                        rec_x[b, step, i, q] = x[b, i, q]
                        rec_xh[b, step, i, q] = xf[b, i, OUT, q]
                    rec_u[b, step, i, 0] = u[i, 0]
                    rec_u[b, step, i, 1] = u[i, 1]
            if bad:
                status[b] |= ST_NONFINITE
            if status[b] != ST_OK:
                t_div[b] = tn
                break
        # steps actually run (the horizon or a divergence can end a period early)
        end = min(k0 + T, n_total)
        if status[b] != ST_OK:
            end = round(t_div[b] / dt)
        n = end - k0
        k[b] = k0 + n
        steps[b] = n
        _finish_scenario(
            b, n, energy, nis, logdet, n_meas, postfit, hph, rmse, nees, rec_x, rec_xh, rec_u, record
        )
