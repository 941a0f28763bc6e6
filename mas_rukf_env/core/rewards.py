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


def reference_filter(cfg: ScenarioConfig) -> int:
    """The filter the probe is compared with: the nominal UKF (literal) or the output filter (safe)."""
    return NOM if cfg.tuning.mode == "literal" else OUT


def probe_advantage(out: PeriodOutput, cfg: ScenarioConfig, form: str | None = None) -> np.ndarray:
    """How much better the grid UKF's innovations were than the reference filter's, ``(B, A)``.

    ``"paper"``: sum(nu_ref' nu_ref) - sum(nu_g' nu_g) (line 14); ``"log-ratio"``:
    log(sum nu_ref' nu_ref / sum nu_g' nu_g), a paired comparison that stays informative when one
    filter's innovations grow without bound; ``"nll"``: NLL_ref - NLL_g, the difference of the
    mean innovation negative log-likelihoods (log det S + nu' S^-1 nu), clipped to +-LOG_CLIP.
    Zero for an agent that got no measurement. Computed by the compiled pass of
    :func:`period_rewards` (one implementation of the rule).
    """
    return _period_pass("error", out, cfg, form=form)[0]


def clip_nonfinite(v: np.ndarray, big: float = 1e12) -> np.ndarray:
    """``v`` with non-finite values replaced by +-big (cheap when all are finite)."""
    if np.isfinite(v).all():
        return v
    return np.nan_to_num(v, nan=big, posinf=big, neginf=-big)


def period_reward(
    mode: str, out: PeriodOutput, cfg: ScenarioConfig, adv: np.ndarray, nis_target: float = 2.0
) -> np.ndarray:
    """The ``(B, A)`` rewards of reward mode ``mode`` for one period (before the divergence
    penalty), clipped to +-REWARD_CLIP; ``adv`` is ``probe_advantage(out, cfg)`` (what the
    ``"innovation"`` mode returns, negated under the safe wiring).

    0 for an agent that received no measurement (except ``"error"``). Computed by the compiled
    pass of :func:`period_rewards` with the given ``adv`` and no divergence penalty.
    """
    return _period_pass(mode, out, cfg, nis_target, adv=np.asarray(adv, dtype=np.float64))[1]


# ---- the rewards of a period in one compiled pass (TuningCore.step, probe_advantage, ...) ----
# The one implementation of the advantage forms, the reward modes and the divergence penalty,
# element by element, with numpy's semantics (NaN through a clip, -0.0 of a negated 0,
# non-finite rewards to +-REWARD_CLIP); tests/core/test_rewards_compiled.py holds it bit for bit
# to numpy oracles of the rules. The "energy" mode's log is numpy's (``neglog``, computed before
# the pass): numpy's SIMD log differs from libm's in the last bit now and then, and the rewards
# of the earlier releases were numpy's.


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
    adv_given,
):  # type: ignore[no-untyped-def]
    n, A = n_meas.shape
    for b in range(n):
        for a in range(A):
            measured = n_meas[b, a] > 0
            # probe_advantage (or the caller's, adv_given)
            if adv_given:
                d = adv[b, a]
            elif form == 2:  # nll
                d = _clip_nan(
                    (nis[b, a, ref_f] + logdet[b, a, ref_f]) - (nis[b, a, PROBE] + logdet[b, a, PROBE]),
                    -LOG_CLIP,
                    LOG_CLIP,
                )
            elif form == 0:  # paper
                d = energy[b, a, ref_f] - energy[b, a, PROBE]
            else:  # log-ratio
                d = log_ratio(energy[b, a, ref_f], energy[b, a, PROBE])
            g = d if (measured or adv_given) else 0.0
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
    in the period, in one compiled pass."""
    return _period_pass(mode, out, cfg, nis_target, penalty, diverged=out.diverged)


def _period_pass(
    mode: str,
    out: PeriodOutput,
    cfg: ScenarioConfig,
    nis_target: float = 2.0,
    penalty: float = 0.0,
    diverged: np.ndarray | None = None,
    adv: np.ndarray | None = None,
    form: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The compiled pass: ``adv`` given (``period_reward``) or computed in form ``form`` (default
    ``cfg.tuning.reward``); ``diverged=None``: no divergence penalty."""
    if mode not in REWARD_MODES:
        raise ValueError(f"reward_mode={mode!r}: must be one of {list(REWARD_MODES)}")
    form = form or cfg.tuning.reward
    if form not in REWARD_FORMS:
        raise ValueError(f"form={form!r}: must be one of {REWARD_FORMS}")
    B, A = out.n_meas.shape
    if mode == "energy":
        nm = np.maximum(out.n_meas, 1.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            neglog = -np.log(out.energy[..., OUT] / nm + _ENERGY_TINY)
    else:
        neglog = np.zeros((1, 1))
    adv_out = np.empty((B, A)) if adv is None else np.array(np.broadcast_to(adv, (B, A)), dtype=np.float64)
    div = np.zeros(B, dtype=np.bool_) if diverged is None else np.ascontiguousarray(diverged, dtype=np.bool_)
    r = np.empty((B, A))
    _REWARDS(
        REWARD_MODES.index(mode), REWARD_FORMS.index(form), reference_filter(cfg), cfg.tuning.mode == "literal",
        c64(out.energy), c64(out.nis), c64(out.logdet), c64(out.n_meas), c64(out.rmse), c64(neglog),
        float(nis_target), div, float(penalty), adv_out, r, adv is not None,
    )  # fmt: skip
    return adv_out, r
