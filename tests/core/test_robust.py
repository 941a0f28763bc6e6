"""The Huber M-estimation output filter (core/robust.py, ``robust.update="huber"``, ``"huber:i,j"``).

Oracles: a closed form (an exact prior, Pzz = 0: one re-weighting, R~_ii = R_ii |r_i| / c), the
stationarity condition of Huber's regression cost on a linear model, and bit-for-bit equality
with the plain UKF where no residual passes the threshold.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core.layout import POSITION, Unscented, ukf_work
from mas_rukf_env.core.robust import huber_r
from mas_rukf_env.core.ukf import ukf_update_h, ut_weights
from mas_rukf_env.modes import ESTIMATORS
from mas_rukf_env.resolver import resolve


def _psi(r: np.ndarray, c: float) -> np.ndarray:
    return np.where(np.abs(r) <= c, r, c * np.sign(r))


def test_no_outlier_leaves_r_as_it_is() -> None:
    R = np.array([[1e-2, 2e-3], [2e-3, 2e-2]])
    Pzz = np.array([[3e-3, 1e-3], [1e-3, 4e-3]])
    Rw = np.full((2, 2), np.nan)
    assert huber_r(np.array([0.05, -0.08]), Pzz, R, 1e6, 10, Rw) == 0
    assert np.array_equal(Rw, R)


def test_exact_prior_closed_form() -> None:
    # Pzz = 0: the residual is nu itself, r = L^-1 nu, and one re-weighting is the fixed point
    r, c = 4e-3, 1.345
    R = r * np.eye(2)
    nu = np.array([10.0 * np.sqrt(r), 0.5 * np.sqrt(r)])
    Rw = np.empty((2, 2))
    assert huber_r(nu, np.zeros((2, 2)), R, c, 10, Rw) == 1
    np.testing.assert_allclose(Rw, np.diag([r * 10.0 / c, r]), rtol=1e-14)


@pytest.mark.parametrize("seed", range(5))
def test_irls_solves_hubers_regression(seed: int) -> None:
    """On a linear model the re-weighted update is the minimiser of
    1/2 |P^-1/2 (x - x-)|^2 + sum_i rho_c((L^-1 (y - H x))_i): its gradient vanishes."""
    rng = np.random.default_rng(seed)
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    A = rng.standard_normal((4, 4))
    Pm = A @ A.T * 1e-3 + 1e-4 * np.eye(4)
    B = rng.standard_normal((2, 2))
    R = B @ B.T * 1e-3 + 1e-3 * np.eye(2)
    L = np.linalg.cholesky(R)
    xm = rng.standard_normal(4)
    y = H @ xm + L @ rng.standard_normal(2) + np.array([0.0, 12.0 * np.sqrt(R[1, 1])])
    c = 1.345
    nu = y - H @ xm
    Rw = np.empty((2, 2))
    assert huber_r(nu, H @ Pm @ H.T, R, c, 50, Rw) > 0
    K = np.linalg.solve(H @ Pm @ H.T + Rw, H @ Pm).T
    x = xm + K @ nu
    rr = np.linalg.solve(L, y - H @ x)
    grad = np.linalg.solve(Pm, x - xm) - H.T @ np.linalg.solve(L.T, _psi(rr, c))
    assert np.linalg.norm(grad) <= 1e-7 * np.linalg.norm(np.linalg.solve(Pm, x - xm))


def _update(x, P, R, y):
    Wm, Wc, c = ut_weights(4, 1.0, 2.0, 0.0)
    ut = Unscented(Wm, Wc, c, 1e-9)
    wk = ukf_work()
    x, P = x.copy(), P.copy()
    ok, _ = ukf_update_h(x, P, R, y, POSITION, np.zeros((2, 4)), ut, True, np.empty((9, 4)), wk)
    assert ok
    return x, P, wk


def test_a_10_sigma_outlier_moves_the_estimate_less() -> None:
    x0 = np.array([0.3, -0.2, 0.1, 0.0])
    P0 = np.diag([4e-3, 4e-3, 1e-2, 1e-2])
    R = 1e-2 * np.eye(2)
    y = x0[:2] + np.array([10.0 * 0.1, 0.0])
    xp, _, wk = _update(x0, P0, R, y)
    Rw = np.empty((2, 2))
    assert huber_r(wk.nu, wk.Pzz, R, 1.345, 10, Rw) == 1
    xh, Ph, _ = _update(x0, P0, Rw, y)
    assert abs(xh[0] - x0[0]) < 0.5 * abs(xp[0] - x0[0])
    assert xh[1] == pytest.approx(xp[1], abs=1e-12)  # the inlier component is not re-weighted
    assert np.all(np.linalg.eigvalsh(Ph) > 0)


def test_closed_loop_equals_the_plain_ukf_without_outliers() -> None:
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=3.0)
    big = replace(cfg, robust=replace(cfg.robust, update="huber", threshold=1e9))
    a = mre.simulate(cfg, "fixed:1,1", seed=2)
    b = mre.simulate(big, "huber:1,1", seed=2)
    assert b.estimator == "huber:1,1"
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.nis, b.nis)
    # the default threshold re-weights some steps, and the option reaches the RUKF too
    c = mre.simulate(cfg, "huber:1,1", seed=2)
    assert not np.array_equal(a.x_hat, c.x_hat)
    r1 = mre.simulate(cfg, "rukf", seed=2)
    r2 = mre.simulate(replace(cfg, robust=replace(cfg.robust, update="huber")), "rukf", seed=2)
    assert not np.array_equal(r1.x_hat, r2.x_hat)


def test_names_and_validation() -> None:
    cfg = mre.get_scenario("default/measurement-outliers")
    assert "huber:i,j" in ESTIMATORS
    assert (resolve("huber:2,1", cfg).kind, resolve("huber:2,1", cfg).cell) == ("huber", (2, 1))
    with pytest.raises(ValueError, match="outside the 4x4 grid"):
        resolve("huber:9,1", cfg)
    with pytest.raises(ValueError, match=r"RobustConfig.update='student'"):
        mre.get_scenario("default/measurement-outliers", robust__update="student")
    with pytest.raises(ValueError, match=r"RobustConfig\.threshold"):
        mre.get_scenario("default/measurement-outliers", robust__threshold=0.0)
