"""Every reward rule in one place: the period rewards of the RUKF trio (Algorithm 1 line 14: the
paper's, the log-ratio and the innovation-likelihood form, also compiled into the episode loop)
and the environments' reward modes (:func:`period_reward`, re-exported by
:mod:`mas_rukf_env.envs.base`)."""

from __future__ import annotations

import math

import numpy as np

from ..config import ScenarioConfig
from ._jit import DirectCall, c64, njit
from .layout import NOM, OUT, PROBE
from .sim import PeriodOutput

__all__ = [
    "DEFAULT_REWARD_MODE",
    "LOG_CLIP",
    "PRIVILEGED_REWARD_MODES",
    "REWARD_CLIP",
    "REWARD_FORMS",
    "REWARD_MODES",
    "log_ratio",
    "nll_advantage",
    "period_reward",
    "period_rewards",
    "probe_advantage",
    "reference_filter",
]

# the forms of ``cfg.tuning.reward``; their index is the compiled episode's code
REWARD_FORMS = ("paper", "log-ratio", "nll")

LOG_CLIP = 50.0
_TINY = 1e-300

# the environments' reward modes: "energy" (the default), "nll", "nis" and "innovation" use only
# what a deployed filter sees; "error" uses the true state (privileged: for ceilings, not for
# deployment). docs/rewards.md measures how well each ranks the grid cells by true error;
# "energy" is the best aligned.
REWARD_MODES = ("energy", "nll", "innovation", "nis", "error")
DEFAULT_REWARD_MODE = "energy"
PRIVILEGED_REWARD_MODES = ("error",)
# Rewards are clipped into [-REWARD_CLIP, REWARD_CLIP] (the paper's energy difference is unbounded).
REWARD_CLIP = 1e6
_ENERGY_TINY = 1e-30  # of the "energy" mode's log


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
        nll = out.nll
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


def _finite(v: np.ndarray, big: float = 1e12) -> np.ndarray:
    """``v`` with non-finite values replaced by +-big (cheap when all are finite)."""
    if np.isfinite(v).all():
        return v
    return np.nan_to_num(v, nan=big, posinf=big, neginf=-big)


def period_reward(
    mode: str, out: PeriodOutput, cfg: ScenarioConfig, adv: np.ndarray, nis_target: float = 2.0
) -> np.ndarray:
    """The ``(B, A)`` rewards of reward mode ``mode`` for one period (before the divergence
    penalty), clipped to +-REWARD_CLIP; ``adv`` is ``probe_advantage(out, cfg)``.

    0 for an agent that received no measurement (except ``"error"``).
    """
    measured = out.n_meas > 0
    if mode == "innovation":
        r = adv if cfg.tuning.mode == "literal" else -adv
    elif mode == "nll":
        r = np.where(measured, -out.nll[..., OUT], 0.0)
    elif mode == "energy":
        nm = np.maximum(out.n_meas, 1.0)
        with np.errstate(divide="ignore"):
            r = np.where(measured, -np.log(out.energy[..., OUT] / nm + _ENERGY_TINY), 0.0)
    elif mode == "nis":
        r = np.where(measured, -np.abs(out.nis[..., OUT] - nis_target), 0.0)
    elif mode == "error":
        r = -out.rmse
    else:
        raise ValueError(f"reward_mode={mode!r}: must be one of {list(REWARD_MODES)}")
    return np.minimum(np.maximum(_finite(r, REWARD_CLIP), -REWARD_CLIP), REWARD_CLIP)


# ---- the env's rewards of a period in one compiled pass (TuningCore.step) -------------------
# A twin of probe_advantage + period_reward + the divergence penalty, element by element, with
# numpy's semantics (NaN through np.clip, -0.0 of a negated 0, _finite's +-REWARD_CLIP);
# tests/core/test_rewards_compiled.py holds it to them bit for bit. The "energy" mode's log stays
# numpy's (``neglog``): numpy's SIMD log differs from libm's in the last bit now and then.


@njit(cache=True)
def _clip_nan(v: float, lo: float, hi: float) -> float:
    """np.clip of one value (NaN stays NaN)."""
    if math.isnan(v):
        return v
    return min(max(v, lo), hi)


@njit(cache=True)
def _rewards(
    mode,
    form,
    ref_f,
    literal,
    energy,
    nis,
    logdet,
    n_meas,
    rmse,
    neglog,
    nis_target,
    diverged,
    penalty,
    adv,
    r,
):  # type: ignore[no-untyped-def]
    n, A = n_meas.shape
    for b in range(n):
        for a in range(A):
            measured = n_meas[b, a] > 0
            # probe_advantage
            if form == 2:  # nll
                d = _clip_nan(
                    (nis[b, a, ref_f] + logdet[b, a, ref_f]) - (nis[b, a, PROBE] + logdet[b, a, PROBE]),
                    -LOG_CLIP,
                    LOG_CLIP,
                )
            elif form == 0:  # paper
                d = energy[b, a, ref_f] - energy[b, a, PROBE]
            else:  # log-ratio
                d = log_ratio(energy[b, a, ref_f], energy[b, a, PROBE])
            g = d if measured else 0.0
            adv[b, a] = g
            # period_reward
            if mode == 0:  # energy
                v = neglog[b, a] if measured else 0.0
            elif mode == 1:  # nll
                v = -(nis[b, a, OUT] + logdet[b, a, OUT]) if measured else 0.0
            elif mode == 2:  # innovation
                v = g if literal else -g
            elif mode == 3:  # nis
                v = -abs(nis[b, a, OUT] - nis_target) if measured else 0.0
            else:  # error
                v = -rmse[b, a]
            if math.isnan(v):
                v = REWARD_CLIP
            elif math.isinf(v):
                v = REWARD_CLIP if v > 0 else -REWARD_CLIP
            v = min(max(v, -REWARD_CLIP), REWARD_CLIP)
            r[b, a] = penalty if diverged[b] else v


_REWARDS = DirectCall(_rewards)


def period_rewards(
    mode: str, out: PeriodOutput, cfg: ScenarioConfig, nis_target: float, penalty: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(adv, r)``, both ``(B, A)``: :func:`probe_advantage` (the form ``cfg.tuning.reward``) and
    :func:`period_reward` of ``mode``, with ``penalty`` for every agent of a scenario that diverged
    in the period, in one compiled pass (the same bits as those rules)."""
    if mode not in REWARD_MODES:
        raise ValueError(f"reward_mode={mode!r}: must be one of {list(REWARD_MODES)}")
    form = cfg.tuning.reward
    if form not in REWARD_FORMS:
        raise ValueError(f"form={form!r}: must be one of {REWARD_FORMS}")
    B, A = out.n_meas.shape
    if mode == "energy":
        nm = np.maximum(out.n_meas, 1.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            neglog = -np.log(out.energy[..., OUT] / nm + _ENERGY_TINY)
    else:
        neglog = np.zeros((1, 1))
    adv = np.empty((B, A))
    r = np.empty((B, A))
    _REWARDS(
        REWARD_MODES.index(mode), REWARD_FORMS.index(form), reference_filter(cfg), cfg.tuning.mode == "literal",
        c64(out.energy), c64(out.nis), c64(out.logdet), c64(out.n_meas), c64(out.rmse), c64(neglog),
        float(nis_target), np.ascontiguousarray(out.diverged, dtype=np.bool_), float(penalty), adv, r,
    )  # fmt: skip
    return adv, r
