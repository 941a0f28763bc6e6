"""The robust output filter's measurement update: Huber M-estimation (Karlgaard & Schaub 2007).

The stage of :func:`mas_rukf_env.core.kernel.run_scenarios` that, after the output filter's
unscented measurement update of one agent, re-weights its measurement noise when a residual is
an outlier, and has the kernel run the update again with the re-weighted R. Names as in
:mod:`~.adaptive`: ``nu (2,)`` the innovation, ``Pzz (2, 2)`` the sigma-point part of its
covariance (S = Pzz + R), ``R (2, 2)`` the filter's R.

Karlgaard & Schaub write the update as the regression [y - h(x-) + H x-; x-] = [H; I] x + e
with cov(e) = blockdiag(R, P-), normalised by the inverse square roots, and solve it by
iteratively re-weighted least squares with Huber's weights psi(r) / r = min(1, c / |r|). Only the
measurement residuals are re-weighted here (the prior's keep weight 1): then each IRLS
iterate is the Kalman update with R~ = L Psi^-1 L' (R = L L'), and the normalised residual of
the iterate is r = L^-1 (y - H x+) = L^-1 R~ S~^-1 nu with S~ = Pzz + R~, so the iterations run
in measurement space, as the VB filter's do (exact for the position and linear measurement
models, the statistical linearisation for range-bearing). Down-weighting the prior too would
also guard against a wrong prediction, which is the dynamics fault's job of the grid's Q; it
needs the 6-dimensional regression at every step. ``docs/adaptive.md`` has the equations.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

__all__ = ["huber_r"]


@njit(cache=True, error_model="numpy")
def huber_r(nu: np.ndarray, Pzz: np.ndarray, R: np.ndarray, c: float, n_iter: int, Rw: np.ndarray) -> int:
    """Huber's IRLS in measurement space: the re-weighted R~ into ``Rw (2, 2)``.

    Starts from the plain update (weights 1), then up to ``n_iter`` times: R~ = L diag(1/w) L',
    S~ = Pzz + R~, r = L^-1 R~ S~^-1 nu, w_i = min(1, c / |r_i|); stops when no weight moves by
    more than 1e-9. Returns the number of down-weighted components (0: ``Rw`` is ``R`` and the
    plain update stands, bit for bit).
    """
    l00 = math.sqrt(R[0, 0])
    l10 = 0.5 * (R[0, 1] + R[1, 0]) / l00
    l11 = math.sqrt(max(R[1, 1] - l10 * l10, 1e-300))
    p01 = 0.5 * (Pzz[0, 1] + Pzz[1, 0])
    w0 = 1.0
    w1 = 1.0
    for _ in range(n_iter):
        rw00 = l00 * l00 / w0
        rw01 = l00 * l10 / w0
        rw11 = l10 * l10 / w0 + l11 * l11 / w1
        s00 = Pzz[0, 0] + rw00
        s01 = p01 + rw01
        s11 = Pzz[1, 1] + rw11
        det = s00 * s11 - s01 * s01
        g0 = (s11 * nu[0] - s01 * nu[1]) / det
        g1 = (s00 * nu[1] - s01 * nu[0]) / det
        e0 = rw00 * g0 + rw01 * g1
        e1 = rw01 * g0 + rw11 * g1
        r0 = e0 / l00
        r1 = (e1 - l10 * r0) / l11
        n0 = 1.0 if abs(r0) <= c else c / abs(r0)
        n1 = 1.0 if abs(r1) <= c else c / abs(r1)
        moved = max(abs(n0 - w0), abs(n1 - w1))
        w0 = n0
        w1 = n1
        if moved <= 1e-9:
            break
    n_down = int(w0 < 1.0) + int(w1 < 1.0)
    if n_down == 0:
        for p in range(2):
            for q in range(2):
                Rw[p, q] = R[p, q]
        return 0
    Rw[0, 0] = l00 * l00 / w0
    Rw[0, 1] = l00 * l10 / w0
    Rw[1, 0] = Rw[0, 1]
    Rw[1, 1] = l10 * l10 / w0 + l11 * l11 / w1
    return n_down
