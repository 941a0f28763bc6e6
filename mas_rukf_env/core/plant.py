"""The plant and its integration: the agents' dynamics (Table 1, switching gains, disturbance),
the staged RK4 of one state, the structure-of-arrays RK4 of the plant's points and the
three-point RK4 of the lane blocks' sigma points.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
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
    # stage 1 (t)
    b1, b2, big = plant_rate(x1, x2, v1, v2, G[0], G[1], D[0], D[1], u1, u2, hh1, hh2, fast)
    # stage 2 (t + dt/2)
    c1 = v1 + 0.5 * dt * b1
    c2 = v2 + 0.5 * dt * b2
    d1, d2, m = plant_rate(
        x1 + 0.5 * dt * v1, x2 + 0.5 * dt * v2, c1, c2, G[2], G[3], D[2], D[3], u1, u2, hh1, hh2, fast
    )
    big = max2(big, m)
    # stage 3 (t + dt/2)
    e1 = v1 + 0.5 * dt * d1
    e2 = v2 + 0.5 * dt * d2
    f1, f2, m = plant_rate(
        x1 + 0.5 * dt * c1, x2 + 0.5 * dt * c2, e1, e2, G[2], G[3], D[2], D[3], u1, u2, hh1, hh2, fast
    )
    big = max2(big, m)
    # stage 4 (t + dt)
    g1 = v1 + dt * f1
    g2 = v2 + dt * f2
    k1, k2, m = plant_rate(x1 + dt * e1, x2 + dt * e2, g1, g2, G[4], G[5], D[4], D[5], u1, u2, hh1, hh2, fast)
    big = max2(big, m)
    h6 = dt / 6.0
    return (
        x1 + h6 * (v1 + 2.0 * c1 + 2.0 * e1 + g1),
        x2 + h6 * (v2 + 2.0 * c2 + 2.0 * e2 + g2),
        v1 + h6 * (b1 + 2.0 * d1 + 2.0 * f1 + k1),
        v2 + h6 * (b2 + 2.0 * d2 + 2.0 * f2 + k2),
        big,
    )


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
def rk4_x3(SX, SU, p, T3, npt, G, D, dt, fast):  # type: ignore[no-untyped-def]
    """3 independent RK4 steps (:func:`rk4_point`), interleaved stage by stage for ILP.

    The points are columns ``p``, ``p + T3`` and ``p + 2 T3`` of the structure-of-arrays blocks
    ``SX`` (x1, x2, v1, v2, each ``npt`` long) and ``SU`` (u1, u2, h1 / 2, h2 / 2); returns
    (x1, x2, v1, v2, largest |sin/cos argument|) per point. One long RK4 is a chain of 8
    dependent sin/cos; three chains side by side give the out-of-order core independent work.
    """
    pb = p + T3
    pc = p + 2 * T3
    xa1, xa2, va1, va2 = SX[p], SX[npt + p], SX[2 * npt + p], SX[3 * npt + p]
    ua1, ua2, ha1, ha2 = SU[p], SU[npt + p], SU[2 * npt + p], SU[3 * npt + p]
    xb1, xb2, vb1, vb2 = SX[pb], SX[npt + pb], SX[2 * npt + pb], SX[3 * npt + pb]
    ub1, ub2, hb1, hb2 = SU[pb], SU[npt + pb], SU[2 * npt + pb], SU[3 * npt + pb]
    xc1, xc2, vc1, vc2 = SX[pc], SX[npt + pc], SX[2 * npt + pc], SX[3 * npt + pc]
    uc1, uc2, hc1, hc2 = SU[pc], SU[npt + pc], SU[2 * npt + pc], SU[3 * npt + pc]
    g0, g1, g2, g3, g4, g5 = G
    d0, d1, d2, d3, d4, d5 = D
    h = 0.5 * dt
    # stage 1 (t)
    ba1, ba2, ma = plant_rate(xa1, xa2, va1, va2, g0, g1, d0, d1, ua1, ua2, ha1, ha2, fast)
    bb1, bb2, mb = plant_rate(xb1, xb2, vb1, vb2, g0, g1, d0, d1, ub1, ub2, hb1, hb2, fast)
    bc1, bc2, mc = plant_rate(xc1, xc2, vc1, vc2, g0, g1, d0, d1, uc1, uc2, hc1, hc2, fast)
    # stage 2 (t + dt/2)
    ca1, ca2, cb1, cb2 = va1 + h * ba1, va2 + h * ba2, vb1 + h * bb1, vb2 + h * bb2
    cc1, cc2 = vc1 + h * bc1, vc2 + h * bc2
    da1, da2, m = plant_rate(xa1 + h * va1, xa2 + h * va2, ca1, ca2, g2, g3, d2, d3, ua1, ua2, ha1, ha2, fast)
    ma = max2(ma, m)
    db1, db2, m = plant_rate(xb1 + h * vb1, xb2 + h * vb2, cb1, cb2, g2, g3, d2, d3, ub1, ub2, hb1, hb2, fast)
    mb = max2(mb, m)
    dc1, dc2, m = plant_rate(xc1 + h * vc1, xc2 + h * vc2, cc1, cc2, g2, g3, d2, d3, uc1, uc2, hc1, hc2, fast)
    mc = max2(mc, m)
    # stage 3 (t + dt/2)
    ea1, ea2, eb1, eb2 = va1 + h * da1, va2 + h * da2, vb1 + h * db1, vb2 + h * db2
    ec1, ec2 = vc1 + h * dc1, vc2 + h * dc2
    fa1, fa2, m = plant_rate(xa1 + h * ca1, xa2 + h * ca2, ea1, ea2, g2, g3, d2, d3, ua1, ua2, ha1, ha2, fast)
    ma = max2(ma, m)
    fb1, fb2, m = plant_rate(xb1 + h * cb1, xb2 + h * cb2, eb1, eb2, g2, g3, d2, d3, ub1, ub2, hb1, hb2, fast)
    mb = max2(mb, m)
    fc1, fc2, m = plant_rate(xc1 + h * cc1, xc2 + h * cc2, ec1, ec2, g2, g3, d2, d3, uc1, uc2, hc1, hc2, fast)
    mc = max2(mc, m)
    # stage 4 (t + dt)
    ga1, ga2, gb1, gb2 = va1 + dt * fa1, va2 + dt * fa2, vb1 + dt * fb1, vb2 + dt * fb2
    gc1, gc2 = vc1 + dt * fc1, vc2 + dt * fc2
    ka1, ka2, m = plant_rate(
        xa1 + dt * ea1, xa2 + dt * ea2, ga1, ga2, g4, g5, d4, d5, ua1, ua2, ha1, ha2, fast
    )
    ma = max2(ma, m)
    kb1, kb2, m = plant_rate(
        xb1 + dt * eb1, xb2 + dt * eb2, gb1, gb2, g4, g5, d4, d5, ub1, ub2, hb1, hb2, fast
    )
    mb = max2(mb, m)
    kc1, kc2, m = plant_rate(
        xc1 + dt * ec1, xc2 + dt * ec2, gc1, gc2, g4, g5, d4, d5, uc1, uc2, hc1, hc2, fast
    )
    mc = max2(mc, m)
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
