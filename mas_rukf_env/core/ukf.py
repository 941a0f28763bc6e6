"""The unscented Kalman filter: weights, sigma points, the measurement models, the time and
measurement updates of one filter (scalar helpers, tested against FilterPy; the jitter
fallback of the fused kernel's lanes).

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .layout import (
    LINEAR,
    NSIG,
    NX,
    POSITION,
    RANGE_BEARING,
    UKFWork,
    Unscented,
)
from .linalg import (
    chol2_forward,
    chol2_solve,
    cholesky_jitter,
    weighted_mean,
    wrap_angle,
)
from .plant import (
    rk4_staged,
    stage_inputs,
)

# H of the position model, the default of measure()/ukf_update()
_H_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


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
def measure_h(X: np.ndarray, mtype: int, H: np.ndarray, z: np.ndarray) -> None:
    """h(x): position, range and bearing from the origin, or a linear y = H x (``H (2, 4)``)."""
    if mtype == POSITION:
        z[0] = X[0]
        z[1] = X[1]
    elif mtype == LINEAR:
        z[0] = H[0, 0] * X[0] + H[0, 1] * X[1] + H[0, 2] * X[2] + H[0, 3] * X[3]
        z[1] = H[1, 0] * X[0] + H[1, 1] * X[1] + H[1, 2] * X[2] + H[1, 3] * X[3]
    else:
        z[0] = math.sqrt(X[0] * X[0] + X[1] * X[1])
        z[1] = math.atan2(X[1], X[0])


@njit(cache=True)
def measure_noisy(
    X: np.ndarray,
    mtype: int,
    H: np.ndarray,
    l00: float,
    l10: float,
    l11: float,
    v0: float,
    v1: float,
    sv: float,
    y: np.ndarray,
) -> None:
    """One agent's measurement y = h(x) + sv L_R v into ``y (2,)``, the bearing wrapped to
    (-pi, pi]: ``l00, l10, l11`` the lower Cholesky factor L_R of R_true, ``(v0, v1)`` the
    standard normal draw, ``sv`` the sensor event's standard-deviation factor. The kernel
    measures with it, and ``sim.step`` rebuilds the recorded measurements with it (the same
    bits). Scalars, not a view of L_R: a view per agent and step is not free in the kernel."""
    measure_h(X, mtype, H, y)
    y[0] += sv * (l00 * v0)
    y[1] += sv * (l10 * v0 + l11 * v1)
    if mtype == RANGE_BEARING:
        y[1] = wrap_angle(y[1])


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
    ut: Unscented,
    wk: UKFWork,
) -> bool:
    """Unscented time update in place: (x, P) <- (x^-, P^-), Eqs. (A.4)-(A.6).

    P^- = fade * sum_i Wc_i dX_i dX_i' + Q; ``G``, ``D`` (3, 2) the RK4's stage inputs
    (:func:`~mas_rukf_env.core.plant.stage_inputs`). The propagated sigma points are left in
    ``wk.Xf``. Returns False when P cannot be factorised.
    """
    L = wk.L
    X = wk.X
    Xf = wk.Xf
    Wc = ut.Wc
    if not cholesky_jitter(P, L, ut.jitter):
        return False
    sigma_points(x, L, ut.c, X)
    for i in range(NSIG):
        rk4_staged(X[i], Xf[i], dt, u1, u2, h1, h2, G, D)
    weighted_mean(ut.Wm, Xf, x)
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
    u: np.ndarray,
    h: np.ndarray,
    gains: np.ndarray,
    switch: np.ndarray,
    fmode: int,
    damp: float,
    dfreq: float,
    ut: Unscented,
    wk: UKFWork,
) -> bool:
    """:func:`ukf_predict_staged` with the stage inputs computed from t (see :func:`rk4`);
    ``u`` (2,) the control, ``h`` (2,) the plant's h1, h2."""
    G = np.empty((3, 2))
    D = np.empty((3, 2))
    stage_inputs(t, dt, gains, switch, fmode, damp, dfreq, G, D)
    return ukf_predict_staged(x, P, Q, fade, dt, u[0], u[1], h[0], h[1], G, D, ut, wk)


@njit(cache=True)
def ukf_update_h(
    x: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    mtype: int,
    H: np.ndarray,
    ut: Unscented,
    redraw: bool,
    X: np.ndarray,
    wk: UKFWork,
) -> tuple[bool, float]:
    """Unscented measurement update in place, Algorithm 1 line 11 step 4.

    With ``redraw`` the sigma points are drawn anew from (x^-, P^-) into ``X``; otherwise
    ``X`` must hold the propagated points. Fills, in ``wk``, the innovation ``nu``, its
    covariance ``S``, the sigma-point part ``Pzz = S - R``, the correction ``dx = K nu`` and the
    post-fit residual ``post``. Returns (ok, NIS). K = Pxz S^-1 is formed by a Cholesky solve,
    P is updated as P - K S K' and symmetrised.
    """
    Wm = ut.Wm
    Wc = ut.Wc
    Z = wk.Z
    K = wk.K
    nu = wk.nu
    S = wk.S
    Pzz = wk.Pzz
    dx = wk.dx
    post = wk.post
    if redraw:
        if not cholesky_jitter(P, wk.L, ut.jitter):
            return False, 0.0
        sigma_points(x, wk.L, ut.c, X)
    for i in range(NSIG):
        measure_h(X[i], mtype, H, Z[i])
    zh0 = 0.0
    zh1 = 0.0
    if mtype == POSITION:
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
        if mtype == RANGE_BEARING:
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
    if mtype == RANGE_BEARING:
        nu[1] = wrap_angle(nu[1])
    # whitened innovation
    w0, w1 = chol2_forward(l00, l10, l11, nu[0], nu[1])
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
        K[a, 0], K[a, 1] = chol2_solve(l00, l10, l11, p0, p1)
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
    if mtype == RANGE_BEARING:
        post[1] = wrap_angle(post[1])
    return True, nis


@njit(cache=True)
def ukf_update(
    x: np.ndarray,
    P: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    mtype: int,
    ut: Unscented,
    redraw: bool,
    X: np.ndarray,
    wk: UKFWork,
) -> tuple[bool, float]:
    """:func:`ukf_update_h` for the built-in measurement models (H = [I 0] for ``LINEAR``)."""
    return ukf_update_h(x, P, R, y, mtype, _H_POS, ut, redraw, X, wk)


@njit(cache=True, inline="always")
def pzz_s_inv(Pzz: np.ndarray, S: np.ndarray) -> tuple[float, float, float, float]:
    """M = Pzz S^-1 of a 2-D update (S symmetric), row-major: M R is the measurement-space
    posterior covariance H P+ H' (:func:`hph_trace`; the AUKF's residual matching)."""
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    si00 = S[1, 1] / det
    si11 = S[0, 0] / det
    si01 = -S[0, 1] / det
    m00 = Pzz[0, 0] * si00 + Pzz[0, 1] * si01
    m01 = Pzz[0, 0] * si01 + Pzz[0, 1] * si11
    m10 = Pzz[1, 0] * si00 + Pzz[1, 1] * si01
    m11 = Pzz[1, 0] * si01 + Pzz[1, 1] * si11
    return m00, m01, m10, m11


@njit(cache=True)
def hph_trace(Pzz: np.ndarray, S: np.ndarray, R: np.ndarray) -> float:
    """tr(Pzz S^-1 R): the measurement-space posterior covariance H P+ H' of a 2-D update."""
    m00, m01, m10, m11 = pzz_s_inv(Pzz, S)
    return m00 * R[0, 0] + m01 * R[1, 0] + m10 * R[0, 1] + m11 * R[1, 1]


@njit(cache=True)
def copy_filter(xf: np.ndarray, Pf: np.ndarray, rows: np.ndarray, dst: int, src: int) -> None:
    """Filter ``dst``'s (x, P) set to filter ``src``'s in place, for every agent of the scenarios
    ``rows`` (int indices) of ``xf (B, A, 3, 4)``, ``Pf (B, A, 3, 4, 4)``: Algorithm 1 line 20
    and the safe wiring's start of the grid UKF (``sim.sync_filter``, the compiled episode)."""
    for b in rows:
        for i in range(xf.shape[1]):
            for q in range(4):
                xf[b, i, dst, q] = xf[b, i, src, q]
                for r in range(4):
                    Pf[b, i, dst, q, r] = Pf[b, i, src, q, r]
