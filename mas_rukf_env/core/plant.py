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
    _amax,
    _cos,
    _sin,
)
from .layout import FM_KINEMATIC, FM_NOMINAL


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
def _rk4_x3(SX, SU, p, T3, npt, G, D, dt, fast):  # type: ignore[no-untyped-def]
    """3 independent :func:`rk4_staged` steps, interleaved stage by stage for ILP.

    The points are columns ``p``, ``p + T3`` and ``p + 2 T3`` of the structure-of-arrays blocks
    ``SX`` (x1, x2, v1, v2, each ``npt`` long) and ``SU`` (u1, u2, h1 / 2, h2 / 2); returns
    (x1, x2, v1, v2, largest |sin/cos argument|) per point."""
    pb = p + T3
    pc = p + 2 * T3
    xa1, xa2, va1, va2 = SX[p], SX[npt + p], SX[2 * npt + p], SX[3 * npt + p]
    ua1, ua2, ha1, ha2 = SU[p], SU[npt + p], SU[2 * npt + p], SU[3 * npt + p]
    xb1, xb2, vb1, vb2 = SX[pb], SX[npt + pb], SX[2 * npt + pb], SX[3 * npt + pb]
    ub1, ub2, hb1, hb2 = SU[pb], SU[npt + pb], SU[2 * npt + pb], SU[3 * npt + pb]
    xc1, xc2, vc1, vc2 = SX[pc], SX[npt + pc], SX[2 * npt + pc], SX[3 * npt + pc]
    uc1, uc2, hc1, hc2 = SU[pc], SU[npt + pc], SU[2 * npt + pc], SU[3 * npt + pc]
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
