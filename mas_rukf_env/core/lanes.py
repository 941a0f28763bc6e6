"""The filters of one scenario step as lanes in structure-of-arrays blocks that LLVM vectorises:
Cholesky and sigma points of a block, the time update (:func:`predict_block`) and the
measurement update (:func:`update_block`), the lanes' Q and R.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .fasttrig import (
    FAST_TRIG_LIMIT,
)
from .layout import (
    NOM,
    NSIG,
    NX,
    NZ,
    PROBE,
)
from .linalg import (
    TRI_A,
    TRI_B,
    chol4,
)
from .plant import (
    rk4_point_libm,
    rk4_x3,
)

# ---- lane blocks ------------------------------------------------------------------------------
# The filters of a scenario step are lanes: (agent, filter) pairs, agent-major, filter order
# NOM, PROBE, OUT, in blocks of at most NB lanes whose loops run over the block's lanes padded
# to a multiple of 4 with benign lanes. Lane data live in 1-D arrays, field e of lane l at
# e * NB + l; sigma point s of lane l is point p = point_offset(s, nlp) + l of 1-D point arrays,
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
        Lt = chol4(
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
        o = point_offset(s, nlp)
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


@njit(cache=True, error_model="numpy")
def point_offset(s: int, nlp: int) -> int:
    """Offset of sigma point s in the point arrays: three chains of three points, NPT // 3 apart."""
    return (s // 3) * (3 * NB) + (s % 3) * nlp


@njit(cache=True, error_model="numpy")
def _rk4_points(
    nlp: int, SX: np.ndarray, SU: np.ndarray, SY: np.ndarray, SB: np.ndarray, dt: float, Gt, Dt, fast: bool
) -> None:  # type: ignore[no-untyped-def]
    """:func:`rk4_staged` of the 9 nlp sigma points of a block (``SU``: u1, u2, h1/2, h2/2).

    Three independent points per iteration (chains NPT // 3 apart, see :func:`point_offset`) give
    the out-of-order core independent work while one RK4's sin/cos chain is in flight.
    ``SB`` receives each point's largest |sin/cos argument|.
    """
    T3 = 3 * NB
    if fast:
        for p in range(3 * nlp):
            r = rk4_x3(SX, SU, p, T3, NPT, Gt, Dt, dt, True)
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
                o = point_offset(s, nlp) + l
                y0, y1, y2, y3, big = rk4_point_libm(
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
def predict_block(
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
        o = point_offset(s, nlp)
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
        o = point_offset(s, nlp)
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
        o = point_offset(s, nlp)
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
def update_block(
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
        o = point_offset(s, nlp)
        for l in range(nlp):
            LO[ac + l] += w * SX[o + l]
            LO[ac + NB + l] += w * SX[NPT + o + l]
    for s in range(NSIG):
        w = Wc[s]
        o = point_offset(s, nlp)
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
def lane_qr(LI, bk, ll, i, f, b, use_aukf, Qnom, Rnom, Qa, Ra, fade, Q_probe, Q_out, R_probe, R_out):  # type: ignore[no-untyped-def]
    """Lane (bk, ll)'s (Q + Q') / 2, R and fading factor: filter f of agent i in scenario b."""
    for e in range(10):
        pa = TRI_A[e]
        pb = TRI_B[e]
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
def filter_qr(Qf, Rf, want_q, i, f, b, use_aukf, Qnom, Rnom, Qa, Ra, Q_probe, Q_out, R_probe, R_out):  # type: ignore[no-untyped-def]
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
def lane_blocks(A: int, run_nom: bool, run_probe: bool, h1: np.ndarray, h2: np.ndarray):  # type: ignore[no-untyped-def]
    """The lanes of a scenario step, set up once per kernel call: (agent, filter) pairs, agent
    major in filter order NOM, PROBE, OUT (side filters only when run), in blocks of NB whose
    loops run over the lanes padded to a multiple of 4 with benign lanes (x = 0, P = I, R = I).

    Returns ``lane_i, lane_f (nl,)`` int, ``nlp (nblk,)`` padded lane counts, the block inputs
    ``LI (nblk, N_LI * NB)`` (P = I, fade = 1, R = I, h/2 per lane), outputs ``LO``, and the
    sigma-point work arrays ``SX``, ``SY (nblk, .)``, ``SU``, ``SB``."""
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
    return lane_i, lane_f, nlp, LI, LO, SX, SY, SU, SB
