"""The env's observation frame of a period in one compiled pass (``TuningCore.step``).

Feature order (:data:`OBS_FEATURES`, ``OBS_DIM`` = 14; re-exported by ``mas_rukf_env.envs.base``): the output filter's cell (or log
scales) mapped to [-1, 1] (2), the probe's (2), log10 mean innovation energy of the output,
probe and nominal filters (3), mean NIS of the output and probe filters (2), the period's reward
(1), the episode's elapsed fraction (1), measurements received per step (1, or 1 for a period
without steps), mean log det S of the output and probe filters (2). Non-finite values become
+-1e12 before the clip to ``[low, high]``, and the frame is float32: the numpy form it replaced
(kept in the tests) gives the same bits.
"""

from __future__ import annotations

import numpy as np

from ._jit import DirectCall, c64, njit
from .layout import OUT, PROBE
from .metrics import sanitise

__all__ = ["OBS_DIM", "OBS_FEATURES", "OBS_HIGH", "OBS_LOW", "frame"]

# Per-agent observation layout (index: name, bounds). Values are clipped into the bounds.
OBS_FEATURES = (
    "cell_q",  # 0: output cell's Q index normalised to [-1, 1] (continuous: normalised log10 q)
    "cell_r",  # 1: output cell's R index normalised to [-1, 1] (continuous: normalised log10 r)
    "probe_q",  # 2: probe cell's Q index, normalised the same way
    "probe_r",  # 3: probe cell's R index
    "log_energy_out",  # 4: log10 mean innovation energy nu'nu per measurement, output filter
    "log_energy_probe",  # 5: ... probe (grid) UKF
    "log_energy_nom",  # 6: ... nominal UKF
    "nis_out",  # 7: mean NIS of the output filter over the period
    "nis_probe",  # 8: mean NIS of the probe
    # 9: this agent's last ``energy`` reward, whatever the env's reward mode: an observation never
    # depends on the reward mode (under "error" the reward is the true error, which a deployed
    # tuner cannot see)
    "last_energy_reward",
    "time",  # 10: fraction of the episode elapsed
    "meas_frac",  # 11: fraction of the period's plant steps with a measurement
    "logdet_out",  # 12: mean log det S of the output filter (with nis_out: its innovation NLL)
    "logdet_probe",  # 13: ... probe (grid) UKF
)
OBS_DIM = len(OBS_FEATURES)
OBS_LOW = np.array([-1, -1, -1, -1, -10, -10, -10, 0, 0, -100, 0, 0, -50, -50], dtype=np.float32)
OBS_HIGH = np.array([1, 1, 1, 1, 10, 10, 10, 100, 100, 100, 1, 1, 50, 50], dtype=np.float32)
OBS_LOW.setflags(write=False)
OBS_HIGH.setflags(write=False)


@njit(cache=True, error_model="numpy")
def _frame(p_out, p_probe, log_energy, nis, r, frac, n_meas, steps, logdet, lo, hi, out):  # type: ignore[no-untyped-def]
    n, A = r.shape
    v = np.empty(14)
    for b in range(n):
        for a in range(A):
            v[0] = p_out[b, a, 0]
            v[1] = p_out[b, a, 1]
            v[2] = p_probe[b, a, 0]
            v[3] = p_probe[b, a, 1]
            v[4] = log_energy[b, a, 0]
            v[5] = log_energy[b, a, 1]
            v[6] = log_energy[b, a, 2]
            v[7] = nis[b, a, OUT]
            v[8] = nis[b, a, PROBE]
            v[9] = r[b, a]
            v[10] = frac[b]
            v[11] = n_meas[b, a] / max(steps[b], 1) if steps[b] > 0 else 1.0
            v[12] = logdet[b, a, OUT]
            v[13] = logdet[b, a, PROBE]
            for d in range(14):
                x = max(sanitise(v[d]), lo[d])
                x = min(x, hi[d])
                out[b, a, d] = np.float32(x)


def frame(
    p_out: np.ndarray,
    p_probe: np.ndarray,
    log_energy: np.ndarray,
    nis: np.ndarray,
    r: np.ndarray,
    frac: np.ndarray,
    n_meas: np.ndarray,
    steps: np.ndarray,
    logdet: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> np.ndarray:
    """The ``(n, A, 14)`` float32 frame (see module docstring); ``log_energy (n, A, 3)`` in the
    order output, probe, nominal; ``frac (n,)``; ``lo``, ``hi`` ``(14,)`` float64."""
    n, A = r.shape
    out = np.empty((n, A, 14), dtype=np.float32)
    f = c64  # every array C-contiguous of one dtype: the one signature _FRAME was compiled for
    _FRAME(
        f(p_out), f(p_probe), f(log_energy), f(nis), f(r), f(frac), f(n_meas),
        np.ascontiguousarray(steps, dtype=np.int64), f(logdet), f(lo), f(hi), out,
    )  # fmt: skip
    return out


_FRAME = DirectCall(_frame)
"""``_frame`` without numba's per-call typing of its 12 arguments (their types never change)."""
