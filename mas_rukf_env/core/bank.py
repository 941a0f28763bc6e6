"""The multiple-model output filter: a bank of UKFs over grid cells, IMM or MMAE.

The stage of :func:`mas_rukf_env.core.kernel.run_scenarios` that, in the commit of the output
filter's lane, runs one agent's bank for one plant step and writes the combined estimate into
the output filter (the controller acts on it). Per agent: ``bx (M, 4)``, ``bP (M, 4, 4)`` the
models' posteriors, ``mu (M,)`` their probabilities; per bank: ``Qm (M, 4, 4)``, ``Rm (M, 2, 2)``
the models' covariances (grid cells), ``pi (M, M)`` the Markov switching matrix
(pi[i, j] = P(model j at k | model i at k-1)).

IMM (Blom & Bar-Shalom 1988), one step:

1. mixing: c_j = sum_i pi_ij mu_i, mu_i|j = pi_ij mu_i / c_j,
   x0_j = sum_i mu_i|j x_i, P0_j = sum_i mu_i|j (P_i + (x_i - x0_j)(x_i - x0_j)');
2. each model's UKF from (x0_j, P0_j) with (Q_j, R_j): innovation nu_j, covariance S_j;
3. mu_j = c_j N(nu_j; 0, S_j) / sum_l c_l N(nu_l; 0, S_l) (mu_j = c_j without a measurement);
4. the output: x = sum_j mu_j x_j, P = sum_j mu_j (P_j + (x_j - x)(x_j - x)').

MMAE (Magill 1965) is the bank without mixing (pi = I: each model's filter runs on its own).
The probabilities are then floored at ``floor`` and renormalised (``floor = 0``: the textbook
filter, which locks onto one model for good). What the kernel reports for the output filter
(NIS, log det S, the innovation energy) are those of the mixture's predicted measurement:
nu = sum c_j nu_j, S = sum c_j (S_j + (nu_j - nu)(nu_j - nu)').
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ._jit import njit
from .grid import cell_matrices
from .layout import NX, NZ, UKFWork, Unscented
from .linalg import weighted_mean
from .ukf import ukf_predict_staged, ukf_update_h

__all__ = ["bank_models", "bank_step", "transition_matrix"]

LOG_2PI = math.log(2.0 * math.pi)


def transition_matrix(M: int, stay: float) -> np.ndarray:
    """The IMM's switching matrix ``(M, M)``: ``stay`` on the diagonal, the rest spread evenly."""
    if M == 1:
        return np.ones((1, 1))
    pi = np.full((M, M), (1.0 - stay) / (M - 1))
    np.fill_diagonal(pi, stay)
    return pi


def bank_models(cfg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bank of ``cfg.bank`` (a :class:`~mas_rukf_env.config.ScenarioConfig`): its cells
    ``(M, 2)`` int (every grid cell, row-major, when ``cells`` is ``None``), their Q ``(M, 4, 4)``
    and R ``(M, 2, 2)``, and the switching matrix ``(M, M)``."""
    C, D = cfg.grid.shape
    bank = cfg.bank
    grid_cells = [(i, j) for i in range(C) for j in range(D)]
    cells = np.array(grid_cells if bank.cells is None else bank.cells, dtype=np.int64)
    Q, R = cell_matrices(cfg.grid, cells)
    M = len(cells)
    pi = (
        transition_matrix(M, bank.stay)
        if bank.transition is None
        else np.array(bank.transition, dtype=np.float64)
    )
    return cells, np.ascontiguousarray(Q), np.ascontiguousarray(R), np.ascontiguousarray(pi)


@njit(cache=True, error_model="numpy")
def bank_step(
    bx: np.ndarray,
    bP: np.ndarray,
    mu: np.ndarray,
    Qm: np.ndarray,
    Rm: np.ndarray,
    pi: np.ndarray,
    floor: float,
    mix: bool,
    has_y: bool,
    y: np.ndarray,
    u1: float,
    u2: float,
    h1: float,
    h2: float,
    dt: float,
    G: np.ndarray,
    D: np.ndarray,
    mtype: int,
    Hm: np.ndarray,
    ut: Unscented,
    redraw: bool,
    wk: UKFWork,
    cgain: float,
    csum: np.ndarray,
    ncount: float,
    x: np.ndarray,
    P: np.ndarray,
    Rbar: np.ndarray,
    mx: np.ndarray,
    mP: np.ndarray,
    cbar: np.ndarray,
    loglik: np.ndarray,
    znu: np.ndarray,
    zS: np.ndarray,
) -> tuple[bool, float]:
    """One plant step of one agent's bank (module docstring), in place; the combined posterior
    into ``x (4,)``, ``P (4, 4)``, the mixture's ``nu``, ``S``, ``Pzz = S - Rbar`` into ``wk``
    and ``Rbar = sum c_j R_j``. Scratch: ``mx (M, 4)``, ``mP (M, 4, 4)``, ``cbar``, ``loglik
    (M,)``, ``znu (M, 2)``, ``zS (M, 3)``. Returns (ok, NIS of the mixture); not ok when a model's
    filter fails or leaves a non-finite estimate.
    """
    M = bx.shape[0]
    # ---- 1. mixing (IMM) or the models' own posteriors (MMAE) ------------------------------
    if mix:
        for j in range(M):
            c = 0.0
            for i in range(M):
                c += pi[i, j] * mu[i]
            cbar[j] = c
        for j in range(M):
            for p in range(NX):
                s = 0.0
                for i in range(M):
                    s += pi[i, j] * mu[i] * bx[i, p]
                mx[j, p] = s / cbar[j] if cbar[j] > 0.0 else bx[j, p]
            for p in range(NX):
                for q in range(NX):
                    s = 0.0
                    for i in range(M):
                        w = pi[i, j] * mu[i]
                        s += w * (bP[i, p, q] + (bx[i, p] - mx[j, p]) * (bx[i, q] - mx[j, q]))
                    mP[j, p, q] = s / cbar[j] if cbar[j] > 0.0 else bP[j, p, q]
        for j in range(M):
            for p in range(NX):
                bx[j, p] = mx[j, p]
                for q in range(NX):
                    bP[j, p, q] = mP[j, p, q]
    else:
        for j in range(M):
            cbar[j] = mu[j]
    # ---- 2. each model's UKF ----------------------------------------------------------------
    ok = True
    nis_j = 0.0
    for j in range(M):
        okj = ukf_predict_staged(bx[j], bP[j], Qm[j], 1.0, dt, u1, u2, h1, h2, G, D, ut, wk)
        if okj and has_y:
            okj, nis_j = ukf_update_h(
                bx[j], bP[j], Rm[j], y, mtype, Hm, ut, redraw, wk.Xf if not redraw else wk.X, wk
            )
        if not okj:
            ok = False
            break
        if has_y:
            S = wk.S
            loglik[j] = -0.5 * (nis_j + math.log(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])) - LOG_2PI
            znu[j, 0] = wk.nu[0]
            znu[j, 1] = wk.nu[1]
            znu[j, 2] = wk.post[0]
            znu[j, 3] = wk.post[1]
            zS[j, 0] = S[0, 0]
            zS[j, 1] = 0.5 * (S[0, 1] + S[1, 0])
            zS[j, 2] = S[1, 1]
        if cgain > 0.0:
            # the kernel's consensus term (Algorithm 1 line 11), model by model
            for q in range(NX):
                xprior = bx[j, q] - wk.dx[q] if has_y else bx[j, q]
                bx[j, q] += cgain * (csum[q] - ncount * xprior)
        for p in range(NX):
            if not math.isfinite(bx[j, p]):
                ok = False
    if not ok:
        return False, 0.0
    # ---- 3. the model probabilities ---------------------------------------------------------
    if has_y:
        top = -math.inf
        for j in range(M):
            if cbar[j] > 0.0:
                loglik[j] += math.log(cbar[j])
                top = max(top, loglik[j])
        tot = 0.0
        for j in range(M):
            mu[j] = math.exp(loglik[j] - top) if cbar[j] > 0.0 else 0.0
            tot += mu[j]
        for j in range(M):
            mu[j] /= tot
    else:
        for j in range(M):
            mu[j] = cbar[j]
    if floor > 0.0:
        tot = 0.0
        for j in range(M):
            mu[j] = max(mu[j], floor)
            tot += mu[j]
        for j in range(M):
            mu[j] /= tot
    # ---- 4. the combined estimate -----------------------------------------------------------
    weighted_mean(mu, bx, x)
    for p in range(NX):
        for q in range(NX):
            s = 0.0
            for j in range(M):
                s += mu[j] * (bP[j, p, q] + (bx[j, p] - x[p]) * (bx[j, q] - x[q]))
            P[p, q] = s
    if not has_y:
        return True, 0.0
    if M == 1:
        for p in range(NZ):
            for q in range(NZ):
                Rbar[p, q] = Rm[0, p, q]
        return True, nis_j
    # the mixture's predicted measurement: nu, S (the output filter's reported innovation)
    n0 = 0.0
    n1 = 0.0
    for j in range(M):
        n0 += cbar[j] * znu[j, 0]
        n1 += cbar[j] * znu[j, 1]
    s00 = 0.0
    s01 = 0.0
    s11 = 0.0
    r00 = 0.0
    r01 = 0.0
    r11 = 0.0
    for j in range(M):
        d0 = znu[j, 0] - n0
        d1 = znu[j, 1] - n1
        s00 += cbar[j] * (zS[j, 0] + d0 * d0)
        s01 += cbar[j] * (zS[j, 1] + d0 * d1)
        s11 += cbar[j] * (zS[j, 2] + d1 * d1)
        r00 += cbar[j] * Rm[j, 0, 0]
        r01 += cbar[j] * 0.5 * (Rm[j, 0, 1] + Rm[j, 1, 0])
        r11 += cbar[j] * Rm[j, 1, 1]
    nu = wk.nu
    S = wk.S
    nu[0] = n0
    nu[1] = n1
    wk.post[0] = 0.0
    wk.post[1] = 0.0
    for j in range(M):
        wk.post[0] += mu[j] * znu[j, 2]
        wk.post[1] += mu[j] * znu[j, 3]
    S[0, 0] = s00
    S[0, 1] = s01
    S[1, 0] = s01
    S[1, 1] = s11
    Rbar[0, 0] = r00
    Rbar[0, 1] = r01
    Rbar[1, 0] = r01
    Rbar[1, 1] = r11
    for p in range(NZ):
        for q in range(NZ):
            wk.Pzz[p, q] = S[p, q] - Rbar[p, q]
    det = s00 * s11 - s01 * s01
    return True, (s11 * n0 * n0 - 2.0 * s01 * n0 * n1 + s00 * n1 * n1) / det
