"""The CNN + terminal sliding mode controller: its helpers and the loop with true-state feedback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import chebyshev as C

from mas_rukf_env import get_scenario, simulate
from mas_rukf_env.core.controller import beta_patch, cheb_basis, project, spow

# --------------------------------------------------------------------------------------------
# (a) the controller alone tracks the leader
# --------------------------------------------------------------------------------------------


def test_true_state_feedback_tracks_leader() -> None:
    cfg = get_scenario("paper/uncertain-dynamics", controller__feedback="true")
    res = simulate(cfg, "oracle", seed=0)
    assert not res.diverged
    assert math.isnan(res.t_div)
    assert len(res.t) == cfg.plant.n_steps
    assert np.all(np.isfinite(res.tracking))
    m = (res.t >= 15.0) & (res.t <= 50.0)
    assert res.tracking[m].mean() < 0.1
    # the agents start far from the leader: the controller did the work
    assert res.tracking[0] > 1.0


# --------------------------------------------------------------------------------------------
# (b) beta of (C.21): the C1 patch
# --------------------------------------------------------------------------------------------

MU, NU = 0.01, 0.6


def _beta(a: float) -> float:
    return beta_patch(a, NU, MU)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_beta_patch_is_c1_at_mu(side: float) -> None:
    a0 = side * MU
    exact_value = side * MU**NU
    exact_slope = NU * MU ** (NU - 1.0)  # d/da sign(a)|a|^nu = nu |a|^(nu - 1)
    h = 1e-7 * MU
    inside = _beta(a0 - side * h)
    outside = _beta(a0 + side * h)
    # value: both sides meet at sign(a) mu^nu
    assert _beta(a0) == pytest.approx(exact_value, rel=1e-12)
    assert inside == pytest.approx(exact_value, rel=1e-6)
    assert outside == pytest.approx(exact_value, rel=1e-6)
    # derivative: one-sided finite differences from inside and outside agree with the power's
    d_in = (_beta(a0) - _beta(a0 - side * h)) / (side * h)
    d_out = (_beta(a0 + side * h) - _beta(a0)) / (side * h)
    assert d_in == pytest.approx(exact_slope, rel=1e-4)
    assert d_out == pytest.approx(exact_slope, rel=1e-4)


def test_beta_patch_finite_slope_at_zero_and_odd() -> None:
    h = 1e-9
    slope0 = (_beta(h) - _beta(-h)) / (2 * h)
    # the patch's point: a finite slope l1 = (2 - nu) mu^(nu - 1) at 0 where |a|^nu has none
    assert slope0 == pytest.approx((2.0 - NU) * MU ** (NU - 1.0), rel=1e-5)
    assert _beta(0.0) == 0.0
    for a in np.linspace(-3 * MU, 3 * MU, 61):
        assert _beta(-a) == pytest.approx(-_beta(a), abs=1e-15)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(MU * (1 + 1e-9), 1e3), sgn=st.sampled_from([1.0, -1.0]))
def test_beta_patch_is_signed_power_outside(a: float, sgn: float) -> None:
    assert beta_patch(sgn * a, NU, MU) == pytest.approx(sgn * a**NU, rel=1e-12)


def test_beta_patch_monotone() -> None:
    a = np.linspace(-0.05, 0.05, 2001)
    b = np.array([_beta(v) for v in a])
    assert np.all(np.diff(b) > 0)


# --------------------------------------------------------------------------------------------
# (c) spow
# --------------------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(s=st.floats(1e-300, 1e300), nu=st.floats(0.05, 0.95))
def test_spow_odd_and_real(s: float, nu: float) -> None:
    neg = spow(-s, nu)
    pos = spow(s, nu)
    assert math.isfinite(neg) and math.isfinite(pos)
    assert neg == -pos
    assert pos == pytest.approx(s**nu, rel=1e-12)
    assert neg < 0 < pos


def test_spow_zero() -> None:
    assert spow(0.0, 0.6) == 0.0
    assert spow(-0.0, 0.6) == 0.0


# --------------------------------------------------------------------------------------------
# (d) Chebyshev basis (C.32)-(C.33)
# --------------------------------------------------------------------------------------------


def _cheb_ref(z: np.ndarray, order: int) -> np.ndarray:
    parts = [np.ones(1)]
    for comp in range(4):
        parts.append(np.array([C.chebval(z[comp], np.eye(order + 1)[n]) for n in range(1, order + 1)]))
    return np.concatenate(parts)


@pytest.mark.parametrize("order", [1, 2, 3, 5, 8])
def test_cheb_basis_matches_numpy(order: int) -> None:
    rng = np.random.default_rng(order)
    norm = 5.0
    for _ in range(20):
        s = rng.uniform(-norm, norm, 4)
        xi = np.full(1 + 4 * order, np.nan)
        cheb_basis(s[0], s[1], s[2], s[3], norm, order, True, xi)
        np.testing.assert_allclose(xi, _cheb_ref(s / norm, order), rtol=1e-12, atol=1e-14)


def test_cheb_basis_clip_and_no_clip() -> None:
    order, norm = 3, 2.0
    s = np.array([5.0, -7.0, 1.0, -0.5])  # the first two are outside [-norm, norm]
    xi = np.zeros(1 + 4 * order)
    cheb_basis(*s, norm, order, True, xi)
    np.testing.assert_allclose(xi, _cheb_ref(np.clip(s / norm, -1, 1), order), rtol=1e-12)
    # T_n(1) = 1, T_n(-1) = (-1)^n
    np.testing.assert_allclose(xi[1:4], 1.0)
    np.testing.assert_allclose(xi[4:7], [-1.0, 1.0, -1.0])
    cheb_basis(*s, norm, order, False, xi)
    np.testing.assert_allclose(xi, _cheb_ref(s / norm, order), rtol=1e-12)
    assert xi[3] == pytest.approx(4 * 2.5**3 - 3 * 2.5)  # T_3(2.5), unclipped


# --------------------------------------------------------------------------------------------
# (e) the smooth projection (C.35)-(C.36)
# --------------------------------------------------------------------------------------------

WMIN, WMAX, EPSW = -3.0, 2.0, 0.5


@settings(max_examples=100, deadline=None)
@given(w=st.floats(WMIN, WMAX))
def test_project_identity_inside(w: float) -> None:
    assert project(w, WMIN, WMAX, EPSW) == w


@settings(max_examples=100, deadline=None)
@given(w=st.floats(-1e12, 1e12))
def test_project_bounded(w: float) -> None:
    p = project(w, WMIN, WMAX, EPSW)
    assert WMIN - EPSW <= p <= WMAX + EPSW
    if w > WMAX:
        assert WMAX <= p <= w
    if w < WMIN:
        assert w <= p <= WMIN


def test_project_nondecreasing_and_continuous() -> None:
    w = np.linspace(WMIN - 5, WMAX + 5, 20001)
    p = np.array([project(v, WMIN, WMAX, EPSW) for v in w])
    assert np.all(np.diff(p) >= 0)
    # strictly increasing near the bounds, saturating far out
    assert np.max(np.abs(np.diff(p))) <= (w[1] - w[0]) * (1 + 1e-9)
    assert project(WMAX + 1e-9, WMIN, WMAX, EPSW) == pytest.approx(WMAX, abs=1e-8)
    assert project(WMIN - 1e-9, WMIN, WMAX, EPSW) == pytest.approx(WMIN, abs=1e-8)
    assert project(1e6, WMIN, WMAX, EPSW) == pytest.approx(WMAX + EPSW)
    assert project(-1e6, WMIN, WMAX, EPSW) == pytest.approx(WMIN - EPSW)
