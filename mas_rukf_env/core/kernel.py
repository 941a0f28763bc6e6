"""The fused closed-loop kernel: T plant steps of plant, controller, faults and 3 UKFs per agent.

:func:`run_period` runs once per decision period for a whole batch of scenarios, compiled by
numba, so that a period costs one Python call. Its inputs are the typed records of
:mod:`mas_rukf_env.core.layout` (the kernel contract). The helpers it calls live in one module
per stage; import them from there (this module exports only its two entry points,
:func:`run_period` and :func:`run_scenarios`, which releases the GIL: ``sim.step`` runs a large
batch as chunks of scenarios on several threads, :func:`~.threads.run_chunks`):

* :mod:`~mas_rukf_env.core.linalg`: Cholesky with the jitter fallback, the 4x4 unrolled Cholesky;
* :mod:`~mas_rukf_env.core.fasttrig`: branch-free sin/cos;
* :mod:`~mas_rukf_env.core.plant`: the plant, its staged RK4, the vectorised RK4s;
* :mod:`~mas_rukf_env.core.ukf`: unscented weights, sigma points, measurement models, the scalar
  time and measurement updates (tested against FilterPy);
* :mod:`~mas_rukf_env.core.controller`: the CNN basis and the terminal sliding mode's helpers;
* :mod:`~mas_rukf_env.core.faults`: the fault signal, delayed neighbour reads;
* :mod:`~mas_rukf_env.core.lanes`: the vectorised lane blocks of the filters;
* :mod:`~mas_rukf_env.core.adaptive`: the Sage-Husa and VB noise estimates of the output filter;
* :mod:`~mas_rukf_env.core.outputs`: the period's sums turned into the reported means.

A period step runs these stages in order (the ``# ----`` sections of :func:`run_scenarios`):
communication, controller, NEES, plant and filter time updates, process noise, consensus sums,
measurements and measurement updates, the lane-by-lane commit with the adaptive output filter's
noise update (AUKF, Sage-Husa or VB by ``SimState.adapt``, :mod:`~.adaptive`), history,
records and divergence. The controller and AUKF sections stay inline (as functions they cost
the AUKF episode 5-7 %); the communication stage's neighbour read is
:func:`~.faults.delayed_read` itself, called with indices (measured: ``docs/performance.md``,
"Why some kernel stages stay inline").

Layout (batch first, agents next): true states ``x (B, A, 4)``, filters ``xf (B, A, 3, 4)`` and
``Pf (B, A, 3, 4, 4)`` with filter index ``NOM = 0`` (nominal UKF), ``PROBE = 1`` (grid UKF),
``OUT = 2`` (the output filter whose estimate feeds the controller).

Arrays passed in are modified in place; :mod:`~.sim` copies the state first (``step`` is pure).

Inside :func:`run_period` the filters of one scenario step run as *lanes* (agent, filter) in
structure-of-arrays blocks (:func:`predict_block`, :func:`update_block`) whose loops LLVM
vectorises; the RK4 of the sigma points uses the branch-free :func:`fast_sin` /
:func:`fast_cos` (``fast_trig``), or libm, with which the kernel is bit-identical to a loop over
the scalar helpers. A lane that needs the jitter fallback, a large sin/cos argument, the
range-bearing measurement or no sigma-point redraw is redone by the scalar helpers. See
``docs/performance.md``.
"""

from __future__ import annotations

import math

import numpy as np

from ..modes import ADAPTIVE_FILTERS
from ._jit import njit
from .adaptive import ig_to_r, q_match, r_match, sage_husa_weight, vb_forget, vb_iterate, vb_prior_r
from .bank import bank_step
from .controller import beta_fast, cheb_basis, project, spow
from .fasttrig import FAST_TRIG_LIMIT
from .faults import delayed_read, fault_value
from .lanes import (
    LI_P,
    LI_U,
    LI_X,
    LI_Y,
    LO_DX,
    LO_NIS,
    LO_NU,
    LO_OKA,
    LO_OKB,
    LO_PM,
    LO_POST,
    LO_PP,
    LO_PZZ,
    LO_S,
    LO_XM,
    LO_XP,
    NB,
    NPT,
    filter_qr,
    lane_blocks,
    lane_qr,
    point_offset,
    predict_block,
    update_block,
)
from .layout import (
    ADAPT_IMM,
    ADAPT_MMAE,
    ADAPT_NONE,
    FAULT_DELAY,
    FAULT_PHASE,
    FAULT_UNCERTAINTY,
    FM_TRUE,
    NOM,
    NSIG,
    NX,
    NZ,
    OUT,
    POSITION,
    PROBE,
    ST_BOUND,
    ST_NONFINITE,
    ST_OK,
    AdaptParams,
    Draws,
    FilterCov,
    KernelOptions,
    KernelParams,
    PeriodBuffers,
    SimState,
    UKFWork,
    Unscented,
)
from .linalg import TRI_A, TRI_B, chol4
from .outputs import finish_scenario
from .plant import rk4_soa, rk4_staged, stage_inputs
from .robust import huber_r
from .ukf import hph_trace, measure_noisy, pzz_s_inv, ukf_predict_staged, ukf_update_h

__all__ = ["run_period", "run_scenarios"]

# the adaptive output filters' codes (SimState.adapt), declared in their registry entries
ADAPT_AUKF = ADAPTIVE_FILTERS.code("aukf")
ADAPT_SAGE_HUSA = ADAPTIVE_FILTERS.code("sage-husa")
ADAPT_VB = ADAPTIVE_FILTERS.code("vb-akf")


@njit(cache=True, error_model="numpy")
def run_period(
    T: int,
    params: KernelParams,
    adapt_params: AdaptParams,
    covariances: FilterCov,
    draws: Draws,
    state: SimState,
    buffers: PeriodBuffers,
    options: KernelOptions,
) -> None:
    """Advance every live scenario of the batch by T plant steps, on one thread
    (:func:`run_scenarios` over the whole batch)."""
    run_scenarios(T, params, adapt_params, covariances, draws, state, buffers, options, 0, state.x.shape[0])


@njit(cache=True, error_model="numpy", nogil=True)
def run_scenarios(
    T: int,
    params: KernelParams,
    adapt_params: AdaptParams,
    covariances: FilterCov,
    draws: Draws,
    state: SimState,
    buffers: PeriodBuffers,
    options: KernelOptions,
    b0: int,
    b1: int,
) -> None:
    """Advance the live scenarios ``b0 <= b < b1`` of the batch by T plant steps.

    The records are those of :mod:`mas_rukf_env.core.layout`: ``params`` what the config fixes
    (``adapt_params`` its Sage-Husa and VB settings), ``covariances`` the period's covariances of the grid UKF
    and the output filter, ``draws`` the period's draws, ``state`` the state (its evolving arrays
    advanced in place, ``k`` by the steps run; its per-episode constants read), ``buffers`` the outputs, ``options`` what the call runs. The outputs are as
    :class:`mas_rukf_env.core.sim.PeriodOutput` reports them (sums over the period divided by
    the measurements received or the steps run, non-finite values replaced by +-1e12):
    energy (B, A, 3) sum of nu'nu; nis (B, A, 3) mean NIS; logdet (B, A, 3) mean log det S (so
    that nis + logdet is the mean innovation NLL without 2 log 2 pi); n_meas, msgs (B, A)
    measurements and neighbour messages received; postfit, hph (B, A) output filter's mean
    post-fit residual energy and tr(H P+ H') = tr(Pzz S^-1 R); rmse, nees (B, A) its true
    position RMSE and mean NEES; steps (B,) plant steps run; rec_x, rec_xh (B, T, A, 4);
    rec_u (B, T, A, 2).

    ``fast_trig``: the RK4's sin/cos by :func:`fast_sin`/:func:`fast_cos` (within 1 ulp of libm);
    ``False``: bit-identical to a loop over the scalar helpers (:func:`rk4_staged`, ...).

    The filters run as lanes (module docstring, :func:`~.lanes.lane_blocks`), committed lane by
    lane so that a side filter that broke restarts from the output filter's previous posterior.
    """
    # the records' fields as locals (the body reads them as plain variables)
    dt, n_total, h1, h2, gains = params.dt, params.n_total, params.h1, params.h2, params.gains
    damp, dfreq, fmode, fdist, bound = params.damp, params.dfreq, params.fmode, params.fdist, params.bound
    mtype, Hm, p_meas_drop, adj, bl = params.mtype, params.Hm, params.p_meas_drop, params.adj, params.bl
    fault_mode, fprof, p_link_drop = params.fault_mode, params.fprof, params.p_link_drop
    nu_c = params.nu_c
    sigma1, sigma2, mu, K1, K2 = params.sigma1, params.sigma2, params.mu, params.K1, params.K2
    krob = params.krob
    eps, k_u, delta, order, cnorm = params.eps, params.k_u, params.delta, params.order, params.cnorm
    cclip = params.cclip
    wmin, wmax, epsw, true_fb, Wm = params.wmin, params.wmax, params.epsw, params.true_fb, params.Wm
    Wc = params.Wc
    csig, jitter, redraw, cgain = params.csig, params.jitter, params.redraw, params.cgain
    Qnom = params.Qnom
    Rnom = params.Rnom
    # the adaptive output filters' settings (their records, by config section)
    aukf, sh, vb = adapt_params.filters.aukf, adapt_params.filters.sage_husa, adapt_params.filters.vb
    a_win, a_thr, a_fmax = aukf.window, aukf.threshold, aukf.fading_max
    # scalars, not record reads, in the step loop (measured: vb-akf ran up to 40 % slower)
    vb_rho, vb_iters, vb_q_form, vb_q_weight = vb.rho, vb.iters, vb.q_form, vb.q_weight
    vb_r_floor, vb_q_floor = vb.r_floor, vb.q_floor
    sh_b, sh_q_form, sh_r_floor, sh_q_floor = sh.b, sh.q_form, sh.r_floor, sh.q_floor
    LQ, LR, fscale, dscale = state.LQ, state.LR, state.fault_scale, state.dynamics_scale
    adapt = state.adapt
    vscale, wscale, ep_switch, ep_shift = state.vscale, state.wscale, state.switch, state.time_shift
    ev_v = vscale.shape[1] > 1
    ev_w = wscale.shape[1] > 1
    Q_probe, Q_out, R_probe = covariances.Q_probe, covariances.Q_out, covariances.R_probe
    R_out = covariances.R_out
    wz, vz, mu_drop, lu_drop = draws.wz, draws.vz, draws.mu_drop, draws.lu_drop
    k, x, W, xf, Pf, hist, recv = state.k, state.x, state.W, state.xf, state.Pf, state.hist, state.recv
    Qa = state.Qa
    Ra, win, wcount, fade, ig = state.Ra, state.win, state.wcount, state.fade, state.ig
    status = state.status
    t_div, resets = state.t_div, state.resets
    bank_x, bank_P, bank_mu = state.bank_x, state.bank_P, state.bank_mu
    energy, nis, logdet, n_meas = buffers.energy, buffers.nis, buffers.logdet, buffers.n_meas
    msgs = buffers.msgs
    postfit, hph, rmse, nees = buffers.postfit, buffers.hph, buffers.rmse, buffers.nees
    steps, rec_x = buffers.steps, buffers.rec_x
    rec_xh, rec_u = buffers.rec_xh, buffers.rec_u
    run_nom, run_probe, record = options.run_nom, options.run_probe, options.record
    fast_trig = options.fast_trig
    A = x.shape[1]
    H = hist.shape[1]
    Nb = W.shape[3]
    L = np.empty((NX, NX))
    swt = np.empty(3)
    Xs = np.empty((NSIG, NX))
    Xf = np.empty((NSIG, NX))
    Z = np.empty((NSIG, NZ))
    Kg = np.empty((NX, NZ))
    nu = np.empty(NZ)
    S = np.empty((NZ, NZ))
    Pzz = np.empty((NZ, NZ))
    dxv = np.empty(NX)
    xm = np.empty(NX)  # the adaptive output filter's prior (Sage-Husa, VB)
    Pm = np.empty((NX, NX))
    post = np.empty(NZ)
    y = np.empty(NZ)
    ya = np.empty((A, NZ))
    xn = np.empty(NX)
    xi = np.empty(Nb)
    xc = np.empty((A, NX))  # what each agent's controller uses for itself
    u = np.empty((A, 2))
    delta_f = np.empty(A)
    csum = np.empty((A, NX))
    # received estimates: state only when links drop (else read afresh, state (B, 0, 0, 4))
    keep_recv = recv.shape[1] == A
    rscratch = np.empty((A, A, NX))
    ncount = np.empty(A)
    Qf = np.empty((NX, NX))
    Rf = np.empty((NZ, NZ))
    Rh = np.empty((NZ, NZ))  # the robust update's re-weighted R
    # the multiple-model filter's scratch (core/bank.py)
    Mb = bank_x.shape[2]
    mm_x = np.empty((Mb, NX))
    mm_P = np.empty((Mb, NX, NX))
    mm_c = np.empty(Mb)
    mm_ll = np.empty(Mb)
    mm_nu = np.empty((Mb, 4))
    mm_S = np.empty((Mb, 3))
    wk = UKFWork(L, Xs, Xf, Z, Kg, nu, S, Pzz, dxv, post)
    ut = Unscented(Wm, Wc, csig, jitter)
    Gp = np.empty((3, 2))
    Dp = np.empty((3, 2))
    Gf = np.empty((3, 2))
    Df = np.empty((3, 2))
    for a in range(A):
        ncount[a] = 0.0
        for j in range(A):
            ncount[a] += 1.0 if adj[a, j] > 0.0 else 0.0
    slope = 2.0 * k_u * krob / eps  # m k_u k / eps with m = 2, Eq. (8)
    bl1 = (2.0 - nu_c) * mu ** (nu_c - 1.0)
    bl2 = (nu_c - 1.0) * mu ** (nu_c - 2.0)

    # ---- filter lanes: (agent, filter) pairs in blocks of NB (see lanes.lane_blocks) -------
    lane_i, lane_f, lanes_padded, lane_in, lane_out, sig_x, sig_moved, sig_inputs, rk4_scratch = lane_blocks(
        A, run_nom, run_probe, h1, h2
    )
    nl = lane_i.shape[0]
    nblk = lanes_padded.shape[0]
    vec_update = mtype == POSITION and redraw
    # the plant's A points
    NA = ((A + 7) // 8) * 8
    PX = np.zeros((NX, NA))
    PY = np.empty((NX, NA))
    PU = np.zeros((2, NA))
    PH = np.zeros((2, NA))
    pbig = np.zeros(NA)
    for i in range(A):
        PH[0, i] = 0.5 * h1[i]
        PH[1, i] = 0.5 * h2[i]

    for b in range(b0, b1):
        for a in range(A):
            n_meas[b, a] = 0.0
            msgs[b, a] = 0.0
            postfit[b, a] = 0.0
            hph[b, a] = 0.0
            rmse[b, a] = 0.0
            nees[b, a] = 0.0
            for f in range(3):
                energy[b, a, f] = 0.0
                nis[b, a, f] = 0.0
                logdet[b, a, f] = 0.0
        steps[b] = 0
        if status[b] != ST_OK:
            finish_scenario(
                b, 0, energy, nis, logdet, n_meas, postfit, hph, rmse, nees, rec_x, rec_xh, rec_u, record
            )
            continue
        k0 = k[b]
        r00, r10, r11 = LR[b, 0, 0], LR[b, 1, 0], LR[b, 1, 1]  # L_R of scenario b
        rv = recv[b] if keep_recv else rscratch
        for l in range(nl):
            bk = l // NB
            lane_qr(
                lane_in, bk, l - bk * NB, lane_i[l], lane_f[l], b, lane_f[l] == OUT and adapt[b] != ADAPT_NONE,
                Qnom, Rnom, Qa, Ra, fade, Q_probe, Q_out, R_probe, R_out,
            )  # fmt: skip
        # the time-periodic inputs (disturbance, communication faults) are read at t + shift;
        # the switches are the episode's, shifted alike (both 0 / the config's without
        # randomization.random_times: then ts == t and swt holds plant.switch_times); once per
        # scenario and period, not per plant step
        for c_ in range(3):
            swt[c_] = ep_switch[b, c_] + ep_shift[b]
        for step in range(T):
            kk = k0 + step
            if kk >= n_total:
                break
            t = kk * dt
            ts = t + ep_shift[b]
            sc = fscale[b]
            # ---- communication: delayed, possibly dropped neighbour data -------------------
            for i in range(A):
                tau = 0.0
                if fault_mode == FAULT_DELAY:
                    tau = abs(fault_value(fprof[i, 0], fprof[i, 1], fprof[i, 2], ts)) * sc
                for j in range(A):
                    if adj[i, j] <= 0.0:
                        continue
                    if p_link_drop > 0.0:
                        jj = j if j > i else i
                        ii = i if j > i else j
                        if lu_drop[b, step, ii, jj] < p_link_drop:
                            continue
                    delayed_read(hist, b, kk, tau / dt, j, rv, i)
                    msgs[b, i] += 1.0
                if fault_mode == FAULT_UNCERTAINTY or fault_mode == FAULT_PHASE:
                    delta_f[i] = fault_value(fprof[i, 0], fprof[i, 1], fprof[i, 2], ts) * sc
                else:
                    delta_f[i] = 0.0
            # ---- controller, Eq. (7), on estimates (or true states) ---------------------------
            x0_1 = 0.5 * math.cos(t)
            x0_2 = 0.5 * math.sin(t)
            dx0_1 = -0.5 * math.sin(t)
            dx0_2 = 0.5 * math.cos(t)
            for i in range(A):
                for q in range(NX):
                    xc[i, q] = x[b, i, q] if true_fb else xf[b, i, OUT, q]
            for i in range(A):
                ax1 = bl[i] * (xc[i, 0] - x0_1)
                ax2 = bl[i] * (xc[i, 1] - x0_2)
                av1 = bl[i] * (xc[i, 2] - dx0_1)
                av2 = bl[i] * (xc[i, 3] - dx0_2)
                for j in range(A):
                    aij = adj[i, j]
                    if aij <= 0.0:
                        continue
                    if true_fb:
                        ax1 += aij * (xc[i, 0] - x[b, j, 0])
                        ax2 += aij * (xc[i, 1] - x[b, j, 1])
                        av1 += aij * (xc[i, 2] - x[b, j, 2])
                        av2 += aij * (xc[i, 3] - x[b, j, 3])
                    else:
                        ax1 += aij * (xc[i, 0] - rv[i, j, 0])
                        ax2 += aij * (xc[i, 1] - rv[i, j, 1])
                        av1 += aij * (xc[i, 2] - rv[i, j, 2])
                        av2 += aij * (xc[i, 3] - rv[i, j, 3])
                g = 1.0 + delta_f[i]  # Eq. (4)-(5): lumped errors times (1 + Delta_i)
                ax1 *= g
                ax2 *= g
                av1 *= g
                av2 *= g
                # Eq. (C.20)-(C.21)
                s1 = av1 + sigma1 * ax1 + sigma2 * beta_fast(ax1, nu_c, mu, bl1, bl2)
                s2 = av2 + sigma1 * ax2 + sigma2 * beta_fast(ax2, nu_c, mu, bl1, bl2)
                cheb_basis(xc[i, 0], xc[i, 1], xc[i, 2], xc[i, 3], cnorm, order, cclip, xi)
                wx1 = 0.0
                wx2 = 0.0
                for n in range(Nb):
                    wx1 += project(W[b, i, 0, n], wmin, wmax, epsw) * xi[n]
                    wx2 += project(W[b, i, 1, n], wmin, wmax, epsw) * xi[n]
                psi1 = krob * math.tanh(slope * s1)
                psi2 = krob * math.tanh(slope * s2)
                u[i, 0] = -wx1 - K1[0] * s1 - K2[0] * spow(s1, nu_c) - psi1
                u[i, 1] = -wx2 - K1[1] * s2 - K2[1] * spow(s2, nu_c) - psi2
                # Eq. (27), explicit Euler
                for n in range(Nb):
                    W[b, i, 0, n] += dt * delta * s1 * xi[n]
                    W[b, i, 1, n] += dt * delta * s2 * xi[n]
            # ---- NEES of the output posterior at t_k ---------------------------------------
            for i in range(A):
                ok, l00, l10, l11, l20, l21, l22, l30, l31, l32, l33 = chol4(
                    Pf[b, i, OUT, 0, 0],
                    Pf[b, i, OUT, 1, 0],
                    Pf[b, i, OUT, 1, 1],
                    Pf[b, i, OUT, 2, 0],
                    Pf[b, i, OUT, 2, 1],
                    Pf[b, i, OUT, 2, 2],
                    Pf[b, i, OUT, 3, 0],
                    Pf[b, i, OUT, 3, 1],
                    Pf[b, i, OUT, 3, 2],
                    Pf[b, i, OUT, 3, 3],
                )
                if ok:
                    e0 = x[b, i, 0] - xf[b, i, OUT, 0]
                    e1 = x[b, i, 1] - xf[b, i, OUT, 1]
                    e2 = x[b, i, 2] - xf[b, i, OUT, 2]
                    e3 = x[b, i, 3] - xf[b, i, OUT, 3]
                    z0 = e0 / l00
                    z1 = (e1 - l10 * z0) / l11
                    z2 = (e2 - l20 * z0 - l21 * z1) / l22
                    z3 = (e3 - l30 * z0 - l31 * z1 - l32 * z2) / l33
                    nees[b, i] += z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3
            # ---- plant and filter time updates, vectorised ----------------------------------
            stage_inputs(ts, dt, gains, swt, FM_TRUE, damp, dfreq, Gp, Dp)
            ds = dscale[b]
            if ds != 1.0:
                # the episode's dynamics scale: the Table-1 fault (the switching rows' deviation
                # from row 1) and the disturbance of the true plant, both times ds
                for st_ in range(3):
                    for c_ in range(2):
                        Gp[st_, c_] = gains[0, c_] + ds * (Gp[st_, c_] - gains[0, c_])
                        Dp[st_, c_] *= ds
            stage_inputs(ts, dt, gains, swt, fmode, damp if fdist else 0.0, dfreq, Gf, Df)
            for i in range(A):
                for q in range(NX):
                    PX[q, i] = x[b, i, q]
                PU[0, i] = u[i, 0]
                PU[1, i] = u[i, 1]
            rk4_soa(NA, PX, PY, PU, PH, dt, Gp, Dp, fast_trig, pbig)
            for l in range(nl):
                i = lane_i[l]
                f = lane_f[l]
                bk = l // NB
                ll = l - bk * NB
                for q in range(NX):
                    lane_in[bk, (LI_X + q) * NB + ll] = xf[b, i, f, q]
                # cholesky_jitter symmetrises P first (in place; the result is overwritten)
                for e in range(10):
                    pa = TRI_A[e]
                    pb = TRI_B[e]
                    if pa == pb:
                        lane_in[bk, (LI_P + e) * NB + ll] = Pf[b, i, f, pa, pa]
                    else:
                        lane_in[bk, (LI_P + e) * NB + ll] = 0.5 * (Pf[b, i, f, pa, pb] + Pf[b, i, f, pb, pa])
                if f == OUT and adapt[b] != ADAPT_NONE:  # adaptive Q, R (and fading) change every step
                    lane_qr(
                        lane_in,
                        bk,
                        ll,
                        i,
                        f,
                        b,
                        True,
                        Qnom,
                        Rnom,
                        Qa,
                        Ra,
                        fade,
                        Q_probe,
                        Q_out,
                        R_probe,
                        R_out,
                    )
                lane_in[bk, LI_U * NB + ll] = u[i, 0]
                lane_in[bk, (LI_U + 1) * NB + ll] = u[i, 1]
            for bk in range(nblk):
                predict_block(
                    lanes_padded[bk],
                    lane_in[bk],
                    lane_out[bk],
                    sig_x,
                    sig_moved[bk],
                    sig_inputs,
                    rk4_scratch,
                    csig,
                    Wm,
                    Wc,
                    dt,
                    Gf,
                    Df,
                    fast_trig,
                )
            # ---- plant: process noise ---------------------------------------------------------
            bad = False
            for i in range(A):
                if not pbig[i] <= FAST_TRIG_LIMIT:
                    for q in range(NX):
                        Xs[0, q] = x[b, i, q]
                    rk4_staged(Xs[0], xn, dt, u[i, 0], u[i, 1], h1[i], h2[i], Gp, Dp)
                    for q in range(NX):
                        PY[q, i] = xn[q]
                sw = wscale[b, kk, i] if ev_w else 1.0  # a process-noise burst
                for p in range(NX):
                    w = 0.0
                    for q in range(p + 1):
                        w += LQ[b, p, q] * wz[b, step, i, q]
                    x[b, i, p] = PY[p, i] + sw * w
                    if not math.isfinite(x[b, i, p]):
                        bad = True
            tn = t + dt
            # consensus sums over received neighbour estimates (x_j(k-1))
            if cgain > 0.0:
                for i in range(A):
                    for q in range(NX):
                        csum[i, q] = 0.0
                    for j in range(A):
                        if adj[i, j] > 0.0:
                            for q in range(NX):
                                csum[i, q] += rv[i, j, q]
            # ---- measurements, then the filters' measurement updates, vectorised --------------
            for i in range(A):
                sv = vscale[b, kk, i] if ev_v else 1.0  # sensor degradation, outliers
                measure_noisy(x[b, i], mtype, Hm, r00, r10, r11, vz[b, step, i, 0], vz[b, step, i, 1], sv, y)
                ya[i, 0] = y[0]
                ya[i, 1] = y[1]
            if vec_update:
                for l in range(nl):
                    bk = l // NB
                    ll = l - bk * NB
                    lane_in[bk, LI_Y * NB + ll] = ya[lane_i[l], 0]
                    lane_in[bk, (LI_Y + 1) * NB + ll] = ya[lane_i[l], 1]
                for bk in range(nblk):
                    update_block(lanes_padded[bk], lane_in[bk], lane_out[bk], sig_x, csig, Wm, Wc)
            # ---- commit lane by lane, in the scalar loop's order -------------------------------
            l = 0
            for i in range(A):
                has_y = not (p_meas_drop > 0.0 and mu_drop[b, step, i] < p_meas_drop)
                y[0] = ya[i, 0]
                y[1] = ya[i, 1]
                for f in range(3):
                    if f == NOM and not run_nom:
                        continue
                    if f == PROBE and not run_probe:
                        continue
                    use_adapt = f == OUT and adapt[b] != ADAPT_NONE
                    use_aukf = f == OUT and adapt[b] == ADAPT_AUKF
                    # Sage-Husa and VB keep the prior (x, P) for their Q; VB takes the scalar
                    # update, with its own R
                    use_new = use_adapt and not use_aukf
                    use_vb = use_new and adapt[b] == ADAPT_VB
                    # the Huber update of a non-adaptive output filter (core/robust.py)
                    use_huber = f == OUT and adapt_params.rb_c > 0.0 and adapt[b] == ADAPT_NONE
                    # the bank of an IMM / MMAE output filter (core/bank.py) replaces its update
                    use_bank = f == OUT and (adapt[b] == ADAPT_IMM or adapt[b] == ADAPT_MMAE)
                    use_new = use_new and not use_bank
                    use_vb = use_vb and not use_bank
                    fd = fade[b, i] if use_aukf else 1.0
                    vb_block = False  # VB's nu and Pzz from the lane block
                    ok = True
                    nis_v = 0.0
                    bk = l // NB
                    ll = l - bk * NB
                    if lane_out[bk, LO_OKA * NB + ll] == 0.0:
                        # the scalar time update: jitter fallback, libm sin/cos
                        filter_qr(
                            Qf,
                            Rf,
                            True,
                            i,
                            f,
                            b,
                            use_adapt,
                            Qnom,
                            Rnom,
                            Qa,
                            Ra,
                            Q_probe,
                            Q_out,
                            R_probe,
                            R_out,
                        )
                        ok = ukf_predict_staged(
                            xf[b, i, f],
                            Pf[b, i, f],
                            Qf,
                            fd,
                            dt,
                            u[i, 0],
                            u[i, 1],
                            h1[i],
                            h2[i],
                            Gf,
                            Df,
                            ut,
                            wk,
                        )
                        scalar_update = True
                    else:
                        vec_ok = vec_update and lane_out[bk, LO_OKB * NB + ll] != 0.0
                        scalar_update = use_vb or not vec_ok
                        vb_block = use_vb and vec_ok
                        if scalar_update or f == OUT:
                            filter_qr(
                                Qf,
                                Rf,
                                False,
                                i,
                                f,
                                b,
                                use_adapt,
                                Qnom,
                                Rnom,
                                Qa,
                                Ra,
                                Q_probe,
                                Q_out,
                                R_probe,
                                R_out,
                            )
                        if scalar_update or not has_y:  # else the posterior overwrites the prior
                            for q in range(NX):
                                xf[b, i, f, q] = lane_out[bk, (LO_XM + q) * NB + ll]
                            for e in range(10):
                                v = lane_out[bk, (LO_PM + e) * NB + ll]
                                Pf[b, i, f, TRI_A[e], TRI_B[e]] = v
                                Pf[b, i, f, TRI_B[e], TRI_A[e]] = v
                        if scalar_update and not redraw:
                            for s in range(NSIG):
                                for q in range(NX):
                                    Xf[s, q] = sig_moved[bk, q * NPT + point_offset(s, lanes_padded[bk]) + ll]
                    if use_vb and ok:
                        vb_forget(ig[b, i], vb_rho)
                    if ok and has_y:
                        if (use_new or use_huber) and scalar_update:  # xf, Pf hold the prior
                            for p in range(NX):
                                xm[p] = xf[b, i, f, p]
                                for q in range(NX):
                                    Pm[p, q] = Pf[b, i, f, p, q]
                        elif use_new:  # the lane block's prior
                            for q in range(NX):
                                xm[q] = lane_out[bk, (LO_XM + q) * NB + ll]
                            for e in range(10):
                                v = lane_out[bk, (LO_PM + e) * NB + ll]
                                Pm[TRI_A[e], TRI_B[e]] = v
                                Pm[TRI_B[e], TRI_A[e]] = v
                        if use_vb:
                            vb_prior_r(ig[b, i], vb_r_floor, Rf)
                        if vb_block:
                            # Sarkka-Nummenmaa iterations in measurement space on the block's nu and
                            # Pzz (they do not depend on R), then one update with the last R
                            nu[0] = lane_out[bk, LO_NU * NB + ll]
                            nu[1] = lane_out[bk, (LO_NU + 1) * NB + ll]
                            Pzz[0, 0] = lane_out[bk, LO_PZZ * NB + ll]
                            Pzz[0, 1] = lane_out[bk, (LO_PZZ + 1) * NB + ll]
                            Pzz[1, 0] = Pzz[0, 1]
                            Pzz[1, 1] = lane_out[bk, (LO_PZZ + 2) * NB + ll]
                            vb_iterate(ig[b, i], nu, Pzz, vb_iters, vb_r_floor, Rf)
                        if scalar_update:
                            ok, nis_v = ukf_update_h(
                                xf[b, i, f],
                                Pf[b, i, f],
                                Rf,
                                y,
                                mtype,
                                Hm,
                                ut,
                                redraw,
                                Xf if not redraw else Xs,
                                wk,
                            )
                            if ok and use_vb and not vb_block:
                                # the same iterations on the scalar update's nu and Pzz, then the
                                # update again with the last iteration's R
                                vb_iterate(ig[b, i], nu, Pzz, vb_iters, vb_r_floor, Rf)
                                if vb_iters > 1:
                                    for p in range(NX):
                                        xf[b, i, f, p] = xm[p]
                                        for q in range(NX):
                                            Pf[b, i, f, p, q] = Pm[p, q]
                                    ok, nis_v = ukf_update_h(
                                        xf[b, i, f], Pf[b, i, f], Rf, y, mtype, Hm, ut, redraw,
                                        Xf if not redraw else Xs, wk,
                                    )  # fmt: skip
                        else:
                            for q in range(NX):
                                xf[b, i, f, q] = lane_out[bk, (LO_XP + q) * NB + ll]
                                dxv[q] = lane_out[bk, (LO_DX + q) * NB + ll]
                            for e in range(10):
                                v = lane_out[bk, (LO_PP + e) * NB + ll]
                                Pf[b, i, f, TRI_A[e], TRI_B[e]] = v
                                Pf[b, i, f, TRI_B[e], TRI_A[e]] = v
                            nu[0] = lane_out[bk, LO_NU * NB + ll]
                            nu[1] = lane_out[bk, (LO_NU + 1) * NB + ll]
                            S[0, 0] = lane_out[bk, LO_S * NB + ll]
                            S[0, 1] = lane_out[bk, (LO_S + 1) * NB + ll]
                            S[1, 0] = lane_out[bk, (LO_S + 1) * NB + ll]
                            S[1, 1] = lane_out[bk, (LO_S + 2) * NB + ll]
                            Pzz[0, 0] = lane_out[bk, LO_PZZ * NB + ll]
                            Pzz[0, 1] = lane_out[bk, (LO_PZZ + 1) * NB + ll]
                            Pzz[1, 0] = lane_out[bk, (LO_PZZ + 1) * NB + ll]
                            Pzz[1, 1] = lane_out[bk, (LO_PZZ + 2) * NB + ll]
                            post[0] = lane_out[bk, LO_POST * NB + ll]
                            post[1] = lane_out[bk, (LO_POST + 1) * NB + ll]
                            nis_v = lane_out[bk, LO_NIS * NB + ll]
                        if (
                            ok
                            and use_huber
                            and huber_r(nu, Pzz, Rf, adapt_params.rb_c, adapt_params.rb_iters, Rh) > 0
                        ):
                            # an outlier: the update again from the prior with the re-weighted R
                            for p in range(NX):
                                if scalar_update:
                                    xf[b, i, f, p] = xm[p]
                                    for q in range(NX):
                                        Pf[b, i, f, p, q] = Pm[p, q]
                                else:
                                    xf[b, i, f, p] = lane_out[bk, (LO_XM + p) * NB + ll]
                            if not scalar_update:
                                for e in range(10):
                                    v = lane_out[bk, (LO_PM + e) * NB + ll]
                                    Pf[b, i, f, TRI_A[e], TRI_B[e]] = v
                                    Pf[b, i, f, TRI_B[e], TRI_A[e]] = v
                            ok, nis_v = ukf_update_h(
                                xf[b, i, f],
                                Pf[b, i, f],
                                Rh,
                                y,
                                mtype,
                                Hm,
                                ut,
                                redraw,
                                Xf if not redraw else Xs,
                                wk,
                            )
                            for p in range(NZ):
                                for q in range(NZ):
                                    Rf[p, q] = Rh[p, q]
                    if use_bank:
                        ok, nis_v = bank_step(
                            bank_x[b, i], bank_P[b, i], bank_mu[b, i], adapt_params.mm_Q, adapt_params.mm_R, adapt_params.mm_pi,
                            adapt_params.mm_floor, adapt[b] == ADAPT_IMM, has_y, y, u[i, 0], u[i, 1], h1[i], h2[i],
                            dt, Gf, Df, mtype, Hm, ut, redraw, wk, cgain, csum[i], ncount[i],
                            xf[b, i, f], Pf[b, i, f], Rf, mm_x, mm_P, mm_c, mm_ll, mm_nu, mm_S,
                        )  # fmt: skip
                    l += 1
                    if ok and cgain > 0.0 and not use_bank:  # the bank applies it model by model
                        # Algorithm 1 line 11: + C_k sum_j (x_j(k-1) - x^-), x^- = x+ - K nu
                        for q in range(NX):
                            xprior = xf[b, i, f, q] - dxv[q] if has_y else xf[b, i, f, q]
                            xf[b, i, f, q] += cgain * (csum[i, q] - ncount[i] * xprior)
                    fin = ok
                    for p in range(NX):
                        if not math.isfinite(xf[b, i, f, p]):
                            fin = False
                        for q in range(NX):
                            if not math.isfinite(Pf[b, i, f, p, q]):
                                fin = False
                    if not fin:
                        if f == OUT:
                            bad = True
                        else:
                            # a side filter that broke restarts from the output filter
                            resets[b, i, f] += 1
                            for p in range(NX):
                                xf[b, i, f, p] = xf[b, i, OUT, p]
                                for q in range(NX):
                                    Pf[b, i, f, p, q] = Pf[b, i, OUT, p, q]
                        continue
                    if has_y:
                        energy[b, i, f] += nu[0] * nu[0] + nu[1] * nu[1]
                        nis[b, i, f] += nis_v
                        # log det S of the innovation covariance (S is positive definite here)
                        logdet[b, i, f] += math.log(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
                        if f == OUT:
                            postfit[b, i] += post[0] * post[0] + post[1] * post[1]
                            hph[b, i] += hph_trace(Pzz, S, Rf)
                    if use_new and has_y:
                        # Sage-Husa / VB noise estimates (core/adaptive.py)
                        if use_vb:
                            ig_to_r(ig[b, i], vb_r_floor, Ra[b, i])
                            q_match(
                                Qa[b, i],
                                Pm,
                                Pf[b, i, f],
                                dxv,
                                vb_q_weight,
                                vb_q_form,
                                vb_q_floor,
                            )
                        elif adapt[b] == ADAPT_SAGE_HUSA:
                            d_k = sage_husa_weight(sh_b, wcount[b, i])
                            r_match(Ra[b, i], nu, Pzz, S, post, d_k, sh_r_floor)
                            q_match(
                                Qa[b, i],
                                Pm,
                                Pf[b, i, f],
                                dxv,
                                d_k,
                                sh_q_form,
                                sh_q_floor,
                            )
                        wcount[b, i] += 1
                    if use_aukf and has_y:
                        # windowed covariance matching (diagonal), then the fading factor
                        slot = int(wcount[b, i]) % a_win
                        win[b, i, slot, 0] = nu[0]
                        win[b, i, slot, 1] = nu[1]
                        win[b, i, slot, 2] = post[0]
                        win[b, i, slot, 3] = post[1]
                        for q in range(NX):
                            win[b, i, slot, 4 + q] = dxv[q]
                        wcount[b, i] += 1
                        nw = min(int(wcount[b, i]), a_win)
                        if nw >= a_win:
                            cn0 = 0.0
                            cn1 = 0.0
                            ce0 = 0.0
                            ce1 = 0.0
                            nis_w = 0.0
                            for s_ in range(nw):
                                cn0 += win[b, i, s_, 0] ** 2
                                cn1 += win[b, i, s_, 1] ** 2
                                ce0 += win[b, i, s_, 2] ** 2
                                ce1 += win[b, i, s_, 3] ** 2
                            cn0 /= nw
                            cn1 /= nw
                            ce0 /= nw
                            ce1 /= nw
                            # R = C_eps + Pzz S^-1 R (post-fit residual matching), diagonal
                            m00, m01, m10, m11 = pzz_s_inv(Pzz, S)
                            r0 = ce0 + m00 * Rf[0, 0] + m01 * Rf[1, 0]
                            r1 = ce1 + m10 * Rf[0, 1] + m11 * Rf[1, 1]
                            Ra[b, i, 0, 0] = max(r0, 1e-8)
                            Ra[b, i, 1, 1] = max(r1, 1e-8)
                            Ra[b, i, 0, 1] = 0.0
                            Ra[b, i, 1, 0] = 0.0
                            for q in range(NX):
                                cq = 0.0
                                for s_ in range(nw):
                                    cq += win[b, i, s_, 4 + q] ** 2
                                for p in range(NX):
                                    Qa[b, i, p, q] = 0.0
                                Qa[b, i, q, q] = max(cq / nw, 1e-12)
                            # fading factor (strong-tracking form), used when the window's
                            # innovations are too large for their predicted covariance
                            nis_w = (cn0 + cn1) / (S[0, 0] + S[1, 1]) * 2.0
                            if nis_w > a_thr * 2.0:
                                lam = (cn0 + cn1 - Ra[b, i, 0, 0] - Ra[b, i, 1, 1]) / max(
                                    Pzz[0, 0] + Pzz[1, 1], 1e-300
                                )
                                fade[b, i] = min(max(lam, 1.0), a_fmax)
                            else:
                                fade[b, i] = 1.0
                if has_y:
                    n_meas[b, i] += 1.0
                e0 = x[b, i, 0] - xf[b, i, OUT, 0]
                e1 = x[b, i, 1] - xf[b, i, OUT, 1]
                rmse[b, i] += e0 * e0 + e1 * e1
            # ---- history, records, divergence ------------------------------------------------
            slot = (kk + 1) % H
            x0n1 = 0.5 * math.cos(tn)
            x0n2 = 0.5 * math.sin(tn)
            for i in range(A):
                for q in range(NX):
                    hist[b, slot, i, q] = xf[b, i, OUT, q]
                d1 = x[b, i, 0] - x0n1
                d2 = x[b, i, 1] - x0n2
                if not (d1 * d1 + d2 * d2 <= bound * bound):
                    status[b] |= ST_BOUND
                if record:
                    for q in range(NX):
                        rec_x[b, step, i, q] = x[b, i, q]
                        rec_xh[b, step, i, q] = xf[b, i, OUT, q]
                    rec_u[b, step, i, 0] = u[i, 0]
                    rec_u[b, step, i, 1] = u[i, 1]
            if bad:
                status[b] |= ST_NONFINITE
            if status[b] != ST_OK:
                t_div[b] = tn
                break
        # steps actually run (the horizon or a divergence can end a period early)
        end = min(k0 + T, n_total)
        if status[b] != ST_OK:
            end = round(t_div[b] / dt)
        n = end - k0
        k[b] = k0 + n
        steps[b] = n
        finish_scenario(
            b, n, energy, nis, logdet, n_meas, postfit, hph, rmse, nees, rec_x, rec_xh, rec_u, record
        )
