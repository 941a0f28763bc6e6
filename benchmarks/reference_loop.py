"""An independent, straightforward implementation of the closed loop: numpy + FilterPy.

It re-implements, without using :mod:`mas_rukf_env.core.kernel`, what one decision-period step
of the fused kernel computes for a fixed choice of covariances: the plant (Table 1 switching
dynamics, disturbance, RK4 with the control held, process noise), the consensus-tracking
controller (Eqs. 7, 8, C.20, C.21, C.32-C.36, adaptation 27) acting on the output filters'
estimates, position measurements, and per agent up to three FilterPy
``UnscentedKalmanFilter`` objects (nominal UKF, grid UKF, output filter) with the filters'
process model. Fed the same initial state and the same standard-normal draws, it must give the
kernel's trajectories up to rounding (``tests/core/test_fastpath.py``); it is also the
"FilterPy loop" that ``bench_filterpy.py`` times against the kernel.

Covered: fault mode ``none``, no dropouts, no consensus term, position measurement, estimate
feedback, fixed (Q, R) per filter. Anything else raises ``ValueError``.

Usage (as a library)::

    res = reference_run(cfg, state, Q, R, wz, vz, n_steps)   # x, x_hat, u, nu per step
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from mas_rukf_env.config import ScenarioConfig, as_array

__all__ = ["ReferenceResult", "reference_run"]


@dataclass
class ReferenceResult:
    """Per plant step k (N steps, A agents, F filters): states after the step."""

    x: np.ndarray  # (N, A, 4) true states
    x_hat: np.ndarray  # (N, A, 4) output filter's estimates
    u: np.ndarray  # (N, A, 2) control applied during the step
    nu: np.ndarray  # (N, A, F, 2) innovations of each filter
    wall_time: float  # seconds spent in the loop


def _check(cfg: ScenarioConfig) -> None:
    bad = []
    if cfg.fault.mode != "none":
        bad.append(f"fault.mode={cfg.fault.mode!r}")
    if cfg.measurement.model != "position":
        bad.append(f"measurement.model={cfg.measurement.model!r}")
    if cfg.measurement.dropout_prob > 0 or cfg.fault.link_dropout_prob > 0:
        bad.append("dropouts")
    if cfg.filter.consensus_gain > 0:
        bad.append("filter.consensus_gain > 0")
    if cfg.controller.feedback != "estimate":
        bad.append(f"controller.feedback={cfg.controller.feedback!r}")
    if not cfg.filter.redraw_sigma:
        bad.append("filter.redraw_sigma=False (FilterPy 2.0 always re-draws)")
    if bad:
        raise ValueError("reference_run does not cover: " + ", ".join(bad))


def _gains(t: float, gains: np.ndarray, switch: np.ndarray, model: str) -> np.ndarray:
    """Table 1 row for time t: (a1, a2)."""
    if model == "kinematic":
        return np.zeros(2)
    if model == "nominal":
        return gains[0]
    row = 0 if t <= switch[0] else 1 if t <= switch[1] else 2 if t <= switch[2] else 3
    return gains[row]


def _accel(X: np.ndarray, u: np.ndarray, h: np.ndarray, g: np.ndarray, d: np.ndarray) -> np.ndarray:
    """v' = f(x, v) + u + d for states ``X (..., 4)``; f = [a1 x2 sin(pi/4 + h1 v1 / 2), a2 x1 cos(h2 v2 / 2)]."""
    f1 = g[..., 0] * X[..., 1] * np.sin(np.pi / 4 + 0.5 * h[..., 0] * X[..., 2])
    f2 = g[..., 1] * X[..., 0] * np.cos(0.5 * h[..., 1] * X[..., 3])
    return np.stack([f1, f2], axis=-1) + u + d


def _rk4(X, u, h, t, dt, cfg, model, with_d):  # type: ignore[no-untyped-def]
    """Classic RK4 of x' = v, v' = f(x, v, t) + u + d(t), u held over the step."""
    p = cfg.plant
    gains, switch = as_array(p.f_gains), as_array(p.switch_times)

    def deriv(Y, ts):  # type: ignore[no-untyped-def]
        g = _gains(ts, gains, switch, model)
        d = p.disturbance_amp * np.array(
            [math.sin(p.disturbance_freq * ts), math.cos(p.disturbance_freq * ts)]
        )
        a = _accel(Y, u, h, g, d if with_d else 0.0)
        return np.concatenate([Y[..., 2:], a], axis=-1)

    k1 = deriv(X, t)
    k2 = deriv(X + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = deriv(X + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = deriv(X + dt * k3, t + dt)
    return X + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _spow(s: np.ndarray, nu: float) -> np.ndarray:
    return np.sign(s) * np.abs(s) ** nu


def _beta(a: np.ndarray, nu: float, mu: float) -> np.ndarray:
    """beta of (C.21): sign(a)|a|^nu outside |a| <= mu, the C1 patch l1 a + l2 sign(a) a^2 inside."""
    l1 = (2.0 - nu) * mu ** (nu - 1.0)
    l2 = (nu - 1.0) * mu ** (nu - 2.0)
    return np.where(np.abs(a) > mu, _spow(a, nu), l1 * a + l2 * np.sign(a) * a * a)


def _cheb(xc: np.ndarray, norm: float, order: int, clip: bool) -> np.ndarray:
    """Chebyshev basis (C.32)-(C.33) ``(A, 1 + 4 order)``: [1, T1..TN(z1), ..., T1..TN(z4)]."""
    z = xc / norm
    if clip:
        z = np.clip(z, -1.0, 1.0)
    cols = [np.ones(len(xc))]
    for c in range(4):
        tm1, tk = np.ones(len(xc)), z[:, c]
        for _ in range(order):
            cols.append(tk)
            tm1, tk = tk, 2.0 * z[:, c] * tk - tm1
    return np.stack(cols, axis=1)


def _project(w: np.ndarray, lo: float, hi: float, eps: float) -> np.ndarray:
    """Smooth projection (C.35)-(C.36)."""
    return np.where(
        w > hi, hi + eps * np.tanh((w - hi) / eps), np.where(w < lo, lo + eps * np.tanh((w - lo) / eps), w)
    )


def _control(t: float, xc: np.ndarray, W: np.ndarray, cfg: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (7) with the lumped errors of Eqs. (10)-(11); returns (u (A, 2), new W)."""
    c = cfg.controller
    adj = as_array(cfg.graph.adjacency)
    bl = as_array(cfg.graph.leader_gains)
    lead = np.array([0.5 * math.cos(t), 0.5 * math.sin(t), -0.5 * math.sin(t), 0.5 * math.cos(t)])
    e = bl[:, None] * (xc - lead) + (adj.sum(1)[:, None] * xc - adj @ xc)  # sum_j a_ij (x_i - x_j)
    ax, av = e[:, :2], e[:, 2:]
    s = av + c.sigma1 * ax + c.sigma2 * _beta(ax, c.nu, c.mu)  # (C.20)-(C.21)
    xi = _cheb(xc, c.cnn_norm, c.cnn_order, c.cnn_clip)
    wx = np.einsum("icn,in->ic", _project(W, c.W_min, c.W_max, c.eps_w), xi)
    slope = 2.0 * c.k_u * c.k_robust / c.eps  # m k_u k / eps, Eq. (8)
    psi = c.k_robust * np.tanh(slope * s)
    u = -wx - as_array(c.K1) * s - as_array(c.K2) * _spow(s, c.nu) - psi
    W = W + cfg.plant.dt * c.delta * s[:, :, None] * xi[:, None, :]  # Eq. (27), explicit Euler
    return u, W


def reference_run(
    cfg: ScenarioConfig,
    state,  # type: ignore[no-untyped-def]
    Q: np.ndarray,
    R: np.ndarray,
    wz: np.ndarray,
    vz: np.ndarray,
    n_steps: int,
    filters: tuple[int, ...] = (2,),
) -> ReferenceResult:
    """Run ``n_steps`` plant steps from ``state`` (a batch-1 ``SimState`` at k = 0).

    ``Q (F, A, 4, 4)``, ``R (F, A, 2, 2)``: covariances of the filters listed in ``filters``
    (kernel indices: 0 nominal UKF, 1 grid UKF, 2 output filter; the output filter must be
    last, it feeds the controller). ``wz (n_steps, A, 4)``, ``vz (n_steps, A, 2)``: the
    standard-normal process and measurement draws, in the order ``sim.step`` draws them.
    """
    _check(cfg)
    if filters[-1] != 2:
        raise ValueError("filters: the output filter (2) must be last")
    p, fc = cfg.plant, cfg.filter
    A = cfg.n_agents
    dt = p.dt
    h = np.stack([as_array(p.h1), as_array(p.h2)], axis=1)
    LQ, LR = state.LQ[0], state.LR[0]  # the episode's noise factors (the same draws)
    with_d = p.filter_knows_disturbance

    def hx(xs):  # type: ignore[no-untyped-def]
        return xs[:2].copy()

    ukfs = []  # [filter][agent]
    for fi, f in enumerate(filters):
        row = []
        for i in range(A):

            def fx(xs, dt_, u=None, hi=None, t=0.0):  # type: ignore[no-untyped-def]
                return _rk4(xs, u, hi, t, dt_, cfg, p.filter_model, with_d)

            pts = MerweScaledSigmaPoints(4, alpha=fc.alpha, beta=fc.beta, kappa=fc.kappa)
            ukf = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=dt, hx=hx, fx=fx, points=pts)
            ukf.x = state.xf[0, i, f].copy()
            ukf.P = state.Pf[0, i, f].copy()
            ukf.Q = Q[fi, i].copy()
            ukf.R = R[fi, i].copy()
            row.append(ukf)
        ukfs.append(row)
    x = state.x[0].copy()
    W = state.W[0].copy()
    F = len(filters)
    out_x = np.zeros((n_steps, A, 4))
    out_xh = np.zeros((n_steps, A, 4))
    out_u = np.zeros((n_steps, A, 2))
    out_nu = np.zeros((n_steps, A, F, 2))
    t0 = time.perf_counter()
    for k in range(n_steps):
        t = k * dt
        xc = np.array([ukfs[-1][i].x for i in range(A)])  # estimates at t_k, sent without delay
        u, W = _control(t, xc, W, cfg)
        x = _rk4(x, u, h, t, dt, cfg, "true", True) + wz[k] @ LQ.T
        y = x[:, :2] + vz[k] @ LR.T
        for fi in range(F):
            for i in range(A):
                ukf = ukfs[fi][i]
                ukf.predict(u=u[i], hi=h[i], t=t)
                ukf.update(y[i])
                out_nu[k, i, fi] = ukf.y
        out_x[k] = x
        out_xh[k] = [ukfs[-1][i].x for i in range(A)]
        out_u[k] = u
    return ReferenceResult(out_x, out_xh, out_u, out_nu, time.perf_counter() - t0)
