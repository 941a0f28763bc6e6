"""Period rewards of the RUKF trio (Algorithm 1 line 14): the paper's, the log-ratio and the
innovation-likelihood form."""

from __future__ import annotations

import math

import numpy as np

from ..config import ScenarioConfig
from ._jit import njit
from .kernel import NOM, OUT, PROBE
from .sim import PeriodOutput

__all__ = ["LOG_CLIP", "REWARD_FORMS", "log_ratio", "nll_advantage", "probe_advantage", "reference_filter"]

# the forms of ``cfg.tuning.reward``; their index is the compiled episode's code
REWARD_FORMS = ("paper", "log-ratio", "nll")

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
def nll_advantage(nll_ref: float, nll_g: float) -> float:
    """clip(NLL_ref - NLL_g, -LOG_CLIP, LOG_CLIP) of two mean innovation NLLs per measurement.

    Positive when the grid UKF's innovations were more likely under its own predicted S than the
    reference filter's under theirs: the maximum-likelihood comparison of two (Q, R) choices.
    """
    return min(max(nll_ref - nll_g, -LOG_CLIP), LOG_CLIP)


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
    filter's innovations grow without bound; ``"nll"``: NLL_ref - NLL_g, the difference of the
    mean innovation negative log-likelihoods (log det S + nu' S^-1 nu), clipped to +-LOG_CLIP.
    Zero for an agent that got no measurement.
    """
    form = form or cfg.tuning.reward
    ref_f = reference_filter(cfg)
    if form == "nll":
        nll = out.nis + out.logdet
        d = np.clip(nll[..., ref_f] - nll[..., PROBE], -LOG_CLIP, LOG_CLIP)
        return np.where(out.n_meas > 0, d, 0.0)
    ref = out.energy[..., ref_f]
    g = out.energy[..., PROBE]
    if form == "paper":
        r = ref - g
    elif form == "log-ratio":
        r = _log_ratios(
            np.ascontiguousarray(ref, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64)
        )
    else:
        raise ValueError(f"form={form!r}: must be one of {REWARD_FORMS}")
    return np.where(out.n_meas > 0, r, 0.0)
