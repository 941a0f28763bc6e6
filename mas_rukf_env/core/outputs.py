"""The period's outputs: the sums of a scenario's period turned into the reported means, with
non-finite values replaced (what :class:`mas_rukf_env.core.sim.PeriodOutput` promises).

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .layout import NX


@njit(cache=True, error_model="numpy")
def _clean(v: float) -> float:
    """``np.nan_to_num(v, nan=1e12, posinf=1e12, neginf=-1e12)``."""
    if math.isnan(v):
        return 1e12
    if v == math.inf:
        return 1e12
    if v == -math.inf:
        return -1e12
    return v


@njit(cache=True, error_model="numpy")
def finish_scenario(
    b: int,
    n: int,
    energy: np.ndarray,
    nis: np.ndarray,
    logdet: np.ndarray,
    n_meas: np.ndarray,
    postfit: np.ndarray,
    hph: np.ndarray,
    rmse: np.ndarray,
    nees: np.ndarray,
    rec_x: np.ndarray,
    rec_xh: np.ndarray,
    rec_u: np.ndarray,
    record: bool,
) -> None:
    """Scenario b's period sums -> the reported means (``sim.step`` of old did this in numpy)."""
    st = float(max(n, 1))
    for i in range(n_meas.shape[1]):
        nm = max(n_meas[b, i], 1.0)
        for f in range(3):
            energy[b, i, f] = _clean(energy[b, i, f])
            nis[b, i, f] = _clean(nis[b, i, f] / nm)
            logdet[b, i, f] = _clean(logdet[b, i, f] / nm)
        postfit[b, i] = _clean(postfit[b, i] / nm)
        hph[b, i] = _clean(hph[b, i] / nm)
        se = rmse[b, i]
        rmse[b, i] = _clean(math.sqrt((0.0 if se < 0.0 else se) / st))  # np.maximum keeps NaN
        nees[b, i] = _clean(nees[b, i] / st)
    if record:
        for s in range(rec_x.shape[1]):
            for i in range(rec_x.shape[2]):
                for q in range(NX):
                    rec_x[b, s, i, q] = _clean(rec_x[b, s, i, q])
                    rec_xh[b, s, i, q] = _clean(rec_xh[b, s, i, q])
                for q in range(2):
                    rec_u[b, s, i, q] = _clean(rec_u[b, s, i, q])
