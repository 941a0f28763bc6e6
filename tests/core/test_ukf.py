"""The unscented Kalman filter helpers of the fused kernel.

Checked against closed forms (the linear Kalman filter, exact unscented transforms of linear
maps) and against an independent implementation (FilterPy 2.0).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mas_rukf_env.config import PAPER_F_GAINS, PAPER_H1, PAPER_H2
from mas_rukf_env.core.layout import (
    FM_KINEMATIC,
    FM_NOMINAL,
    FM_TRUE,
    LINEAR,
    POSITION,
    RANGE_BEARING,
    UKFWork,
    Unscented,
    ukf_work,
)
from mas_rukf_env.core.linalg import cholesky, cholesky_jitter, wrap_angle
from mas_rukf_env.core.plant import rk4
from mas_rukf_env.core.ukf import measure, measure_h, sigma_points, ukf_predict, ukf_update, ut_weights

NX, NZ, NSIG = 4, 2, 9
GAINS = np.array(PAPER_F_GAINS, dtype=np.float64)
SWITCH = np.array([5.0, 10.0, 15.0])
DT = 0.01


def _weights(alpha: float = 1.0, beta: float = 2.0, kappa: float = 1.0):
    Wm, Wc, c = ut_weights(NX, alpha, beta, kappa)
    return np.ascontiguousarray(Wm), np.ascontiguousarray(Wc), float(c)


def Scratch() -> UKFWork:
    """The work arrays ukf_predict/ukf_update write into, zeroed."""
    return UKFWork(*(np.zeros_like(w) for w in ukf_work()))


def predict(
    x,
    P,
    Q,
    sc,
    Wm,
    Wc,
    c,
    *,
    t=0.0,
    u=(0.0, 0.0),
    h=(0.0, 0.0),
    fmode=FM_KINEMATIC,
    damp=0.0,
    dfreq=0.5,
    fade=1.0,
    jitter=1e-9,
) -> bool:
    return ukf_predict(
        x, P, Q, fade, t, DT, np.array(u, dtype=float), np.array(h, dtype=float), GAINS, SWITCH,
        fmode, damp, dfreq, Unscented(Wm, Wc, c, jitter), sc,
    )  # fmt: skip


def update(x, P, R, y, mtype, sc, Wm, Wc, c, *, redraw=True, jitter=1e-9):
    Xin = sc.X if redraw else sc.Xf
    return ukf_update(x, P, R, y, mtype, Unscented(Wm, Wc, c, jitter), redraw, Xin, sc)


def _random_spd(rng: np.random.Generator, n: int, scale: float = 1.0, floor: float = 0.1) -> np.ndarray:
    M = rng.standard_normal((n, n))
    return scale * (M @ M.T / n + floor * np.eye(n))


# --------------------------------------------------------------------------------------------
# (a) linear system: the UKF is the Kalman filter
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("redraw", "zero_q"), [(True, False), (False, True)])
def test_ukf_equals_linear_kalman_filter(redraw: bool, zero_q: bool) -> None:
    """fmode=2 (f=0), no disturbance, u=0: RK4 of x'=v, v'=0 is exactly F = [[I, dt I], [0, I]].

    With redrawn sigma points the UKF must equal the KF for any Q. Without redrawing, the
    propagated points do not carry Q, so the equality holds only with Q = 0.
    """
    rng = np.random.default_rng(1)
    Wm, Wc, c = _weights()
    sc = Scratch()
    F = np.block([[np.eye(2), DT * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    Q = np.zeros((4, 4)) if zero_q else _random_spd(rng, 4, 1e-3)
    R = _random_spd(rng, 2, 1e-2)
    x = rng.standard_normal(4)
    P = _random_spd(rng, 4, 0.5)
    xk, Pk = x.copy(), P.copy()
    for k in range(60):
        assert predict(x, P, Q, sc, Wm, Wc, c, t=k * DT)
        xk = F @ xk
        Pk = F @ Pk @ F.T + Q
        np.testing.assert_allclose(x, xk, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P, Pk, rtol=1e-10, atol=1e-12)
        y = H @ xk + rng.standard_normal(2) * 0.1
        ok, nis = update(x, P, R, y, POSITION, sc, Wm, Wc, c, redraw=redraw)
        assert ok
        S = H @ Pk @ H.T + R
        Kg = Pk @ H.T @ np.linalg.inv(S)
        nu = y - H @ xk
        xk = xk + Kg @ nu
        Pk = Pk - Kg @ S @ Kg.T
        np.testing.assert_allclose(sc.nu, nu, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(sc.S, S, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(sc.K, Kg, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(x, xk, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P, Pk, rtol=1e-10, atol=1e-13)
        assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-10)
    # the filter has converged to a steady state with a small covariance: the test did not
    # run on a trivial trajectory
    assert np.trace(P) < np.trace(_random_spd(np.random.default_rng(1), 4, 0.5))


def test_predict_fading_factor_scales_spread_not_q() -> None:
    """P^- = fade * F P F' + Q (the AUKF's fading factor multiplies only the propagated part)."""
    rng = np.random.default_rng(2)
    Wm, Wc, c = _weights()
    sc = Scratch()
    F = np.block([[np.eye(2), DT * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    Q = _random_spd(rng, 4, 1e-3)
    x = rng.standard_normal(4)
    P = _random_spd(rng, 4)
    P_expected = 3.5 * F @ P @ F.T + Q
    assert predict(x, P, Q, sc, Wm, Wc, c, fade=3.5)
    np.testing.assert_allclose(P, P_expected, rtol=1e-11)


def test_kinematic_predict_with_control_and_disturbance() -> None:
    """f = 0 with constant u and disturbance d(t): x' = v, v' = u + d(t); RK4 is exact for u."""
    Wm, Wc, c = _weights()
    sc = Scratch()
    x = np.array([0.3, -0.2, 1.0, 0.5])
    P = 0.01 * np.eye(4)
    u = (0.7, -1.3)
    assert predict(x, P, np.zeros((4, 4)), sc, Wm, Wc, c, u=u)
    expected = np.array(
        [
            0.3 + DT * 1.0 + 0.5 * DT**2 * u[0],
            -0.2 + DT * 0.5 + 0.5 * DT**2 * u[1],
            1.0 + DT * u[0],
            0.5 + DT * u[1],
        ]
    )
    np.testing.assert_allclose(x, expected, rtol=1e-13)


# --------------------------------------------------------------------------------------------
# (b) the unscented transform is exact for linear maps
# --------------------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(
    n=st.integers(1, 6),
    m=st.integers(1, 4),
    alpha=st.floats(0.3, 2.0),
    beta=st.floats(0.0, 3.0),
    kappa=st.floats(0.0, 3.0),
    seed=st.integers(0, 2**32 - 1),
    shift=arrays(np.float64, 6, elements=st.floats(-10, 10)),
)
def test_unscented_transform_exact_for_linear_maps(n, m, alpha, beta, kappa, seed, shift) -> None:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n))
    b = rng.standard_normal(m) * 3.0
    x = shift[:n].copy()
    M = rng.standard_normal((n, n))
    P = M @ M.T + 1e-2 * np.eye(n)
    Wm, Wc, c = ut_weights(n, alpha, beta, kappa)
    # the weights are those of the scaled unscented transform
    lam = alpha**2 * (n + kappa) - n
    assert c == pytest.approx(math.sqrt(n + lam))
    assert Wm.sum() == pytest.approx(1.0)
    assert Wc[0] == pytest.approx(Wm[0] + 1 - alpha**2 + beta)
    L = np.zeros((n, n))
    assert cholesky(P.copy(), L)
    np.testing.assert_allclose(L, np.linalg.cholesky(P), rtol=1e-8, atol=1e-10 * np.abs(L).max())
    X = np.zeros((2 * n + 1, n))
    sigma_points(x, L, c, X)
    Y = X @ A.T + b
    mean = Wm @ Y
    d = Y - mean
    cov = (Wc[:, None] * d).T @ d
    scale = 1.0 + np.abs(A @ x + b).max()
    np.testing.assert_allclose(mean, A @ x + b, rtol=1e-9, atol=1e-9 * scale)
    cref = A @ P @ A.T
    np.testing.assert_allclose(cov, cref, rtol=1e-8, atol=1e-9 * np.abs(cref).max())


# --------------------------------------------------------------------------------------------
# (c) parity with FilterPy 2.0 on the nonlinear Table-1 plant
# --------------------------------------------------------------------------------------------


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _hx_range_bearing(x: np.ndarray) -> np.ndarray:
    return np.array([math.hypot(x[0], x[1]), math.atan2(x[1], x[0])])


@pytest.mark.parametrize("mtype", [POSITION, RANGE_BEARING])
def test_parity_with_filterpy(mtype: int) -> None:
    filterpy = pytest.importorskip("filterpy")
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    assert filterpy.__version__.startswith("2.")  # FilterPy 2.0 re-draws sigma points after predict
    u = (0.3, -0.2)
    h = (PAPER_H1[0], PAPER_H2[0])
    damp, dfreq = 0.1, 0.5

    def fx(x, dt, t):
        out = np.empty(4)
        rk4(
            np.ascontiguousarray(x, dtype=np.float64),
            out,
            t,
            dt,
            u[0],
            u[1],
            h[0],
            h[1],
            GAINS,
            SWITCH,
            FM_NOMINAL,
            damp,
            dfreq,
        )
        return out

    if mtype == POSITION:

        def hx(x):
            return np.array([x[0], x[1]])

        kw = {}
        R = np.array([[1e-2, 2e-3], [2e-3, 2e-2]])
        x0 = np.array([1.0, 0.5, 0.0, 0.0])
    else:
        hx = _hx_range_bearing

        def residual_z(a, b):
            return np.array([a[0] - b[0], _wrap(a[1] - b[1])])

        def z_mean(sigmas, Wm):
            return np.array(
                [Wm @ sigmas[:, 0], math.atan2(Wm @ np.sin(sigmas[:, 1]), Wm @ np.cos(sigmas[:, 1]))]
            )

        kw = {"residual_z": residual_z, "z_mean_fn": z_mean}
        R = np.diag([1e-2, 2.5e-3])
        # start near the negative x axis so that the bearing crosses +-pi during the run
        x0 = np.array([-1.5, 0.02, 0.0, 0.3])

    pts = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=1.0)
    ukf = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=DT, hx=hx, fx=fx, points=pts, **kw)
    Q = np.diag([1e-5, 1e-5, 1e-3, 1e-3]) + 1e-6
    ukf.Q = Q.copy()
    ukf.R = R.copy()
    ukf.x = x0 + np.array([0.05, -0.03, 0.1, -0.1])
    ukf.P = np.diag([0.05, 0.05, 0.1, 0.1])

    Wm, Wc, c = _weights()
    np.testing.assert_allclose(Wm, pts.Wm, rtol=1e-14)
    np.testing.assert_allclose(Wc, pts.Wc, rtol=1e-14)
    sc = Scratch()
    x = ukf.x.copy()
    P = ukf.P.copy()
    rng = np.random.default_rng(3)
    xt = x0.copy()
    LR = np.linalg.cholesky(R)
    bearings = []
    for k in range(150):
        t = k * DT
        xt = fx(xt, DT, t) + rng.standard_normal(4) * np.sqrt(np.diag(Q))
        y = hx(xt) + LR @ rng.standard_normal(2)
        if mtype == RANGE_BEARING:
            y[1] = _wrap(y[1])
            bearings.append(y[1])
        ukf.predict(t=t)
        assert predict(x, P, Q, sc, Wm, Wc, c, t=t, u=u, h=h, fmode=FM_NOMINAL, damp=damp, dfreq=dfreq)
        np.testing.assert_allclose(x, ukf.x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(P, ukf.P, rtol=1e-8, atol=1e-8 * np.abs(ukf.P).max())
        ukf.update(y)
        ok, nis = update(x, P, R, y, mtype, sc, Wm, Wc, c, redraw=True)
        assert ok
        np.testing.assert_allclose(sc.nu, ukf.y, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(sc.S, ukf.S, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(x, ukf.x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(P, ukf.P, rtol=1e-8, atol=1e-8 * np.abs(ukf.P).max())
        assert nis == pytest.approx(ukf.mahalanobis**2, rel=1e-7)
    if mtype == RANGE_BEARING:
        b = np.array(bearings)
        # the run really crossed the +-pi cut (a naive mean/residual would be off by 2 pi)
        assert (b > 2.5).any() and (b < -2.5).any()


# --------------------------------------------------------------------------------------------
# (d) Cholesky with jitter, NIS
# --------------------------------------------------------------------------------------------


def test_cholesky_matches_numpy_and_rejects_non_spd() -> None:
    rng = np.random.default_rng(4)
    P = _random_spd(rng, 4)
    L = np.full((4, 4), np.nan)
    assert cholesky(P, L)
    np.testing.assert_allclose(L, np.linalg.cholesky(P), rtol=1e-12)
    assert np.all(np.triu(L, 1) == 0.0)
    assert not cholesky(np.diag([1.0, 1.0, 0.0, 1.0]), np.zeros((4, 4)))
    assert not cholesky(np.diag([1.0, -1.0, 1.0, 1.0]), np.zeros((4, 4)))
    assert not cholesky(np.diag([1.0, np.nan, 1.0, 1.0]), np.zeros((4, 4)))


def test_cholesky_jitter_spd_untouched() -> None:
    rng = np.random.default_rng(5)
    P = _random_spd(rng, 4)
    P0 = P.copy()
    L = np.zeros((4, 4))
    assert cholesky_jitter(P, L, 1e-9)
    np.testing.assert_array_equal(P, P0)
    np.testing.assert_allclose(L @ L.T, P0, rtol=1e-12)


def test_cholesky_jitter_symmetrises() -> None:
    rng = np.random.default_rng(6)
    P = _random_spd(rng, 4)
    A = P.copy()
    A[0, 1] += 1e-3
    A[1, 0] -= 1e-3
    L = np.zeros((4, 4))
    assert cholesky_jitter(A, L, 1e-9)
    np.testing.assert_allclose(A, P, rtol=0, atol=1e-15)
    np.testing.assert_allclose(L @ L.T, P, rtol=1e-12)


def test_cholesky_jitter_recovers_slightly_indefinite() -> None:
    rng = np.random.default_rng(7)
    V, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    eig = np.array([1.0, 0.5, 0.1, -1e-9])
    P = V @ np.diag(eig) @ V.T
    P = 0.5 * (P + P.T)
    assert not cholesky(P.copy(), np.zeros((4, 4)))  # plain Cholesky fails
    A = P.copy()
    L = np.zeros((4, 4))
    assert cholesky_jitter(A, L, 1e-9)
    # the returned factor is that of the (in place) jittered matrix, which differs from P only
    # by a small multiple of the identity
    np.testing.assert_allclose(L @ L.T, A, rtol=1e-10, atol=1e-14)
    added = np.diag(A - P)
    assert np.allclose(added, added[0]) and added[0] > 1e-9
    assert added[0] < 1e-4 * np.trace(np.abs(P)) / 4 * 1.0001
    np.testing.assert_allclose(A - np.diag(np.diag(A)), P - np.diag(np.diag(P)), atol=0)
    assert np.linalg.eigvalsh(A).min() > 0


def test_cholesky_jitter_gives_up_on_strongly_negative() -> None:
    P = np.diag([1.0, 1.0, 1.0, -1.0])
    L = np.zeros((4, 4))
    assert not cholesky_jitter(P, L, 1e-9)
    P = -np.eye(4)
    assert not cholesky_jitter(P, L, 1e-9)


@pytest.mark.parametrize("mtype", [POSITION, RANGE_BEARING])
def test_update_nis_and_outputs_match_numpy(mtype: int) -> None:
    """NIS = nu' S^-1 nu, with nu, S, Pzz, K nu and the post-fit residual recomputed by numpy."""
    rng = np.random.default_rng(8 + mtype)
    Wm, Wc, c = _weights()
    for _ in range(20):
        sc = Scratch()
        x = np.array([2.0, 1.0, 0.0, 0.0]) + 0.5 * rng.standard_normal(4)
        P = _random_spd(rng, 4, 0.05, 0.2)
        R = _random_spd(rng, 2, 0.01, 0.5)
        if mtype == POSITION:

            def h(v):
                return v[:2].copy()
        else:
            h = _hx_range_bearing
        y = h(x + rng.multivariate_normal(np.zeros(4), P)) + rng.multivariate_normal(np.zeros(2), R)
        # independent numpy unscented update
        Ls = np.linalg.cholesky(P)
        X = np.vstack([x, x + c * Ls.T, x - c * Ls.T])
        Z = np.array([h(s) for s in X])
        zh = Wm @ Z
        if mtype == RANGE_BEARING:
            zh[1] = math.atan2(Wm @ np.sin(Z[:, 1]), Wm @ np.cos(Z[:, 1]))
        dZ = Z - zh
        if mtype == RANGE_BEARING:
            dZ[:, 1] = (dZ[:, 1] + np.pi) % (2 * np.pi) - np.pi
        Pzz = (Wc[:, None] * dZ).T @ dZ
        S = Pzz + R
        Pxz = (Wc[:, None] * (X - x)).T @ dZ
        Kg = Pxz @ np.linalg.inv(S)
        nu = y - zh
        if mtype == RANGE_BEARING:
            nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
        xp = x + Kg @ nu
        Pp = P - Kg @ S @ Kg.T
        post = y - h(xp)
        if mtype == RANGE_BEARING:
            post[1] = (post[1] + np.pi) % (2 * np.pi) - np.pi

        xk, Pk = x.copy(), P.copy()
        ok, nis = update(xk, Pk, R, y, mtype, sc, Wm, Wc, c, redraw=True)
        assert ok
        np.testing.assert_allclose(sc.nu, nu, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(sc.S, S, rtol=1e-10)
        np.testing.assert_allclose(sc.Pzz, Pzz, rtol=1e-10, atol=1e-15)
        assert nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-10)
        np.testing.assert_allclose(sc.dx, Kg @ nu, rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(xk, xp, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(Pk, Pp, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(Pk, Pk.T, rtol=0, atol=0)
        np.testing.assert_allclose(sc.post, post, rtol=1e-9, atol=1e-13)


def test_update_fails_cleanly_on_bad_innovation_covariance() -> None:
    Wm, Wc, c = _weights()
    sc = Scratch()
    x = np.zeros(4)
    P = 1e-3 * np.eye(4)
    R = -np.eye(2)  # S = Pzz + R is negative definite
    ok, nis = update(x, P, R, np.array([0.1, 0.2]), POSITION, sc, Wm, Wc, c)
    assert not ok
    assert nis == 0.0
    np.testing.assert_array_equal(x, np.zeros(4))  # nothing was applied


def test_measure_models() -> None:
    z = np.zeros(2)
    measure(np.array([3.0, -4.0, 1.0, 2.0]), POSITION, z)
    np.testing.assert_array_equal(z, [3.0, -4.0])
    measure(np.array([3.0, -4.0, 1.0, 2.0]), RANGE_BEARING, z)
    np.testing.assert_allclose(z, [5.0, math.atan2(-4.0, 3.0)])


@pytest.mark.parametrize("a", [0.0, 0.5, 3.0, -3.0, 7.0, -7.0, 100.0, -100.0, math.pi - 1e-9])
def test_wrap_angle_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


# --------------------------------------------------------------------------------------------
# the process model: RK4 of Table 1 against an independent implementation
# --------------------------------------------------------------------------------------------


def _rhs(t, s, u, h, fmode, damp, dfreq):
    x1, x2, v1, v2 = s
    if fmode == FM_KINEMATIC:
        a1 = a2 = 0.0
    else:
        row = 0
        if fmode == FM_TRUE:
            row = int(np.searchsorted(SWITCH, t, side="left"))  # t <= 5 -> 0, (5, 10] -> 1, ...
        a1, a2 = GAINS[row]
    f1 = a1 * x2 * math.sin(math.pi / 4 + h[0] * v1 / 2)
    f2 = a2 * x1 * math.cos(h[1] * v2 / 2)
    d = damp * np.array([math.sin(dfreq * t), math.cos(dfreq * t)])
    return np.array([v1, v2, f1 + u[0] + d[0], f2 + u[1] + d[1]])


@pytest.mark.parametrize("fmode", [FM_NOMINAL, FM_TRUE, FM_KINEMATIC])
@pytest.mark.parametrize("t", [0.0, 4.995, 7.0, 9.996, 14.995, 20.0])
def test_rk4_matches_reference(fmode: int, t: float) -> None:
    rng = np.random.default_rng(int(t * 1000) + fmode)
    s = rng.standard_normal(4)
    u = tuple(rng.standard_normal(2))
    h = (PAPER_H1[2], PAPER_H2[2])
    args = (u, h, fmode, 0.1, 0.5)
    k1 = _rhs(t, s, *args)
    k2 = _rhs(t + DT / 2, s + DT / 2 * k1, *args)
    k3 = _rhs(t + DT / 2, s + DT / 2 * k2, *args)
    k4 = _rhs(t + DT, s + DT * k3, *args)
    ref = s + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    out = np.empty(4)
    rk4(s.copy(), out, t, DT, u[0], u[1], h[0], h[1], GAINS, SWITCH, fmode, 0.1, 0.5)
    np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-15)


def test_rk4_switches_rows_at_the_switch_times() -> None:
    s = np.array([0.5, 1.0, 0.2, -0.1])
    outs = {}
    for t in (2.0, 7.0, 12.0, 30.0):
        out = np.empty(4)
        rk4(s, out, t, DT, 0.0, 0.0, 0.6, 0.3, GAINS, SWITCH, FM_TRUE, 0.0, 0.5)
        outs[t] = out
        nom = np.empty(4)
        rk4(s, nom, t, DT, 0.0, 0.0, 0.6, 0.3, GAINS, SWITCH, FM_NOMINAL, 0.0, 0.5)
        # rows 0 and 3 of Table 1 are equal, so the nominal model is exact outside [5, 15]
        if t in (2.0, 30.0):
            np.testing.assert_array_equal(out, nom)
        else:
            assert not np.allclose(out, nom)
    assert not np.allclose(outs[7.0], outs[12.0])


def test_wrap_angle_interval_as_documented() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)


def test_linear_measurement_model():
    import mas_rukf_env as mre

    H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.5, 0.5, 0.0]])
    X = np.array([0.3, -0.2, 1.5, 2.0])
    z = np.empty(2)
    measure_h(X, LINEAR, H, z)
    np.testing.assert_allclose(z, H @ X, rtol=0, atol=1e-15)
    # the linear model with H = [I 0] is the position model (vectorised vs scalar path: ~1e-14)
    base = mre.get_scenario("default/uncertain-dynamics", plant__horizon=5.0)
    a = mre.simulate(base, "fixed:2,1", seed=0)
    b = mre.simulate(mre.get_scenario(base, measurement__model="linear"), "fixed:2,1", seed=0)
    np.testing.assert_allclose(a.x_hat, b.x_hat, rtol=0, atol=1e-10)
    # a mixed sensor runs and differs
    c = mre.simulate(
        mre.get_scenario(base, measurement__model="linear", measurement__H=H), "fixed:2,1", seed=0
    )
    assert not c.diverged and not np.allclose(a.x_hat, c.x_hat)
    with pytest.raises(ValueError, match=r"MeasurementConfig\.H"):
        mre.get_scenario(base, measurement__model="linear", measurement__H=[[1, 0, 0, 0], [2, 0, 0, 0]])
