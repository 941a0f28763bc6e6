"""A whole episode of a built-in estimator in one compiled call (the fast path of ``simulate``).

:func:`run_episode` is the period loop of the tests' stepwise episode (``tests/core/stepwise.py``:
one :func:`mas_rukf_env.core.sim.step` per period, the learner in numpy between them), moved
into numba: per period it sets the filters' covariances from the learner's cells, calls the same
fused kernel (:func:`mas_rukf_env.core.kernel.run_period`) with the same arguments as
``sim.step``, derives the period outputs as ``sim.step`` does, and runs the learner
(Algorithm 1, ``literal`` or ``safe`` wiring). The noise and the learner's random draws are
drawn in numpy before the call, stream by stream in the order the stepwise loop draws them
(a generator's bulk draw equals its successive draws), so both give the same episode, bit for
bit (the log-ratio reward is :func:`mas_rukf_env.core.rewards.log_ratio` in both).

The learner's rules are the compiled ones of :mod:`mas_rukf_env.core.grid`
(:func:`~.grid.move_cell`) and :mod:`mas_rukf_env.core.qlearning` (:func:`~.qlearning.greedy_stay`,
:func:`~.qlearning.greedy_noise`, :func:`~.qlearning.q_update_row`): the same functions their
array APIs run for the stepwise loop.
"""

from __future__ import annotations

import numpy as np

from . import kernel as K
from ._jit import njit
from .grid import move_cell, neighbour_move
from .layout import (
    NOM,
    OUT,
    PROBE,
    ST_OK,
    AdaptParams,
    Draws,
    EpisodeResults,
    FilterCov,
    KernelOptions,
    KernelParams,
    LearnerArgs,
    PeriodBuffers,
    SimState,
)
from .qlearning import greedy_noise, greedy_stay, q_update_row
from .rewards import REWARD_FORMS, log_ratio, nll_advantage
from .ukf import copy_filter

__all__ = [
    "MODE_FIXED",
    "MODE_LITERAL",
    "MODE_SAFE",
    "run_episode",
]

MODE_FIXED, MODE_SAFE, MODE_LITERAL = 0, 1, 2
FORM_PAPER, FORM_LOG_RATIO, FORM_NLL = (REWARD_FORMS.index(f) for f in ("paper", "log-ratio", "nll"))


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


@njit(cache=True, nogil=True)
def run_episode(
    n_periods: int,
    T: int,
    lrn: LearnerArgs,
    prm: KernelParams,
    adp: AdaptParams,
    drw: Draws,
    kst: SimState,
    res: EpisodeResults,
    opt: KernelOptions,
) -> int:
    """Run up to ``n_periods`` periods of one scenario; returns the number of periods run.

    ``lrn.mode``: :data:`MODE_FIXED` (the output filter keeps ``lrn.fixed_Q (A, 4, 4)``,
    ``lrn.fixed_R (A, 2, 2)``), :data:`MODE_SAFE` or :data:`MODE_LITERAL` (the RUKF learner of
    ``simulate``, with ``lrn.table (A, C, D, 5)`` and ``lrn.s_out (A, 2)`` updated in place).
    Learner draws: ``probe_moves (P, A)`` or ``probe_u (P, A)`` (safe); ``lit_u (P, A)``, ``lit_rand (P, A)``,
    ``lit_noise (P, A, 5)`` (literal: the policy stream's random(A), integers(0, 5, A) and
    random((A, 5)) of each period). ``drw``: wz ``(P, 1, T, A, 4)``, vz ``(P, 1, T, A, 2)``,
    mu_drop, lu_drop ``(P, 1, ...)`` as ``sim.step`` would draw them. ``res``: cells,
    probe_cells ``(P, A, 2)`` (learner modes), rewards, nis, nll (mean innovation NLL), nees
    ``(P, A)`` of the output filter, steps ``(P,)``, records ``(P, 1, T, A, .)`` with
    ``opt.record``. ``prm``, ``adp``, ``kst`` and ``opt`` are :func:`K.run_period`'s, for a
    ``SimState`` of batch 1 (``kst`` modified in place).
    """
    mode = lrn.mode
    table = lrn.table
    s_out = lrn.s_out
    q_values = lrn.q_values
    r_values = lrn.r_values
    Q_shape = lrn.Q_shape
    R_shape = lrn.R_shape
    fixed_Q = lrn.fixed_Q
    fixed_R = lrn.fixed_R
    probe_moves = lrn.probe_moves
    probe_neighbour = lrn.probe_neighbour
    probe_u = lrn.probe_u
    lit_u = lrn.lit_u
    lit_rand = lrn.lit_rand
    lit_noise = lrn.lit_noise
    epsilon = lrn.epsilon
    alpha = lrn.alpha
    gamma = lrn.gamma
    reward_form = lrn.reward_form
    ref_filter = lrn.ref_filter
    x = kst.x
    xf = kst.xf
    Pf = kst.Pf
    status = kst.status
    cells = res.cells
    probe_cells = res.probe_cells
    rewards = res.rewards
    nis = res.nis
    nll = res.nll
    nees = res.nees
    steps = res.steps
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
    cov = FilterCov(Q_probe, Q_out, R_probe, R_out)
    if mode == MODE_FIXED:
        Q_probe[0] = fixed_Q
        Q_out[0] = fixed_Q
        R_probe[0] = fixed_R
        R_out[0] = fixed_R
    one = kst.x.shape[0]  # the one scenario (an int64, not the literal 1)
    row0 = np.zeros(1, dtype=np.int64)  # its index, for copy_filter
    for p in range(n_periods):
        # ---- the learner's cells for this period (simulate's loop) ----------------------------
        if mode == MODE_SAFE:
            # the probe tries s + a (a uniform), the output filter keeps s this period
            for i in range(A):
                if probe_neighbour:
                    moves[i] = neighbour_move(s_out[i, 0], s_out[i, 1], probe_u[p, i], C, D)
                else:
                    moves[i] = probe_moves[p, i]
                probe[i, 0], probe[i, 1] = move_cell(s_out[i, 0], s_out[i, 1], moves[i], C, D)
                out_cell[i, 0] = s_out[i, 0]
                out_cell[i, 1] = s_out[i, 1]
            copy_filter(xf, Pf, row0, PROBE, OUT)
        elif mode == MODE_LITERAL:
            # Algorithm 1 lines 7-8: explore, move; grid UKF and output filter both use s'
            for i in range(A):
                g = greedy_noise(table[i, s_out[i, 0], s_out[i, 1]], lit_noise[p, i])
                moves[i] = lit_rand[p, i] if lit_u[p, i] < epsilon else g
                probe[i, 0], probe[i, 1] = move_cell(s_out[i, 0], s_out[i, 1], moves[i], C, D)
                out_cell[i, 0] = probe[i, 0]
                out_cell[i, 1] = probe[i, 1]
        if mode != MODE_FIXED:
            for i in range(A):
                _set_cell(Q_probe, R_probe, i, probe[i, 0], probe[i, 1], q_values, r_values, Q_shape, R_shape)
                _set_cell(
                    Q_out, R_out, i, out_cell[i, 0], out_cell[i, 1], q_values, r_values, Q_shape, R_shape
                )
        # ---- sim.step ---------------------------------------------------------------------------
        # run_period of the one scenario (called directly: each wrapper level would optimise
        # the inlined kernel again at the first compile); b0, b1 as int64 values, not literals,
        # so that sim.step's call (b1 = B) reuses this compiled signature
        K.run_scenarios(
            T,
            prm,
            adp,
            cov,
            Draws(drw.wz[p], drw.vz[p], drw.mu_drop[p], drw.lu_drop[p]),
            kst,
            PeriodBuffers(
                energy, nis_p, logdet_p, n_meas, msgs, post, hph, rmse, nees_p, steps_p,
                res.rec_x[p], res.rec_xh[p], res.rec_u[p],
            ),
            opt,
            one - 1,
            one,
        )  # fmt: skip
        div = status[0] != ST_OK
        n = steps_p[0]
        for i in range(A):
            for m in range(res.model_prob.shape[2]):
                res.model_prob[p, i, m] = kst.bank_mu[0, i, m]
        steps[p] = n
        for i in range(A):
            nis[p, i] = nis_p[0, i, OUT]
            nll[p, i] = nis_p[0, i, OUT] + logdet_p[0, i, OUT]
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
                            nis_p[0, i, PROBE] + logdet_p[0, i, PROBE],
                        )
                    else:
                        ref = energy[0, i, ref_filter]
                        gv = energy[0, i, PROBE]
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
                copy_filter(xf, Pf, row0, PROBE, NOM)  # line 20
            else:
                for i in range(A):
                    a = greedy_stay(table[i, s_out[i, 0], s_out[i, 1]])
                    s_out[i, 0], s_out[i, 1] = move_cell(s_out[i, 0], s_out[i, 1], a, C, D)
        if div:
            return p + 1
    return n_periods
