"""The innovation likelihood terms of the kernel (log det S, NIS, NLL) against independent oracles.

* Closed form: with the kinematic filter model (f = 0) and position measurement every filter of
  the kernel is a linear Kalman filter (the UKF is exact on linear maps), so a textbook KF in
  numpy, run on the recorded controls and measurements from the same (x, P), must give the same
  per-period mean log det S and NLL.
* FilterPy: its UKF's ``log_likelihood`` is log N(nu; 0, S) = -(m log 2 pi + log det S + NIS) / 2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.layout import NOM, OUT, POSITION, PROBE, Unscented, ukf_work
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.core.ukf import ukf_update, ut_weights

from .linear_model import kinematic


def _linear_cfg(**overrides):
    return mre.get_scenario(
        "default/uncertain-dynamics",
        plant__filter_model="kinematic",
        plant__filter_knows_disturbance=False,
        filter__consensus_gain=0.0,
        **overrides,
    )


def _kf_period(x, P, Q, R, u, y, mask, dt):
    """Linear KF over one period: x+ = F x + B u, y = [I 0] x; returns (mean log det S, mean NLL)."""
    F, Bu, H = kinematic(dt)
    ld, nll, n = 0.0, 0.0, 0
    for k in range(u.shape[0]):
        x = F @ x + Bu @ u[k]
        P = F @ P @ F.T + Q
        if not mask[k]:
            continue
        S = H @ P @ H.T + R
        nu = y[k] - H @ x
        sign, logdet = np.linalg.slogdet(S)
        assert sign > 0
        maha = float(nu @ np.linalg.solve(S, nu))
        ld += logdet
        nll += logdet + maha
        n += 1
        Kg = np.linalg.solve(S, H @ P).T
        x = x + Kg @ nu
        P = P - Kg @ S @ Kg.T
    return ld / max(n, 1), nll / max(n, 1), n


@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_kernel_likelihood_equals_linear_kalman_filter(dropout: float) -> None:
    cfg = _linear_cfg(measurement__dropout_prob=dropout)
    streams = [make_streams(5)]
    state = sim.init(cfg, streams)
    A = cfg.n_agents
    out_cells = np.broadcast_to(np.array([1, 2]), (1, A, 2))
    probe_cells = np.broadcast_to(np.array([3, 0]), (1, A, 2))
    Qo, Ro = G.cell_matrices(cfg.grid, out_cells)
    Qp, Rp = G.cell_matrices(cfg.grid, probe_cells)
    choice = sim.FilterChoice(Qo, Ro, Qp, Rp)
    dt = cfg.plant.dt
    for _ in range(4):
        before = state.copy()
        state, out = sim.step(state, choice, streams, cfg, record=True)
        assert out.y is not None and out.u is not None and out.y_mask is not None
        for i in range(A):
            for f, Qf, Rf in ((OUT, Qo, Ro), (PROBE, Qp, Rp)):
                ld, nll, n = _kf_period(
                    before.xf[0, i, f], before.Pf[0, i, f], Qf[0, i], Rf[0, i],
                    out.u[0, :, i], out.y[0, :, i], out.y_mask[0, :, i], dt,
                )  # fmt: skip
                assert n == out.n_meas[0, i]
                np.testing.assert_allclose(out.logdet[0, i, f], ld, rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(out.nll[0, i, f], nll, rtol=1e-9, atol=1e-9)
        # the NLL is what it says: NIS + log det S, and the skipped-measurement convention holds
        np.testing.assert_array_equal(out.nll, out.nis + out.logdet)


def test_likelihood_terms_reach_every_front_end() -> None:
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
    res = mre.simulate(cfg, "fixed:2,1", seed=3)
    assert res.nll.shape == res.nis.shape and np.all(np.isfinite(res.nll))
    env = mre.parallel_env(scenario=cfg, action_mode="cell", reward_mode="nll")
    obs, infos = env.reset(seed=3)
    rewards, nlls = [], []
    while env.agents:
        obs, rew, _, _, infos = env.step({a: 2 * 4 + 1 for a in env.agents})
        rewards.append(rew["agent_0"])
        nlls.append(infos["agent_0"]["nll"])
        assert infos["agent_0"]["nll"] == pytest.approx(
            infos["agent_0"]["nis"] + infos["agent_0"]["logdet_s"]
        )
        assert obs["agent_0"][12] == pytest.approx(infos["agent_0"]["logdet_s"], rel=1e-6)
    # the env's nll reward is minus the output filter's NLL, and the env runs simulate's episode
    np.testing.assert_allclose(rewards, -np.array(nlls))
    np.testing.assert_allclose(nlls, res.nll[:, 0], rtol=1e-12)


def test_ukf_update_s_gives_filterpy_log_likelihood() -> None:
    filterpy = pytest.importorskip("filterpy")
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    assert filterpy.__version__.startswith("2.")
    rng = np.random.default_rng(0)
    Wm, Wc, c = ut_weights(4, 1.0, 2.0, 1.0)
    pts = MerweScaledSigmaPoints(4, alpha=1.0, beta=2.0, kappa=1.0)
    ukf = UnscentedKalmanFilter(4, 2, 0.01, hx=lambda x: x[:2], fx=lambda x, dt: x, points=pts)
    for _ in range(20):
        x = rng.normal(size=4)
        A_ = rng.normal(size=(4, 4))
        P = A_ @ A_.T + 0.1 * np.eye(4)
        R = np.diag(rng.uniform(0.01, 1.0, size=2))
        y = x[:2] + rng.normal(size=2)
        ukf.x, ukf.P, ukf.R = x.copy(), P.copy(), R.copy()
        ukf.sigmas_f = pts.sigma_points(ukf.x, ukf.P)
        ukf.update(y)
        xk, Pk = x.copy(), P.copy()
        wk = ukf_work()
        S = wk.S
        ok, nis = ukf_update(xk, Pk, R, y, POSITION, Unscented(Wm, Wc, c, 1e-9), True, wk.X, wk)
        assert ok
        ld = math.log(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
        np.testing.assert_allclose(
            -0.5 * (2 * math.log(2 * math.pi) + ld + nis), ukf.log_likelihood, rtol=1e-10
        )


def test_nominal_filter_terms_are_reported_and_zero_when_skipped() -> None:
    cfg = mre.get_scenario("default/uncertain-dynamics")
    streams = [make_streams(1)]
    state = sim.init(cfg, streams)
    A = cfg.n_agents
    cells = np.broadcast_to(np.array([2, 1]), (1, A, 2))
    Q, R = G.cell_matrices(cfg.grid, cells)
    _, out = sim.step(state, sim.FilterChoice(Q, R, Q, R), streams, cfg, run_nominal=False, run_probe=False)
    assert np.all(out.logdet[..., [NOM, PROBE]] == 0.0) and np.all(out.logdet[..., OUT] != 0.0)
    _, out = sim.step(state, sim.FilterChoice(Q, R, Q, R), streams, cfg)
    # same cell for probe and output filter, same start: same likelihood
    np.testing.assert_allclose(out.nll[..., PROBE], out.nll[..., OUT], rtol=1e-12)
    assert np.all(out.logdet[..., NOM] != 0.0)
