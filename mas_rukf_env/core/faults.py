"""Faults and communication: the fault signal of an agent, the delayed read of a neighbour's
estimate from the history ring buffer.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`), which re-exports its names.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit(cache=True)
def fault_value(amp: float, freq: float, phase: float, t: float) -> float:
    return amp * math.sin(freq * t + phase)


@njit(cache=True)
def delayed_read(hist: np.ndarray, k: int, lag: float, j: int, out: np.ndarray) -> None:
    """Agent j's entry of the ring buffer ``hist (H, A, 4)`` at step ``k - lag``.

    Slot ``s % H`` holds the value written at step s. Fractional lags interpolate linearly
    between the two neighbouring steps; a lag reaching before step 0 returns step 0's value.
    """
    H = hist.shape[0]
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
    for q in range(out.shape[0]):
        if fr > 0.0:
            out[q] = (1.0 - fr) * hist[s0, j, q] + fr * hist[s1, j, q]
        else:
            out[q] = hist[s0, j, q]
