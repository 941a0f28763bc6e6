"""A whole episode of a built-in estimator in one compiled call (the fast path of ``simulate``).

:func:`run_episode` is the period loop of :func:`mas_rukf_env.simulate._simulate_stepwise`
(one :func:`mas_rukf_env.core.sim.step` per period, the learner in numpy between them) moved
into numba: per period it sets the filters' covariances from the learner's cells, calls the same
fused kernel (:func:`mas_rukf_env.core.kernel.run_period`) with the same arguments as
``sim.step``, derives the period outputs as ``sim.step`` does, and runs the learner
(Algorithm 1, ``literal`` or ``safe`` wiring). The noise and the learner's random draws are
drawn in numpy before the call, stream by stream in the order the stepwise loop draws them
(a generator's bulk draw equals its successive draws), so both give the same episode, bit for
bit (the log-ratio reward is :func:`mas_rukf_env.core.rewards.log_ratio` in both).

The learner helpers (:func:`apply_move`, :func:`greedy_stay`, :func:`greedy_noise`,
:func:`q_update_row`) are the scalar twins of :mod:`mas_rukf_env.core.qlearning` and
:mod:`mas_rukf_env.core.grid`, tested equal to them.
"""

from __future__ import annotations

import numpy as np

from . import kernel as K
from ._jit import njit
from .rewards import REWARD_FORMS, log_ratio, nll_advantage

__all__ = [
    "MODE_FIXED",
    "MODE_LITERAL",
    "MODE_SAFE",
    "apply_move",
    "greedy_noise",
    "greedy_stay",
    "run_episode",
]

MODE_FIXED, MODE_SAFE, MODE_LITERAL = 0, 1, 2
FORM_PAPER, FORM_LOG_RATIO, FORM_NLL = (REWARD_FORMS.index(f) for f in ("paper", "log-ratio", "nll"))
_MOVES = ((1, 0), (-1, 0), (0, -1), (0, 1), (0, 0))  # grid.MOVES
_STAY = 4


@njit(cache=True)
def apply_move(c0: int, c1: int, move: int, C: int, D: int) -> tuple[int, int]:
    """:func:`mas_rukf_env.core.grid.apply_move` of one cell: a move off the grid stays put."""
    d0, d1 = _MOVES[move]
    return min(max(c0 + d0, 0), C - 1), min(max(c1 + d1, 0), D - 1)


@njit(cache=True)
def greedy_stay(row: np.ndarray) -> int:
    """``qlearning.greedy`` without rng: argmax of ``row (5,)``, ties to "stay", then the first."""
    best = row[0]
    for a in range(1, row.shape[0]):
        if row[a] > best:
            best = row[a]
    if row[_STAY] >= best:
        return _STAY
    for a in range(row.shape[0]):
        if row[a] >= best:
            return a
    return 0


@njit(cache=True)
def greedy_noise(row: np.ndarray, noise: np.ndarray) -> int:
    """``qlearning.greedy`` with rng: among the maxima of ``row``, the one with the largest noise."""
    best = row[0]
    for a in range(1, row.shape[0]):
        if row[a] > best:
            best = row[a]
    pick = 0
    top = -2.0
    for a in range(row.shape[0]):
        v = noise[a] if row[a] >= best else -1.0
        if v > top:
            top = v
            pick = a
    return pick


@njit(cache=True)
def q_update_row(
    table: np.ndarray, c0: int, c1: int, move: int, reward: float, alpha: float, gamma: float
) -> None:
    """``qlearning.q_update`` of one learner's table ``(C, D, 5)`` in place."""
    C = table.shape[0]
    D = table.shape[1]
    n0, n1 = apply_move(c0, c1, move, C, D)
    v = table[n0, n1, 0]
    for a in range(1, table.shape[2]):
        if table[n0, n1, a] > v:
            v = table[n0, n1, a]
    q = table[c0, c1, move]
    table[c0, c1, move] = q + alpha * (reward + gamma * v - q)


@njit(cache=True)
def _set_cell(Q, R, i, c0, c1, q_values, r_values, Q_shape, R_shape):  # type: ignore[no-untyped-def]
    """``grid.cell_matrices`` of one cell into agent i's ``Q (1, A, 4, 4)``, ``R (1, A, 2, 2)``."""
    q = q_values[c0]
    r = r_values[c1]
    for a in range(4):
        for b in range(4):
            Q[0, i, a, b] = q * Q_shape[a, b]
    for a in range(2):
        for b in range(2):
            R[0, i, a, b] = r * R_shape[a, b]


@njit(cache=True)
def _copy_filter(xf, Pf, dst, src):  # type: ignore[no-untyped-def]
    """``sim.sync_filter`` in place."""
    for i in range(xf.shape[1]):
        for q in range(4):
            xf[0, i, dst, q] = xf[0, i, src, q]
            for r in range(4):
                Pf[0, i, dst, q, r] = Pf[0, i, src, q, r]


@njit(cache=True)
def run_episode(
    # episode
    mode: int,
    n_periods: int,
    T: int,
    # learner
    table: np.ndarray,
    s_out: np.ndarray,
    q_values: np.ndarray,
    r_values: np.ndarray,
    Q_shape: np.ndarray,
    R_shape: np.ndarray,
    fixed_Q: np.ndarray,
    fixed_R: np.ndarray,
    probe_moves: np.ndarray,
    lit_u: np.ndarray,
    lit_rand: np.ndarray,
    lit_noise: np.ndarray,
    epsilon: float,
    alpha: float,
    gamma: float,
    reward_form: int,
    ref_filter: int,
    # kernel constants, in run_period's order
    dt: float,
    n_total: int,
    h1: np.ndarray,
    h2: np.ndarray,
    gains: np.ndarray,
    switch: np.ndarray,
    damp: float,
    dfreq: float,
    fmode: int,
    fdist: bool,
    bound: float,
    mtype: int,
    Hm: np.ndarray,
    p_meas_drop: float,
    adj: np.ndarray,
    bl: np.ndarray,
    fault_mode: int,
    fprof: np.ndarray,
    p_link_drop: float,
    nu_c: float,
    sigma1: float,
    sigma2: float,
    mu: float,
    K1: np.ndarray,
    K2: np.ndarray,
    krob: float,
    eps: float,
    k_u: float,
    delta: float,
    order: int,
    cnorm: float,
    cclip: bool,
    wmin: float,
    wmax: float,
    epsw: float,
    true_fb: bool,
    Wm: np.ndarray,
    Wc: np.ndarray,
    csig: float,
    jitter: float,
    redraw: bool,
    cgain: float,
    Qnom: np.ndarray,
    Rnom: np.ndarray,
    run_nom: bool,
    run_probe: bool,
    aukf: np.ndarray,
    a_win: int,
    a_thr: float,
    a_fmax: float,
    LQ: np.ndarray,
    LR: np.ndarray,
    fscale: np.ndarray,
    dscale: np.ndarray,
    # the episode's draws
    wz: np.ndarray,
    vz: np.ndarray,
    mu_drop: np.ndarray,
    lu_drop: np.ndarray,
    # state (batch of one, modified in place)
    k: np.ndarray,
    x: np.ndarray,
    W: np.ndarray,
    xf: np.ndarray,
    Pf: np.ndarray,
    hist: np.ndarray,
    recv: np.ndarray,
    Qa: np.ndarray,
    Ra: np.ndarray,
    win: np.ndarray,
    wcount: np.ndarray,
    fade: np.ndarray,
    status: np.ndarray,
    t_div: np.ndarray,
    resets: np.ndarray,
    # per-period results
    cells: np.ndarray,
    probe_cells: np.ndarray,
    rewards: np.ndarray,
    nis: np.ndarray,
    nll: np.ndarray,
    nees: np.ndarray,
    steps: np.ndarray,
    rec_x: np.ndarray,
    rec_xh: np.ndarray,
    rec_u: np.ndarray,
    record: bool,
    fast_trig: bool,
) -> int:
    """Run up to ``n_periods`` periods of one scenario; returns the number of periods run.

    ``mode``: :data:`MODE_FIXED` (the output filter keeps ``fixed_Q (A, 4, 4)``,
    ``fixed_R (A, 2, 2)``), :data:`MODE_SAFE` or :data:`MODE_LITERAL` (the RUKF learner of
    ``simulate``, with ``table (A, C, D, 5)`` and ``s_out (A, 2)`` updated in place).
    Draws: ``probe_moves (P, A)`` (safe); ``lit_u (P, A)``, ``lit_rand (P, A)``,
    ``lit_noise (P, A, 5)`` (literal: the policy stream's random(A), integers(0, 5, A) and
    random((A, 5)) of each period); wz ``(P, 1, T, A, 4)``, vz ``(P, 1, T, A, 2)``, mu_drop,
    lu_drop ``(P, 1, ...)`` as ``sim.step`` would draw them. Results: cells, probe_cells
    ``(P, A, 2)`` (learner modes), rewards, nis, nll (mean innovation NLL), nees ``(P, A)`` of the
    output filter, steps ``(P,)``, records
    ``(P, 1, T, A, .)`` with ``record``. The state arrays are those of a ``SimState`` of batch 1.
    """
    A = x.shape[1]
    C = q_values.shape[0]
    D = r_values.shape[0]
    Q_probe = np.zeros((1, A, 4, 4))
    Q_out = np.zeros((1, A, 4, 4))
    R_probe = np.zeros((1, A, 2, 2))
    R_out = np.zeros((1, A, 2, 2))
    energy = np.zeros((1, A, 3))
    nis_p = np.zeros((1, A, 3))
    logdet_p = np.zeros((1, A, 3))
    n_meas = np.zeros((1, A))
    msgs = np.zeros((1, A))
    post = np.zeros((1, A))
    hph = np.zeros((1, A))
    rmse = np.zeros((1, A))
    nees_p = np.zeros((1, A))
    steps_p = np.zeros(1, dtype=np.int64)
    moves = np.zeros(A, dtype=np.int64)
    probe = np.zeros((A, 2), dtype=np.int64)
    out_cell = np.zeros((A, 2), dtype=np.int64)
    if mode == MODE_FIXED:
        Q_probe[0] = fixed_Q
        Q_out[0] = fixed_Q
        R_probe[0] = fixed_R
        R_out[0] = fixed_R
    for p in range(n_periods):
        # ---- the learner's cells for this period (simulate's loop) ----------------------------
        if mode == MODE_SAFE:
            # the probe tries s + a (a uniform), the output filter keeps s this period
            for i in range(A):
                moves[i] = probe_moves[p, i]
                probe[i, 0], probe[i, 1] = apply_move(s_out[i, 0], s_out[i, 1], moves[i], C, D)
                out_cell[i, 0] = s_out[i, 0]
                out_cell[i, 1] = s_out[i, 1]
            _copy_filter(xf, Pf, K.PROBE, K.OUT)
        elif mode == MODE_LITERAL:
            # Algorithm 1 lines 7-8: explore, move; grid UKF and output filter both use s'
            for i in range(A):
                g = greedy_noise(table[i, s_out[i, 0], s_out[i, 1]], lit_noise[p, i])
                moves[i] = lit_rand[p, i] if lit_u[p, i] < epsilon else g
                probe[i, 0], probe[i, 1] = apply_move(s_out[i, 0], s_out[i, 1], moves[i], C, D)
                out_cell[i, 0] = probe[i, 0]
                out_cell[i, 1] = probe[i, 1]
        if mode != MODE_FIXED:
            for i in range(A):
                _set_cell(Q_probe, R_probe, i, probe[i, 0], probe[i, 1], q_values, r_values, Q_shape, R_shape)
                _set_cell(
                    Q_out, R_out, i, out_cell[i, 0], out_cell[i, 1], q_values, r_values, Q_shape, R_shape
                )
        # ---- sim.step ---------------------------------------------------------------------------
        K.run_period(
            T,
            k,
            dt,
            n_total,
            h1,
            h2,
            gains,
            switch,
            damp,
            dfreq,
            fmode,
            fdist,
            bound,
            mtype,
            Hm,
            p_meas_drop,
            adj,
            bl,
            fault_mode,
            fprof,
            p_link_drop,
            nu_c,
            sigma1,
            sigma2,
            mu,
            K1,
            K2,
            krob,
            eps,
            k_u,
            delta,
            order,
            cnorm,
            cclip,
            wmin,
            wmax,
            epsw,
            true_fb,
            Wm,
            Wc,
            csig,
            jitter,
            redraw,
            cgain,
            Qnom,
            Rnom,
            run_nom,
            run_probe,
            aukf,
            a_win,
            a_thr,
            a_fmax,
            LQ,
            LR,
            fscale,
            dscale,
            Q_probe,
            Q_out,
            R_probe,
            R_out,
            wz[p],
            vz[p],
            mu_drop[p],
            lu_drop[p],
            x,
            W,
            xf,
            Pf,
            hist,
            recv,
            Qa,
            Ra,
            win,
            wcount,
            fade,
            status,
            t_div,
            resets,
            energy,
            nis_p,
            logdet_p,
            n_meas,
            msgs,
            post,
            hph,
            rmse,
            nees_p,
            steps_p,
            rec_x[p],
            rec_xh[p],
            rec_u[p],
            record,
            fast_trig,
        )
        div = status[0] != K.ST_OK
        n = steps_p[0]
        steps[p] = n
        for i in range(A):
            nis[p, i] = nis_p[0, i, K.OUT]
            nll[p, i] = nis_p[0, i, K.OUT] + logdet_p[0, i, K.OUT]
            nees[p, i] = nees_p[0, i]
        # ---- the learner's update ------------------------------------------------------------
        if mode != MODE_FIXED:
            alive = not div or n > 0
            for i in range(A):
                r = 0.0
                if n_meas[0, i] > 0.0:
                    if reward_form == FORM_NLL:
                        r = nll_advantage(
                            nis_p[0, i, ref_filter] + logdet_p[0, i, ref_filter],
                            nis_p[0, i, K.PROBE] + logdet_p[0, i, K.PROBE],
                        )
                    else:
                        ref = energy[0, i, ref_filter]
                        gv = energy[0, i, K.PROBE]
                        if reward_form == FORM_LOG_RATIO:
                            r = log_ratio(ref, gv)
                        else:
                            r = ref - gv
                rewards[p, i] = r
                if alive:
                    q_update_row(table[i], s_out[i, 0], s_out[i, 1], moves[i], r, alpha, gamma)
                cells[p, i, 0] = out_cell[i, 0]
                cells[p, i, 1] = out_cell[i, 1]
                probe_cells[p, i, 0] = probe[i, 0]
                probe_cells[p, i, 1] = probe[i, 1]
            if mode == MODE_LITERAL:
                for i in range(A):
                    s_out[i, 0] = probe[i, 0]
                    s_out[i, 1] = probe[i, 1]
                _copy_filter(xf, Pf, K.PROBE, K.NOM)  # line 20
            else:
                for i in range(A):
                    a = greedy_stay(table[i, s_out[i, 0], s_out[i, 1]])
                    s_out[i, 0], s_out[i, 1] = apply_move(s_out[i, 0], s_out[i, 1], a, C, D)
        if div:
            return p + 1
    return n_periods
