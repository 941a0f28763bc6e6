"""The plant and its integration: the agents' dynamics (Table 1, switching gains, disturbance),
the staged RK4 of one state, the structure-of-arrays RK4 of the plant's points and the
three-point RK4 of the lane blocks' sigma points.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`), which re-exports its names.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .fasttrig import (
    max2,
    trig_cos,
    trig_sin,
)
from .layout import FM_KINEMATIC, FM_NOMINAL


@njit(cache=True, inline="always", error_model="numpy")
def plant_rate(
    y1: float,
    y2: float,
    w1: float,
    w2: float,
    g1: float,
    g2: float,
    d1: float,
    d2: float,
    u1: float,
    u2: float,
    hh1: float,
    hh2: float,
    fast: bool,
) -> tuple[float, float, float]:
    """The plant equation, the one place it is written: the velocity rate
    v' = f(x, v) + u + d at one RK4 stage, Table 1's f = [g1 x2 sin(pi/4 + h1 v1 / 2),
    g2 x1 cos(h2 v2 / 2)] with hh = h / 2, at the stage's position (y1, y2) and velocity
    (w1, w2), gains (g1, g2) and disturbance (d1, d2).

    Returns (v1', v2', the larger |sin/cos argument|, for the caller's fast-trig range check).
    ``fast``: :func:`~.fasttrig.fast_sin`/:func:`~.fasttrig.fast_cos`, else libm. Every RK4 of
    this module (:func:`rk4_staged`, :func:`rk4_point`, :func:`rk4_x3`) calls it; inlined by
    numba, so each caller's operations are the same, in the same order.
    """
    s1 = 0.25 * math.pi + hh1 * w1
    s2 = hh2 * w2
    return (
        g1 * y2 * trig_sin(s1, fast) + u1 + d1,
        g2 * y1 * trig_cos(s2, fast) + u2 + d2,
        max2(abs(s1), abs(s2)),
    )


@njit(cache=True, inline="always", error_model="numpy")
def rk4_first(X, U, g1, g2, d1, d2, fast):  # type: ignore[no-untyped-def]
    """RK4 stage 1 of the point ``X = (x1, x2, v1, v2)`` with inputs ``U = (u1, u2, h1 / 2,
    h2 / 2)``: (its rate (v1', v2'), the larger |sin/cos argument|)."""
    b1, b2, big = plant_rate(X[0], X[1], X[2], X[3], g1, g2, d1, d2, U[0], U[1], U[2], U[3], fast)
    return (b1, b2), big


@njit(cache=True, inline="always", error_model="numpy")
def rk4_stage(X, U, s, r, big, h, g1, g2, d1, d2, fast):  # type: ignore[no-untyped-def]
    """RK4 stage 2, 3 or 4 of the point ``X = (x1, x2, v1, v2)`` with inputs
    ``U = (u1, u2, h1 / 2, h2 / 2)``: the stage velocity w = v + h r and its rate
    :func:`plant_rate` at x + h s, where ``s``, ``r`` are the previous stage's velocity and rate
    (2-tuples) and h is dt / 2 or dt. Returns (w, w', max2(big, |sin/cos argument|))."""
    w1 = X[2] + h * r[0]
    w2 = X[3] + h * r[1]
    a1, a2, m = plant_rate(
        X[0] + h * s[0], X[1] + h * s[1], w1, w2, g1, g2, d1, d2, U[0], U[1], U[2], U[3], fast
    )
    return (w1, w2), (a1, a2), max2(big, m)


@njit(cache=True, inline="always", error_model="numpy")
def rk4_sum(X, b, c, d, e, f, g, k, h6, big):  # type: ignore[no-untyped-def]
    """The RK4 step from the stage velocities (v, c, e, g) and rates (b, d, f, k), h6 = dt / 6:
    (x1, x2, v1, v2, big)."""
    return (
        X[0] + h6 * (X[2] + 2.0 * c[0] + 2.0 * e[0] + g[0]),
        X[1] + h6 * (X[3] + 2.0 * c[1] + 2.0 * e[1] + g[1]),
        X[2] + h6 * (b[0] + 2.0 * d[0] + 2.0 * f[0] + k[0]),
        X[3] + h6 * (b[1] + 2.0 * d[1] + 2.0 * f[1] + k[1]),
        big,
    )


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
    ``fmode``: ``FM_NOMINAL`` Table 1 row 1 always, ``FM_TRUE`` switching rows, ``FM_KINEMATIC``
    f = 0. ``damp = 0`` drops d.
    """
    for st in range(3):
        ts = t + 0.5 * dt * st
        if fmode == FM_KINEMATIC:
            G[st, 0] = 0.0
            G[st, 1] = 0.0
        else:
            r = 0 if fmode == FM_NOMINAL else interval(ts, switch)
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
    """RK4 of x' = v, v' = f(x, v) + u + d with the stage inputs of :func:`stage_inputs`, libm's
    sin/cos (:func:`rk4_point` on arrays)."""
    Gt = (G[0, 0], G[0, 1], G[1, 0], G[1, 1], G[2, 0], G[2, 1])
    Dt = (D[0, 0], D[0, 1], D[1, 0], D[1, 1], D[2, 0], D[2, 1])
    o1, o2, o3, o4, _ = rk4_point(X[0], X[1], X[2], X[3], u1, u2, 0.5 * h1, 0.5 * h2, Gt, Dt, dt, False)
    out[0] = o1
    out[1] = o2
    out[2] = o3
    out[3] = o4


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


@njit(cache=True, inline="always", error_model="numpy")
def rk4_point(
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
    """One RK4 step of one point on scalars, with hh = h / 2: the stages of :func:`plant_rate`.

    ``G``, ``D``: the stage inputs of :func:`stage_inputs` flattened row-major. Also returns the
    largest |sin/cos argument| (compared with :data:`FAST_TRIG_LIMIT` by the caller).
    """
    X = (x1, x2, v1, v2)
    U = (u1, u2, hh1, hh2)
    h = 0.5 * dt
    b, big = rk4_first(X, U, G[0], G[1], D[0], D[1], fast)  # t
    c, d, big = rk4_stage(X, U, (v1, v2), b, big, h, G[2], G[3], D[2], D[3], fast)  # t + dt/2
    e, f, big = rk4_stage(X, U, c, d, big, h, G[2], G[3], D[2], D[3], fast)  # t + dt/2
    g, k, big = rk4_stage(X, U, e, f, big, dt, G[4], G[5], D[4], D[5], fast)  # t + dt
    return rk4_sum(X, b, c, d, e, f, g, k, dt / 6.0, big)


@njit(cache=True, error_model="numpy")
def rk4_point_libm(x1, x2, v1, v2, u1, u2, hh1, hh2, G, D, dt):  # type: ignore[no-untyped-def]
    """:func:`rk4_point` with libm sin/cos, not inlined (the exact mode needs no speed)."""
    return rk4_point(x1, x2, v1, v2, u1, u2, hh1, hh2, G, D, dt, False)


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
            o1, o2, o3, o4, bg = rk4_point(
                X[0, p], X[1, p], X[2, p], X[3, p], U[0, p], U[1, p], HH[0, p], HH[1, p], Gt, Dt, dt, True
            )
            Y[0, p] = o1
            Y[1, p] = o2
            Y[2, p] = o3
            Y[3, p] = o4
            big[p] = bg
    else:
        for p in range(n):
            o1, o2, o3, o4, bg = rk4_point_libm(
                X[0, p], X[1, p], X[2, p], X[3, p], U[0, p], U[1, p], HH[0, p], HH[1, p], Gt, Dt, dt
            )
            Y[0, p] = o1
            Y[1, p] = o2
            Y[2, p] = o3
            Y[3, p] = o4
            big[p] = bg


@njit(cache=True, inline="always", error_model="numpy")
def _column(S, p, npt):  # type: ignore[no-untyped-def]
    """Point ``p`` of a structure-of-arrays block of 4 rows ``npt`` long, as a 4-tuple."""
    return S[p], S[npt + p], S[2 * npt + p], S[3 * npt + p]


@njit(cache=True, inline="always", error_model="numpy")
def rk4_stage_x3(X3, U3, s3, r3, big3, h, g1, g2, d1, d2, fast):  # type: ignore[no-untyped-def]
    """:func:`rk4_stage` of the three points of :func:`rk4_x3` side by side (3-tuples of its
    arguments and results)."""
    wa, aa, ma = rk4_stage(X3[0], U3[0], s3[0], r3[0], big3[0], h, g1, g2, d1, d2, fast)
    wb, ab, mb = rk4_stage(X3[1], U3[1], s3[1], r3[1], big3[1], h, g1, g2, d1, d2, fast)
    wc, ac, mc = rk4_stage(X3[2], U3[2], s3[2], r3[2], big3[2], h, g1, g2, d1, d2, fast)
    return (wa, wb, wc), (aa, ab, ac), (ma, mb, mc)


@njit(cache=True, inline="always", error_model="numpy")
def rk4_x3(SX, SU, p, T3, npt, G, D, dt, fast):  # type: ignore[no-untyped-def]
    """3 independent RK4 steps (:func:`rk4_point`), interleaved stage by stage for ILP.

    The points are columns ``p``, ``p + T3`` and ``p + 2 T3`` of the structure-of-arrays blocks
    ``SX`` (x1, x2, v1, v2, each ``npt`` long) and ``SU`` (u1, u2, h1 / 2, h2 / 2); returns
    (x1, x2, v1, v2, largest |sin/cos argument|) per point. One long RK4 is a chain of 8
    dependent sin/cos; three chains side by side give the out-of-order core independent work.
    """
    Xa = _column(SX, p, npt)
    Xb = _column(SX, p + T3, npt)
    Xc = _column(SX, p + 2 * T3, npt)
    X3 = (Xa, Xb, Xc)
    Ua = _column(SU, p, npt)
    Ub = _column(SU, p + T3, npt)
    Uc = _column(SU, p + 2 * T3, npt)
    U3 = (Ua, Ub, Uc)
    g0, g1, g2, g3, g4, g5 = G
    d0, d1, d2, d3, d4, d5 = D
    h = 0.5 * dt
    # stage 1 (t)
    ba, ma = rk4_first(Xa, Ua, g0, g1, d0, d1, fast)
    bb, mb = rk4_first(Xb, Ub, g0, g1, d0, d1, fast)
    bc, mc = rk4_first(Xc, Uc, g0, g1, d0, d1, fast)
    B3 = (ba, bb, bc)
    V3 = ((Xa[2], Xa[3]), (Xb[2], Xb[3]), (Xc[2], Xc[3]))
    C3, D3, M3 = rk4_stage_x3(X3, U3, V3, B3, (ma, mb, mc), h, g2, g3, d2, d3, fast)  # t + dt/2
    E3, F3, M3 = rk4_stage_x3(X3, U3, C3, D3, M3, h, g2, g3, d2, d3, fast)  # t + dt/2
    G3, K3, M3 = rk4_stage_x3(X3, U3, E3, F3, M3, dt, g4, g5, d4, d5, fast)  # t + dt
    h6 = dt / 6.0
    return (
        rk4_sum(Xa, B3[0], C3[0], D3[0], E3[0], F3[0], G3[0], K3[0], h6, M3[0])
        + rk4_sum(Xb, B3[1], C3[1], D3[1], E3[1], F3[1], G3[1], K3[1], h6, M3[1])
        + rk4_sum(Xc, B3[2], C3[2], D3[2], E3[2], F3[2], G3[2], K3[2], h6, M3[2])
    )
