"""The Sage-Husa and VB adaptive output filters (``core/adaptive.py``, ``docs/adaptive.md``).

* Oracle: on a linear-Gaussian closed loop (the true plant with f = 0 and no disturbance, the
  kinematic filter model, position measurements) the output filter is a linear Kalman filter,
  so an independent numpy implementation of the same equations -- the literal Sarkka-Nummenmaa
  iterations with full KF updates, not the kernel's measurement-space shortcut -- run on the
  recorded controls and measurements from the same (x, P) gives the same estimates, step by step.
* Behaviour: on that system each filter's R estimate converges to the true R; with Q adapted
  too, within 25 %; with the true Q given, within 10 %.
* The helpers' safeguards keep R and Q positive definite; the AUKF is untouched by the new modes.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core import adaptive as AD
from mas_rukf_env.core import sim
from mas_rukf_env.core.kernel import ADAPT_AUKF, ADAPT_SAGE_HUSA, ADAPT_VB
from mas_rukf_env.core.layout import (
    ADAPT_NONE,
    OUT,
    Q_FORM_FULL,
    Q_FORM_GAIN,
)
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.resolver import resolve
from mas_rukf_env.simulate import simulate

from .linear_model import kinematic


def _linear_cfg(**overrides):
    """The closed loop made linear-Gaussian: f = 0, no disturbance, a kinematic filter model."""
    return mre.get_scenario(
        "default/uncertain-dynamics",
        plant__filter_model="kinematic",
        plant__filter_knows_disturbance=False,
        plant__f_gains=((0.0, 0.0),) * 4,
        plant__disturbance_amp=0.0,
        filter__consensus_gain=0.0,
        **overrides,
    )


def _run(cfg, est: str, seed: int, record: bool = True):
    """The output filter of ``est`` period by period: (initial state, outputs, states after each)."""
    streams = [make_streams(seed)]
    state = sim.init(cfg, streams, adapt=est)
    A = cfg.n_agents
    cp = sim.core_params(cfg)
    Q = np.broadcast_to(cp.Qnom, (1, A, 4, 4))
    R = np.broadcast_to(cp.Rnom, (1, A, 2, 2))
    choice = sim.FilterChoice(Q, R, Q, R)
    first = state.copy()
    outs, states = [], []
    for _ in range(cfg.n_periods):
        state, out = sim.step(state, choice, streams, cfg, run_nominal=False, run_probe=False, record=record)
        outs.append(out)
        states.append(state)
        if out.diverged[0]:
            break
    return first, outs, states


# --------------------------------------------------------------------------------------------
# the numpy reference
# --------------------------------------------------------------------------------------------


def _pd(M: np.ndarray, floor: float) -> bool:
    if np.any(np.diag(M) < floor):
        return False
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return False
    return True


def _q_ref(Q, Pm, Pp, dx, w, form, floor):
    if form == "none":
        return Q
    if form == "full":
        C = (1 - w) * Q + w * (np.outer(dx, dx) + Pp - Pm + Q)
        if not _pd(C, floor):
            C = Q.copy()  # the step's evidence is dropped
    else:
        C = (1 - w) * Q + w * np.outer(dx, dx)
    C = 0.5 * (C + C.T)
    np.fill_diagonal(C, np.maximum(np.diag(C), floor))
    return C


def _reference(x, P, Q, R, u, y, mask, dt, est, cfg):
    """A linear KF with the Sage-Husa or VB noise estimates; per step x, final (Q, R, alpha, beta)."""
    F, Bu, H = kinematic(dt)
    sh, vb = cfg.sage_husa, cfg.vb
    alpha = np.full(2, vb.alpha0)
    beta = alpha * np.diag(R)
    k = 0
    xs = []
    for t in range(u.shape[0]):
        x = F @ x + Bu @ u[t]
        P = F @ P @ F.T + Q
        if est == "vb-akf":
            alpha, beta = vb.rho * alpha, vb.rho * beta
        if mask[t]:
            xm, Pm = x.copy(), P.copy()
            nu = y[t] - H @ xm
            Pzz = H @ Pm @ H.T
            if est == "vb-akf":
                # Sarkka & Nummenmaa (2009), Algorithm 1, with the full KF update per iteration
                alpha = alpha + 0.5
                bprior, b = beta.copy(), beta.copy()
                for _ in range(vb.iterations):
                    Rh = np.diag(np.maximum(b / alpha, vb.r_floor))
                    S = Pzz + Rh
                    K = np.linalg.solve(S, H @ Pm).T
                    x = xm + K @ nu
                    P = Pm - K @ S @ K.T
                    e = y[t] - H @ x
                    b = bprior + 0.5 * (e**2 + np.diag(H @ P @ H.T))
                beta = b
                R = np.diag(np.maximum(beta / alpha, vb.r_floor))
                Q = _q_ref(Q, Pm, P, x - xm, 1 - vb.rho_q, vb.q_form, vb.q_floor)
            else:
                S = Pzz + R
                K = np.linalg.solve(S, H @ Pm).T
                x = xm + K @ nu
                P = Pm - K @ S @ K.T
                post = y[t] - H @ x
                d = (1 - sh.b) / (1 - sh.b ** (k + 1))
                C = (1 - d) * R + d * (np.outer(nu, nu) - Pzz)
                C = 0.5 * (C + C.T)
                f = sh.r_floor
                if not (C[0, 0] >= f and C[1, 1] >= f and np.linalg.det(C) > f * f):
                    M = Pzz @ np.linalg.solve(S, R)  # H P+ H'
                    C = (1 - d) * R + d * (np.outer(post, post) + 0.5 * (M + M.T))
                    C[0, 0], C[1, 1] = max(C[0, 0], f), max(C[1, 1], f)
                    lim = 0.999999 * np.sqrt(C[0, 0] * C[1, 1])
                    C[0, 1] = C[1, 0] = np.clip(C[0, 1], -lim, lim)
                Q = _q_ref(Q, Pm, P, x - xm, d, sh.q_form, sh.q_floor)
                R = C
                k += 1
        xs.append(x.copy())
    return np.array(xs), Q, R, alpha, beta


@pytest.mark.parametrize(
    ("est", "overrides"),
    [
        ("sage-husa", {}),
        ("sage-husa", {"measurement__dropout_prob": 0.3, "sage_husa__b": 0.9}),
        ("vb-akf", {}),
        ("vb-akf", {"vb__iterations": 1, "vb__q_form": "gain", "measurement__dropout_prob": 0.3}),
        ("vb-akf", {"vb__iterations": 6, "vb__rho": 1.0, "vb__alpha0": 3.0}),
        # the "linear" model with H = [I 0] takes the kernel's scalar update path
        ("sage-husa", {"measurement__model": "linear"}),
        ("vb-akf", {"measurement__model": "linear"}),
    ],
)
def test_compiled_adaptive_filter_equals_numpy_reference(est: str, overrides: dict) -> None:
    cfg = _linear_cfg(plant__horizon=3.0, **overrides)
    first, outs, states = _run(cfg, est, seed=4)
    assert not outs[-1].diverged[0]
    cp = sim.core_params(cfg)
    u = np.concatenate([o.u[0] for o in outs])
    y = np.concatenate([o.y[0] for o in outs])
    mask = np.concatenate([o.y_mask[0] for o in outs])
    xh = np.concatenate([o.x_hat[0] for o in outs])
    last = states[-1]
    for i in range(cfg.n_agents):
        xs, Q, R, alpha, beta = _reference(
            first.xf[0, i, OUT], first.Pf[0, i, OUT], cp.Qnom, cp.Rnom,
            u[:, i], y[:, i], mask[:, i], cfg.plant.dt, est, cfg,
        )  # fmt: skip
        np.testing.assert_allclose(xh[:, i], xs, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(last.Ra[0, i], R, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(last.Qa[0, i], Q, rtol=1e-8, atol=1e-16)
        if est == "vb-akf":
            np.testing.assert_allclose(last.ig[0, i, 0], alpha, rtol=1e-12)
            np.testing.assert_allclose(last.ig[0, i, 1], beta, rtol=1e-8, atol=1e-14)
        # the estimates moved off the nominal ones
        assert not np.allclose(R, cp.Rnom)


@pytest.mark.parametrize("est", ["sage-husa", "vb-akf"])
@pytest.mark.parametrize("adapt_q", [True, False])
def test_r_estimate_converges_to_true_r(est: str, adapt_q: bool) -> None:
    R_true = np.diag([1e-2, 2.5e-2])
    if adapt_q:  # Q adapted too, from the nominal 0.1 Q_true; R within 25 %
        ov: dict = {}
        tol = 0.25
    else:  # the true Q given and kept; R within 10 %
        sec = "sage_husa" if est == "sage-husa" else "vb"
        ov = {
            "filter__Q_nominal": mre.get_scenario("default/uncertain-dynamics").plant.Q_true,
            f"{sec}__q_form": "none",
        }
        tol = 0.10
    cfg = _linear_cfg(plant__horizon=30.0, measurement__R_true=R_true, **ov)
    _, outs, states = _run(cfg, est, seed=2, record=False)
    assert not outs[-1].diverged[0]
    late = np.array([s.Ra[0] for s in states[len(states) // 3 :]])  # (periods, A, 2, 2), 10-30 s
    r_hat = np.diagonal(late, axis1=-2, axis2=-1).mean(axis=(0, 1))
    np.testing.assert_allclose(r_hat, np.diag(R_true), rtol=tol)
    # and the nominal filter's R (1 m^2, 40-100x too large) is far outside that
    assert np.all(np.abs(np.diag(sim.core_params(cfg).Rnom) / np.diag(R_true) - 1) > 10 * tol)
    Q = states[-1].Qa[0]
    assert np.all(np.linalg.eigvalsh(Q) > 0) and np.all(np.isfinite(Q))


# --------------------------------------------------------------------------------------------
# the helpers and their safeguards
# --------------------------------------------------------------------------------------------


def test_sage_husa_weights() -> None:
    b = 0.9
    d = [AD.sage_husa_weight(b, k) for k in range(200)]
    assert d[0] == 1.0
    np.testing.assert_allclose(d[1], 1 / (1 + b))
    assert all(d1 < d0 for d0, d1 in zip(d, d[1:]))
    np.testing.assert_allclose(d[-1], 1 - b, rtol=1e-8)
    # the recursion with d_k is the normalised fading-memory mean of the evidence
    rng = np.random.default_rng(0)
    e = rng.normal(size=50)
    m = 0.0
    for k, v in enumerate(e):
        dk = AD.sage_husa_weight(b, k)
        m = (1 - dk) * m + dk * v
    w = b ** np.arange(49, -1, -1)
    np.testing.assert_allclose(m, (w * e).sum() / w.sum(), rtol=1e-12)


def test_r_match_keeps_r_positive_definite() -> None:
    rng = np.random.default_rng(1)
    n_fallback = 0
    for _ in range(500):
        R = np.diag(10.0 ** rng.uniform(-4, 0, size=2))
        G = rng.normal(size=(2, 2))
        Pzz = G @ G.T * 10.0 ** rng.uniform(-4, 1)
        S = Pzz + R
        nu = rng.normal(size=2) * 10.0 ** rng.uniform(-3, 0)
        post = R @ np.linalg.solve(S, nu)
        kept = AD.r_match(R, nu, Pzz, S, post, float(rng.uniform(0.01, 1.0)), 1e-8)
        n_fallback += not kept
        assert R[0, 1] == R[1, 0] and np.all(np.linalg.eigvalsh(R) > 0)
        assert R[0, 0] >= 1e-8 and R[1, 1] >= 1e-8
    assert 50 < n_fallback < 500  # both branches were taken


def test_q_match_forms_and_fallback() -> None:
    rng = np.random.default_rng(2)
    Q = np.diag([1e-6, 1e-6, 1e-4, 1e-4])
    G = rng.normal(size=(4, 4))
    Pm = G @ G.T * 1e-3 + Q
    dx = rng.normal(size=4) * 1e-3
    # a posterior far below the prior: the full form is indefinite, Q stays
    Pp = 0.01 * Pm
    Q1 = Q.copy()
    assert not AD.q_match(Q1, Pm, Pp, dx, 0.5, Q_FORM_FULL, 1e-12)
    np.testing.assert_array_equal(Q1, Q)
    # a small correction: the full form holds and equals its formula
    Pp = Pm - 1e-9 * np.eye(4)
    Q2 = Q.copy()
    assert AD.q_match(Q2, Pm, Pp, dx, 0.5, Q_FORM_FULL, 1e-12)
    np.testing.assert_allclose(Q2, 0.5 * Q + 0.5 * (np.outer(dx, dx) + Pp - Pm + Q), rtol=1e-12)
    Q3 = Q.copy()
    AD.q_match(Q3, Pm, Pp, dx, 0.25, Q_FORM_GAIN, 1e-12)
    np.testing.assert_allclose(Q3, 0.75 * Q + 0.25 * np.outer(dx, dx), rtol=1e-12)


def test_vb_iterate_one_iteration_gives_the_prior_r() -> None:
    ig = np.array([[2.0, 3.0], [0.02, 0.09]])
    R0 = np.empty((2, 2))
    AD.vb_prior_r(ig, 1e-8, R0)
    R1 = np.empty((2, 2))
    ig1 = ig.copy()
    AD.vb_iterate(ig1, np.array([0.1, -0.2]), np.array([[0.01, 0.002], [0.002, 0.03]]), 1, 1e-8, R1)
    np.testing.assert_array_equal(R0, R1)
    np.testing.assert_array_equal(ig1[0], ig[0] + 0.5)
    assert np.all(ig1[1] > ig[1])


# --------------------------------------------------------------------------------------------
# wiring
# --------------------------------------------------------------------------------------------


def test_modes_and_names() -> None:
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
    for name, code in (("aukf", ADAPT_AUKF), ("sage-husa", ADAPT_SAGE_HUSA), ("vb-akf", ADAPT_VB)):
        assert (resolve(name, cfg).kind, resolve(name, cfg).cell) == (name, None)
        assert sim.init(cfg, [make_streams(0)], adapt=name).adapt[0] == code
    assert sim.init(cfg, [make_streams(0)]).adapt[0] == ADAPT_NONE
    assert sim.init(cfg, [make_streams(0)], aukf=True).adapt[0] == ADAPT_AUKF
    with pytest.raises(ValueError, match="adapt="):
        sim.init(cfg, [make_streams(0)], adapt=7)
    with pytest.raises(ValueError, match=re.escape("SageHusaConfig.b=1.0")):
        mre.get_scenario("default/uncertain-dynamics", sage_husa__b=1.0)
    with pytest.raises(ValueError, match=re.escape("VBConfig.iterations=0")):
        mre.get_scenario("default/uncertain-dynamics", vb__iterations=0)
    with pytest.raises(ValueError, match=re.escape("VBConfig.q_form='x'")):
        mre.get_scenario("default/uncertain-dynamics", vb__q_form="x")
    # the three adaptive filters differ, and their settings reach the kernel
    runs = {e: simulate(cfg, e, seed=1) for e in ("aukf", "sage-husa", "vb-akf")}
    assert not np.allclose(runs["sage-husa"].x_hat, runs["vb-akf"].x_hat)
    b2 = simulate(mre.get_scenario(cfg, sage_husa__b=0.9), "sage-husa", seed=1)
    assert not np.array_equal(b2.x_hat, runs["sage-husa"].x_hat)
    v2 = simulate(mre.get_scenario(cfg, vb__iterations=1), "vb-akf", seed=1)
    assert not np.array_equal(v2.x_hat, runs["vb-akf"].x_hat)
    # the new settings do not touch the AUKF
    a2 = simulate(mre.get_scenario(cfg, sage_husa__b=0.9, vb__rho=0.5), "aukf", seed=1)
    np.testing.assert_array_equal(a2.x_hat, runs["aukf"].x_hat)
