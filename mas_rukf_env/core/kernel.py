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
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

NX = 4
NZ = 2
NSIG = 2 * NX + 1
NOM, PROBE, OUT = 0, 1, 2

# measurement models
POSITION, RANGE_BEARING = 0, 1
# filter process models
FM_NOMINAL, FM_TRUE, FM_KINEMATIC = 0, 1, 2
# fault modes
FAULT_NONE, FAULT_UNCERTAINTY, FAULT_DELAY, FAULT_PHASE = 0, 1, 2, 3

# status bits of a scenario
ST_OK, ST_NONFINITE, ST_BOUND = 0, 1, 2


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
def measure(X: np.ndarray, mtype: int, z: np.ndarray) -> None:
    """h(x): position, or range and bearing from the origin."""
    if mtype == 0:
        z[0] = X[0]
        z[1] = X[1]
    else:
        z[0] = math.sqrt(X[0] * X[0] + X[1] * X[1])
        z[1] = math.atan2(X[1], X[0])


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
        measure(X[i], mtype, Z[i])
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
    measure(x, mtype, zp)
    post[0] = y[0] - zp[0]
    post[1] = y[1] - zp[1]
    if mtype == 1:
        post[1] = wrap_angle(post[1])
    return True, nis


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


@njit(cache=True)
def run_period(
    T: int,
    k0: np.ndarray,
    dt: float,
    n_total: int,
    # plant constants
    h1: np.ndarray,
    h2: np.ndarray,
    gains: np.ndarray,
    switch: np.ndarray,
    damp: float,
    dfreq: float,
    fmode: int,
    fdist: bool,
    bound: float,
    # measurement
    mtype: int,
    p_meas_drop: float,
    # graph
    adj: np.ndarray,
    bl: np.ndarray,
    # faults
    fault_mode: int,
    fprof: np.ndarray,
    p_link_drop: float,
    # controller
    nu_c: float,
    sigma1: float,
    sigma2: float,
    mu: float,
    K1: np.ndarray,
    K2: np.ndarray,
    krob: float,
    eps: float,
    k_u: float,
    delta: float,
    order: int,
    cnorm: float,
    cclip: bool,
    wmin: float,
    wmax: float,
    epsw: float,
    true_fb: bool,
    # filters
    Wm: np.ndarray,
    Wc: np.ndarray,
    csig: float,
    jitter: float,
    redraw: bool,
    cgain: float,
    Qnom: np.ndarray,
    Rnom: np.ndarray,
    run_nom: bool,
    run_probe: bool,
    aukf: np.ndarray,
    a_win: int,
    a_thr: float,
    a_fmax: float,
    # per-scenario inputs
    LQ: np.ndarray,
    LR: np.ndarray,
    fscale: np.ndarray,
    Qsel: np.ndarray,
    Rsel: np.ndarray,
    wz: np.ndarray,
    vz: np.ndarray,
    mu_drop: np.ndarray,
    lu_drop: np.ndarray,
    # state (modified in place)
    x: np.ndarray,
    W: np.ndarray,
    xf: np.ndarray,
    Pf: np.ndarray,
    hist: np.ndarray,
    recv: np.ndarray,
    Qa: np.ndarray,
    Ra: np.ndarray,
    win: np.ndarray,
    wcount: np.ndarray,
    fade: np.ndarray,
    status: np.ndarray,
    t_div: np.ndarray,
    resets: np.ndarray,
    # outputs
    energy: np.ndarray,
    nis_sum: np.ndarray,
    n_meas: np.ndarray,
    msgs: np.ndarray,
    post_sum: np.ndarray,
    hph_sum: np.ndarray,
    se_out: np.ndarray,
    nees_sum: np.ndarray,
    rec_x: np.ndarray,
    rec_xh: np.ndarray,
    rec_u: np.ndarray,
    record: bool,
) -> None:
    """Advance every live scenario of the batch by T plant steps.

    Shapes: B scenarios, A agents, H history slots, Nb CNN basis size, Nw AUKF window.
        k0 (B,) step index at period start; h1, h2 (A,); gains (4, 2); switch (3,);
        adj (A, A); bl (A,); fprof (A, 3) fault profile (amp, freq, phase);
        LQ (B, 4, 4), LR (B, 2, 2) Cholesky factors of the true noise; fscale (B,);
        Qsel (B, A, 3, 4, 4), Rsel (B, A, 3, 2, 2) covariances of the three filters
        (the nominal slot is ignored: Qnom/Rnom are used);
        wz (B, T, A, 4), vz (B, T, A, 2) standard normal draws; mu_drop (B, T, A),
        lu_drop (B, T, A, A) uniform draws;
        x (B, A, 4); W (B, A, 2, Nb); xf (B, A, 3, 4); Pf (B, A, 3, 4, 4);
        hist (B, H, A, 4) ring buffer of output estimates indexed by step % H;
        recv (B, A, A, 4) last neighbour estimate received by agent i from j;
        Qa (B, A, 4, 4), Ra (B, A, 2, 2) AUKF estimates; win (B, A, Nw, 8) window of
        (nu, post-fit residual, K nu); wcount (B, A); fade (B, A);
        status (B,) int; t_div (B,); resets (B, A, 3) int;
        energy, nis_sum (B, A, 3); n_meas, msgs (B, A) measurements and neighbour messages
        received; post_sum, hph_sum (B, A) output filter's post-fit residual energy and
        tr(H P+ H') = tr(Pzz S^-1 R); se_out, nees_sum (B, A);
        rec_x, rec_xh (B, T, A, 4); rec_u (B, T, A, 2).
    """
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
    xn = np.empty(NX)
    xi = np.empty(Nb)
    xc = np.empty((A, NX))  # what each agent's controller uses for itself
    u = np.empty((A, 2))
    delta_f = np.empty(A)
    csum = np.empty((A, NX))
    ncount = np.empty(A)
    Qf = np.empty((NX, NX))
    Rf = np.empty((NZ, NZ))
    Ltmp = np.empty((NX, NX))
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

    for b in range(B):
        for a in range(A):
            n_meas[b, a] = 0.0
            msgs[b, a] = 0.0
            post_sum[b, a] = 0.0
            hph_sum[b, a] = 0.0
            se_out[b, a] = 0.0
            nees_sum[b, a] = 0.0
            for f in range(3):
                energy[b, a, f] = 0.0
                nis_sum[b, a, f] = 0.0
        if status[b] != ST_OK:
            continue
        for step in range(T):
            k = k0[b] + step
            if k >= n_total:
                break
            t = k * dt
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
                    delayed_read(hist[b], k, tau / dt, j, recv[b, i, j])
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
                s1 = av1 + sigma1 * ax1 + sigma2 * beta_patch(ax1, nu_c, mu)
                s2 = av2 + sigma1 * ax2 + sigma2 * beta_patch(ax2, nu_c, mu)
                cheb_basis(xc[i, 0], xc[i, 1], xc[i, 2], xc[i, 3], cnorm, order, cclip, xi)
                wx1 = 0.0
                wx2 = 0.0
                for n in range(Nb):
                    wx1 += project(W[b, i, 0, n], wmin, wmax, epsw) * xi[n]
                    wx2 += project(W[b, i, 1, n], wmin, wmax, epsw) * xi[n]
                slope = 2.0 * k_u * krob / eps  # m k_u k / eps with m = 2, Eq. (8)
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
                for p in range(NX):
                    for q in range(NX):
                        Ltmp[p, q] = Pf[b, i, OUT, p, q]
                if cholesky(Ltmp, L):
                    e0 = x[b, i, 0] - xf[b, i, OUT, 0]
                    e1 = x[b, i, 1] - xf[b, i, OUT, 1]
                    e2 = x[b, i, 2] - xf[b, i, OUT, 2]
                    e3 = x[b, i, 3] - xf[b, i, OUT, 3]
                    z0 = e0 / L[0, 0]
                    z1 = (e1 - L[1, 0] * z0) / L[1, 1]
                    z2 = (e2 - L[2, 0] * z0 - L[2, 1] * z1) / L[2, 2]
                    z3 = (e3 - L[3, 0] * z0 - L[3, 1] * z1 - L[3, 2] * z2) / L[3, 3]
                    nees_sum[b, i] += z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3
            # ---- plant: RK4 + process noise -------------------------------------------------
            stage_inputs(t, dt, gains, switch, FM_TRUE, damp, dfreq, Gp, Dp)
            stage_inputs(t, dt, gains, switch, fmode, damp if fdist else 0.0, dfreq, Gf, Df)
            bad = False
            for i in range(A):
                for q in range(NX):
                    Xs[0, q] = x[b, i, q]
                rk4_staged(Xs[0], xn, dt, u[i, 0], u[i, 1], h1[i], h2[i], Gp, Dp)
                for p in range(NX):
                    w = 0.0
                    for q in range(p + 1):
                        w += LQ[b, p, q] * wz[b, step, i, q]
                    x[b, i, p] = xn[p] + w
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
            # ---- measurement and the three filters -------------------------------------------
            for i in range(A):
                has_y = not (p_meas_drop > 0.0 and mu_drop[b, step, i] < p_meas_drop)
                measure(x[b, i], mtype, y)
                y[0] += LR[b, 0, 0] * vz[b, step, i, 0]
                y[1] += LR[b, 1, 0] * vz[b, step, i, 0] + LR[b, 1, 1] * vz[b, step, i, 1]
                if mtype == RANGE_BEARING:
                    y[1] = wrap_angle(y[1])
                for f in range(3):
                    if f == NOM and not run_nom:
                        continue
                    if f == PROBE and not run_probe:
                        continue
                    use_aukf = f == OUT and aukf[b]
                    for p in range(NX):
                        for q in range(NX):
                            if f == NOM:
                                Qf[p, q] = Qnom[p, q]
                            elif use_aukf:
                                Qf[p, q] = Qa[b, i, p, q]
                            else:
                                Qf[p, q] = Qsel[b, i, f, p, q]
                    for p in range(NZ):
                        for q in range(NZ):
                            if f == NOM:
                                Rf[p, q] = Rnom[p, q]
                            elif use_aukf:
                                Rf[p, q] = Ra[b, i, p, q]
                            else:
                                Rf[p, q] = Rsel[b, i, f, p, q]
                    fd = fade[b, i] if use_aukf else 1.0
                    xv = xf[b, i, f]
                    Pv = Pf[b, i, f]
                    ok = ukf_predict_staged(
                        xv,
                        Pv,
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
                    nis = 0.0
                    if ok and has_y:
                        ok, nis = ukf_update(
                            xv,
                            Pv,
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
                        )
                    if ok and cgain > 0.0:
                        # Algorithm 1 line 11: + C_k sum_j (x_j(k-1) - x^-), x^- = x+ - K nu
                        for q in range(NX):
                            xprior = xv[q] - dxv[q] if has_y else xv[q]
                            xv[q] += cgain * (csum[i, q] - ncount[i] * xprior)
                    fin = ok
                    for p in range(NX):
                        if not math.isfinite(xv[p]):
                            fin = False
                        for q in range(NX):
                            if not math.isfinite(Pv[p, q]):
                                fin = False
                    if not fin:
                        if f == OUT:
                            bad = True
                        else:
                            # a side filter that broke restarts from the output filter
                            resets[b, i, f] += 1
                            for p in range(NX):
                                xv[p] = xf[b, i, OUT, p]
                                for q in range(NX):
                                    Pv[p, q] = Pf[b, i, OUT, p, q]
                        continue
                    if has_y:
                        energy[b, i, f] += nu[0] * nu[0] + nu[1] * nu[1]
                        nis_sum[b, i, f] += nis
                        if f == OUT:
                            post_sum[b, i] += post[0] * post[0] + post[1] * post[1]
                            hph_sum[b, i] += hph_trace(Pzz, S, Rf)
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
                se_out[b, i] += e0 * e0 + e1 * e1
            # ---- history, records, divergence ------------------------------------------------
            slot = (k + 1) % H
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
