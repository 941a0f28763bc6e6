"""The multiple-model output filters (core/bank.py): IMM and MMAE over grid-cell UKFs.

Oracles: a bank of one model is the plain UKF of that cell, bit for bit; on the linear-Gaussian
closed loop the MMAE's probabilities are the closed form mu_j ∝ mu_j(0) prod_k N(nu_jk; 0, S_jk)
of a bank of textbook Kalman filters, and its estimate their probability-weighted mean.
"""

from __future__ import annotations

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core import sim
from mas_rukf_env.core.bank import bank_models, transition_matrix
from mas_rukf_env.core.grid import cell_matrices
from mas_rukf_env.core.layout import ADAPT_IMM, ADAPT_MMAE
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.modes import ESTIMATORS, MULTIPLE_MODEL

from .linear_model import kinematic
from .test_adaptive import _linear_cfg


@pytest.mark.parametrize("name", ["imm", "mmae"])
def test_a_bank_of_one_model_is_the_plain_ukf(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # libm sin/cos in the lanes too: the bank's scalar UKF then equals the vectorised one bit for bit
    monkeypatch.setattr(sim, "FAST_TRIG", False)
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=3.0, bank__cells=((1, 1),))
    a = mre.simulate(cfg, "fixed:1,1", seed=4)
    b = mre.simulate(cfg, name, seed=4)
    assert not a.diverged
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.nis, b.nis)
    np.testing.assert_array_equal(b.extra["model_prob"], 1.0)


@pytest.mark.parametrize("name", ["imm", "mmae"])
def test_probabilities_sum_to_one(name: str) -> None:
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=2.0)
    res = mre.simulate(cfg, name, seed=1)
    mu = res.extra["model_prob"]
    assert mu.shape == (cfg.n_periods, cfg.n_agents, 16)
    np.testing.assert_allclose(mu.sum(axis=2), 1.0, rtol=0, atol=1e-12)
    assert mu.min() >= cfg.bank.prob_floor / (1 + 16 * cfg.bank.prob_floor) - 1e-15
    assert [tuple(c) for c in res.extra["bank_cells"]][:2] == [(0, 0), (0, 1)]
    # the probabilities move: the bank does not sit at its uniform prior
    assert np.abs(mu[-1] - 1 / 16).max() > 0.1


def test_mmae_equals_the_closed_form_bank_of_kalman_filters() -> None:
    cells = ((1, 1), (1, 3), (2, 0))
    cfg = _linear_cfg(plant__horizon=0.5, bank__cells=cells, bank__prob_floor=0.0)
    streams = [make_streams(7)]
    state = sim.init(cfg, streams, adapt="mmae")
    first = state.copy()
    A = cfg.n_agents
    cp = sim.core_params(cfg)
    Q = np.broadcast_to(cp.Qnom, (1, A, 4, 4))
    R = np.broadcast_to(cp.Rnom, (1, A, 2, 2))
    choice = sim.FilterChoice(Q, R, Q, R)
    outs = []
    for _ in range(cfg.n_periods):
        state, out = sim.step(state, choice, streams, cfg, run_nominal=False, run_probe=False, record=True)
        outs.append(out)
    assert not outs[-1].diverged[0]
    u = np.concatenate([o.u[0] for o in outs])
    y = np.concatenate([o.y[0] for o in outs])
    mask = np.concatenate([o.y_mask[0] for o in outs])
    xh = np.concatenate([o.x_hat[0] for o in outs])
    F, Bu, H = kinematic(cfg.plant.dt)
    Qm, Rm = cell_matrices(cfg.grid, np.array(cells))
    for i in range(A):
        xs = [first.bank_x[0, i, m].copy() for m in range(3)]
        Ps = [first.bank_P[0, i, m].copy() for m in range(3)]
        logw = np.log(np.full(3, 1 / 3))
        for t in range(u.shape[0]):
            for m in range(3):
                xs[m] = F @ xs[m] + Bu @ u[t, i]
                Ps[m] = F @ Ps[m] @ F.T + Qm[m]
                if mask[t, i]:
                    nu = y[t, i] - H @ xs[m]
                    S = H @ Ps[m] @ H.T + Rm[m]
                    K = np.linalg.solve(S, H @ Ps[m]).T
                    xs[m] = xs[m] + K @ nu
                    Ps[m] = Ps[m] - K @ S @ K.T
                    logw[m] += -0.5 * (nu @ np.linalg.solve(S, nu) + np.log(np.linalg.det(S))) - np.log(
                        2 * np.pi
                    )
            mu = np.exp(logw - logw.max())
            mu /= mu.sum()
            np.testing.assert_allclose(xh[t, i], sum(mu[m] * xs[m] for m in range(3)), rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(state.bank_mu[0, i], mu, rtol=1e-7, atol=1e-15)
        # the small probabilities too, in log space (they are 1e-9 and below here)
        keep = mu > 1e-200
        np.testing.assert_allclose(np.log(state.bank_mu[0, i][keep]), np.log(mu[keep]), rtol=0, atol=1e-6)
        assert mu.max() > 0.9  # the likelihoods tell the models apart within 0.5 s


def test_switching_matrix_and_registry() -> None:
    np.testing.assert_allclose(transition_matrix(4, 0.97).sum(axis=1), 1.0)
    assert transition_matrix(4, 0.97)[0, 0] == 0.97
    cfg = mre.get_scenario("default/sensor-degradation", bank__cells=((0, 0), (3, 3)), bank__stay=0.9)
    cells, Q, R, pi = bank_models(cfg)
    assert cells.tolist() == [[0, 0], [3, 3]] and Q.shape == (2, 4, 4) and R.shape == (2, 2, 2)
    np.testing.assert_allclose(pi, [[0.9, 0.1], [0.1, 0.9]])
    t = ((0.5, 0.5), (0.2, 0.8))
    assert bank_models(
        mre.get_scenario("default/sensor-degradation", bank__cells=((0, 0), (3, 3)), bank__transition=t)
    )[3].tolist() == [list(r) for r in t]
    with pytest.raises(ValueError, match="rows must sum to 1"):
        mre.get_scenario("default/sensor-degradation", bank__transition=((0.5, 0.4), (0.5, 0.5)))
    with pytest.raises(ValueError, match=r"bank\.transition=2: must be 16x16"):
        mre.get_scenario("default/sensor-degradation", bank__transition=t)
    with pytest.raises(ValueError, match=r"bank\.cells"):
        mre.get_scenario("default/sensor-degradation", bank__cells=((0, 4),))
    assert MULTIPLE_MODEL.code("imm") == ADAPT_IMM and MULTIPLE_MODEL.code("mmae") == ADAPT_MMAE
    assert "imm" in ESTIMATORS and "mmae" in ESTIMATORS
    assert sim.ADAPT_MODES["imm"] == ADAPT_IMM
