"""Faults and communication: the fault signal of an agent, the delayed read of a neighbour's
estimate from the history ring buffer.

Stages of the fused kernel (:mod:`mas_rukf_env.core.kernel` calls both in its communication
and fault steps; it exports only ``run_period`` and ``run_scenarios``): import them from here.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def fault_value(amp: float, freq: float, phase: float, t: float) -> float:
    return amp * math.sin(freq * t + phase)


@njit(cache=True)
def delayed_read(hist: np.ndarray, b: int, k: int, lag: float, j: int, out: np.ndarray, i: int) -> None:
    """Agent j's entry of scenario b's ring buffer ``hist (B, H, A, 4)`` at step ``k - lag``,
    written into ``out[i, j] (4,)`` of ``out (A, A, 4)`` (what agent i received from j).

    Slot ``s % H`` holds the value written at step s. Fractional lags interpolate linearly
    between the two neighbouring steps; a lag reaching before step 0 returns step 0's value.
    The kernel's communication stage calls it with its own arrays (indices, not views: a view
    per neighbour read is not free in the step loop).
    """
    H = hist.shape[1]
    kk = k - lag
    if kk < 0.0:
        kk = 0.0
    i0 = int(math.floor(kk))
    fr = kk - i0
    if i0 >= k:
        i0 = k
        fr = 0.0
    s0 = i0 % H
    s1 = (i0 + 1) % H
    for q in range(out.shape[2]):
        if fr > 0.0:
            out[i, j, q] = (1.0 - fr) * hist[b, s0, j, q] + fr * hist[b, s1, j, q]
        else:
            out[i, j, q] = hist[b, s0, j, q]
