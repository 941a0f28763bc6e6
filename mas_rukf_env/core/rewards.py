"""Period rewards of the RUKF trio (Algorithm 1 line 14) in the paper's and the log-ratio form."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import ScenarioConfig
from .kernel import NOM, OUT, PROBE
from .sim import PeriodOutput

__all__ = ["LOG_CLIP", "log_ratio", "probe_advantage", "reference_filter"]

LOG_CLIP = 50.0
_TINY = 1e-300


@njit(cache=True)
def log_ratio(ref: float, g: float) -> float:
    """clip(log(ref + tiny) - log(g + tiny), -LOG_CLIP, LOG_CLIP) of two innovation energies.

    A difference of logs: the ratio itself overflows when the probe's energy is 0. libm's log,
    here and in the compiled episode (:mod:`mas_rukf_env.core.episode`), so that both give the
    same bits (numpy's SIMD ``np.log`` differs from libm in the last bit now and then).
    """
    return min(max(math.log(ref + _TINY) - math.log(g + _TINY), -LOG_CLIP), LOG_CLIP)


@njit(cache=True)
def _log_ratios(ref: np.ndarray, g: np.ndarray) -> np.ndarray:
    out = np.empty(ref.shape)
    r = ref.ravel()
    gg = g.ravel()
    o = out.ravel()
    for i in range(r.shape[0]):
        o[i] = log_ratio(r[i], gg[i])
    return out


def reference_filter(cfg: ScenarioConfig) -> int:
    """The filter the probe is compared with: the nominal UKF (literal) or the output filter (safe)."""
    return NOM if cfg.tuning.mode == "literal" else OUT


def probe_advantage(out: PeriodOutput, cfg: ScenarioConfig, form: str | None = None) -> np.ndarray:
    """How much better the grid UKF's innovations were than the reference filter's, ``(B, A)``.

    ``"paper"``: sum(nu_ref' nu_ref) - sum(nu_g' nu_g) (line 14); ``"log-ratio"``:
    log(sum nu_ref' nu_ref / sum nu_g' nu_g), a paired comparison that stays informative when one
    filter's innovations grow without bound. Zero for an agent that got no measurement.
    """
    form = form or cfg.tuning.reward
    ref = out.energy[..., reference_filter(cfg)]
    g = out.energy[..., PROBE]
    if form == "paper":
        r = ref - g
    elif form == "log-ratio":
        r = _log_ratios(
            np.ascontiguousarray(ref, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64)
        )
    else:
        raise ValueError(f"form={form!r}: must be 'paper' or 'log-ratio'")
    return np.where(out.n_meas > 0, r, 0.0)
