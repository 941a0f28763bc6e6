"""The adaptive output filters' noise estimates: Sage-Husa and variational Bayes (VB).

The stage of :func:`mas_rukf_env.core.kernel.run_period` that, after the output filter's
unscented measurement update of one agent, updates its noise estimates ``Qa (4, 4)``,
``Ra (2, 2)`` (and, for VB, its inverse-Gamma parameters ``ig (2, 2)``) in place. The
equations, their references and the safeguards are in ``docs/adaptive.md``. Names follow the
filter: ``nu (2,)`` the innovation y - z^-, ``Pzz (2, 2)`` the sigma-point part of its
covariance (S = Pzz + R), ``S (2, 2)``, ``post (2,)`` the post-fit residual y - h(x+),
``dx (4,)`` the state correction K nu, ``Pm``, ``Pp (4, 4)`` the prior and posterior P.

In UKF form the measurement sigma points do not depend on R, so the VB fixed-point iterations
run in measurement space (:func:`vb_iterate`): with S = Pzz + R^, the posterior's
measurement-space residual is R^ S^-1 nu and its covariance H P+ H' = Pzz S^-1 R^ (exact for
the linear and position models, the statistical linearisation for range-bearing); the kernel
then runs the unscented update once more with the last iteration's R^.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit
from .layout import NX, Q_FORM_FULL, Q_FORM_NONE
from .linalg import chol4

__all__ = [
    "ig_to_r",
    "q_match",
    "r_match",
    "sage_husa_weight",
    "vb_forget",
    "vb_iterate",
    "vb_prior_r",
]


@njit(cache=True, error_model="numpy")
def sage_husa_weight(b: float, k: float) -> float:
    """Sage-Husa's weight of the k-th measured step (k = 0, 1, ...): d_k = (1 - b) / (1 - b^(k+1)).

    d_0 = 1, and d_k decreases to 1 - b: the estimate is the fading-memory mean of the per-step
    evidence with weights proportional to b^(k - j)."""
    return (1.0 - b) / (1.0 - b ** (k + 1.0))


@njit(cache=True, error_model="numpy")
def r_match(
    R: np.ndarray,
    nu: np.ndarray,
    Pzz: np.ndarray,
    S: np.ndarray,
    post: np.ndarray,
    d: float,
    floor: float,
) -> bool:
    """Sage-Husa's R update in place: R <- (1 - d) R + d (nu nu' - Pzz).

    ``R`` must be the R of the update (S = Pzz + R). Where the result would not be positive
    definite (a diagonal below ``floor``, or a determinant below ``floor^2``), the step uses the
    residual form (1 - d) R + d (post post' + Pzz S^-1 R) instead, whose evidence
    eps eps' + H P+ H' is positive semi-definite (the AUKF's residual matching); the diagonal
    is then kept >= ``floor`` and the correlation below 1. Returns whether the innovation
    form was kept.
    """
    r00 = R[0, 0]
    r11 = R[1, 1]
    r01 = 0.5 * (R[0, 1] + R[1, 0])
    p01 = 0.5 * (Pzz[0, 1] + Pzz[1, 0])
    c00 = (1.0 - d) * r00 + d * (nu[0] * nu[0] - Pzz[0, 0])
    c11 = (1.0 - d) * r11 + d * (nu[1] * nu[1] - Pzz[1, 1])
    c01 = (1.0 - d) * r01 + d * (nu[0] * nu[1] - p01)
    kept = c00 >= floor and c11 >= floor and c00 * c11 - c01 * c01 > floor * floor
    if not kept:
        # M = Pzz S^-1 R, the measurement-space posterior covariance H P+ H'
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        si00 = S[1, 1] / det
        si11 = S[0, 0] / det
        si01 = -S[0, 1] / det
        a00 = Pzz[0, 0] * si00 + p01 * si01
        a01 = Pzz[0, 0] * si01 + p01 * si11
        a10 = p01 * si00 + Pzz[1, 1] * si01
        a11 = p01 * si01 + Pzz[1, 1] * si11
        m00 = a00 * r00 + a01 * r01
        m11 = a10 * r01 + a11 * r11
        m01 = 0.5 * ((a00 * r01 + a01 * r11) + (a10 * r00 + a11 * r01))
        c00 = max((1.0 - d) * r00 + d * (post[0] * post[0] + m00), floor)
        c11 = max((1.0 - d) * r11 + d * (post[1] * post[1] + m11), floor)
        c01 = (1.0 - d) * r01 + d * (post[0] * post[1] + m01)
        lim = 0.999999 * np.sqrt(c00 * c11)
        c01 = min(max(c01, -lim), lim)
    R[0, 0] = c00
    R[1, 1] = c11
    R[0, 1] = c01
    R[1, 0] = c01
    return kept


@njit(cache=True, error_model="numpy")
def q_match(
    Q: np.ndarray,
    Pm: np.ndarray,
    Pp: np.ndarray,
    dx: np.ndarray,
    w: float,
    form: int,
    floor: float,
) -> bool:
    """The process-noise estimate in place, with the weight ``w`` of this step's evidence.

    ``Q_FORM_FULL``: Q <- (1 - w) Q + w (dx dx' + P+ - P- + Q), where P- - Q = sum Wc (X - x-)(X - x-)'
    is the propagated sigma points' covariance (the fading factor is 1 in these modes), so the
    evidence is Q + K (nu nu' - S) K'. Where the result is not positive definite (its 4x4
    Cholesky fails or a diagonal is below ``floor``), the step's evidence is dropped and Q
    stays (falling back to the gain form instead feeds Q back into itself: K S K' > 0 raises Q,
    which raises K; on the linear test system Q grows by four decades).
    ``Q_FORM_GAIN``: Q <- (1 - w) Q + w dx dx' (positive semi-definite, biased upwards by
    K S K'). ``Q_FORM_NONE``: Q is left as it is. The diagonal is then kept >= ``floor``.
    Returns whether the full form was used.
    """
    if form == Q_FORM_NONE:
        return False
    c = np.empty(10)  # the lower triangle, row-major (00, 10, 11, 20, ...)
    full = form == Q_FORM_FULL
    e = 0
    for p in range(NX):
        for q in range(p + 1):
            qs = 0.5 * (Q[p, q] + Q[q, p])
            if full:
                ev = dx[p] * dx[q] + 0.5 * (Pp[p, q] + Pp[q, p]) - 0.5 * (Pm[p, q] + Pm[q, p]) + qs
            else:
                ev = dx[p] * dx[q]
            c[e] = (1.0 - w) * qs + w * ev
            e += 1
    if full:
        ok = c[0] >= floor and c[2] >= floor and c[5] >= floor and c[9] >= floor
        if ok:
            ok = chol4(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9])[0]
        if not ok:
            # this step's evidence is dropped: Q stays as it is
            full = False
            e = 0
            for p in range(NX):
                for q in range(p + 1):
                    c[e] = 0.5 * (Q[p, q] + Q[q, p])
                    e += 1
    e = 0
    for p in range(NX):
        for q in range(p + 1):
            v = c[e]
            if p == q:
                v = max(v, floor)
            Q[p, q] = v
            Q[q, p] = v
            e += 1
    return full


@njit(cache=True, error_model="numpy")
def vb_forget(ig: np.ndarray, rho: float) -> None:
    """The VB time update of one agent's ``ig (2, 2)`` in place: alpha <- rho alpha, beta <- rho beta
    (Sarkka & Nummenmaa 2009, the heuristic dynamics of the noise variances)."""
    for m in range(2):
        ig[0, m] *= rho
        ig[1, m] *= rho


@njit(cache=True, error_model="numpy")
def vb_prior_r(ig: np.ndarray, floor: float, R: np.ndarray) -> None:
    """The first iteration's R^ = diag(beta- / (alpha- + 1/2)) (>= ``floor``) into ``R (2, 2)``."""
    R[0, 0] = max(ig[1, 0] / (ig[0, 0] + 0.5), floor)
    R[1, 1] = max(ig[1, 1] / (ig[0, 1] + 0.5), floor)
    R[0, 1] = 0.0
    R[1, 0] = 0.0


@njit(cache=True, error_model="numpy")
def vb_iterate(
    ig: np.ndarray, nu: np.ndarray, Pzz: np.ndarray, n_iter: int, floor: float, R: np.ndarray
) -> None:
    """Sarkka & Nummenmaa's measurement update of one agent, in measurement space.

    alpha <- alpha- + 1/2; then ``n_iter`` times: R^ = diag(beta / alpha) (>= ``floor``),
    S = Pzz + R^, beta = beta- + ((R^ S^-1 nu)_i^2 + (Pzz S^-1 R^)_ii) / 2. On return ``ig``
    holds (alpha, beta) and ``R`` the last iteration's R^ (the R of the posterior).
    """
    a0 = ig[0, 0] + 0.5
    a1 = ig[0, 1] + 0.5
    bp0 = ig[1, 0]
    bp1 = ig[1, 1]
    b0 = bp0
    b1 = bp1
    p01 = 0.5 * (Pzz[0, 1] + Pzz[1, 0])
    r0 = 0.0
    r1 = 0.0
    for _ in range(n_iter):
        r0 = max(b0 / a0, floor)
        r1 = max(b1 / a1, floor)
        s00 = Pzz[0, 0] + r0
        s11 = Pzz[1, 1] + r1
        det = s00 * s11 - p01 * p01
        si00 = s11 / det
        si11 = s00 / det
        si01 = -p01 / det
        e0 = r0 * (si00 * nu[0] + si01 * nu[1])
        e1 = r1 * (si01 * nu[0] + si11 * nu[1])
        m00 = (Pzz[0, 0] * si00 + p01 * si01) * r0
        m11 = (p01 * si01 + Pzz[1, 1] * si11) * r1
        b0 = bp0 + 0.5 * (e0 * e0 + m00)
        b1 = bp1 + 0.5 * (e1 * e1 + m11)
    ig[0, 0] = a0
    ig[0, 1] = a1
    ig[1, 0] = b0
    ig[1, 1] = b1
    R[0, 0] = r0
    R[1, 1] = r1
    R[0, 1] = 0.0
    R[1, 0] = 0.0


@njit(cache=True, error_model="numpy")
def ig_to_r(ig: np.ndarray, floor: float, R: np.ndarray) -> None:
    """The VB estimate R^ = diag(beta / alpha) (>= ``floor``) of one agent into ``R (2, 2)``."""
    R[0, 0] = max(ig[1, 0] / ig[0, 0], floor)
    R[1, 1] = max(ig[1, 1] / ig[0, 1], floor)
    R[0, 1] = 0.0
    R[1, 0] = 0.0
