"""The compiled rewards (``rewards.period_rewards``, and ``probe_advantage`` / ``period_reward``
that run the same pass) against numpy oracles of the rules (this file's ``_np_*``: the numpy
implementation of the earlier releases), bit for bit, for every reward mode, advantage form and
wiring, with unmeasured agents, diverged scenarios and non-finite filter outputs (a diverging
filter reports +-1e12, inf or nan)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mas_rukf_env import get_scenario
from mas_rukf_env.core.layout import OUT, PROBE
from mas_rukf_env.core.rewards import (
    LOG_CLIP,
    REWARD_CLIP,
    REWARD_FORMS,
    REWARD_MODES,
    clip_nonfinite,
    period_reward,
    period_rewards,
    probe_advantage,
    reference_filter,
)

_ENERGY_TINY = 1e-30
_TINY = 1e-300


def _libm_log(x: float) -> float:
    """libm's log with its IEEE results where Python's math.log raises (nan, -inf)."""
    if x > 0.0 or math.isnan(x):
        return math.log(x)
    return -math.inf if x == 0.0 else math.nan


def _np_log_ratio(ref: float, g: float) -> float:
    """rewards.log_ratio, element by element."""
    return min(max(_libm_log(ref + _TINY) - _libm_log(g + _TINY), -LOG_CLIP), LOG_CLIP)


def _np_probe_advantage(out, cfg, form=None):  # type: ignore[no-untyped-def]
    """The numpy oracle of probe_advantage."""
    form = form or cfg.tuning.reward
    ref_f = reference_filter(cfg)
    if form == "nll":
        d = np.clip(out.nll[..., ref_f] - out.nll[..., PROBE], -LOG_CLIP, LOG_CLIP)
        return np.where(out.n_meas > 0, d, 0.0)
    ref = out.energy[..., ref_f]
    g = out.energy[..., PROBE]
    if form == "paper":
        r = ref - g
    else:  # log-ratio, libm's log element by element (as the compiled rules)
        r = np.vectorize(_np_log_ratio, otypes=[np.float64])(ref, g)
    return np.where(out.n_meas > 0, r, 0.0)


def _np_period_reward(mode, out, cfg, adv, nis_target=2.0):  # type: ignore[no-untyped-def]
    """The numpy oracle of period_reward."""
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
    else:  # error
        r = -out.rmse
    return np.minimum(np.maximum(clip_nonfinite(r, REWARD_CLIP), -REWARD_CLIP), REWARD_CLIP)


@dataclasses.dataclass
class _Out:
    """The fields of a PeriodOutput the reward rules read."""

    energy: np.ndarray
    nis: np.ndarray
    logdet: np.ndarray
    n_meas: np.ndarray
    rmse: np.ndarray
    diverged: np.ndarray

    @property
    def nll(self) -> np.ndarray:
        return self.nis + self.logdet


def _outputs(seed: int, n: int = 11, A: int = 6) -> _Out:
    rng = np.random.default_rng(seed)
    energy = rng.lognormal(0.0, 3.0, (n, A, 3))
    nis = rng.lognormal(0.0, 1.0, (n, A, 3))
    logdet = rng.normal(-5.0, 4.0, (n, A, 3))
    n_meas = rng.integers(0, 4, (n, A)).astype(np.float64)
    rmse = rng.lognormal(-2.0, 1.0, (n, A))
    # what a diverging filter reports, and an energy of exactly 0 (log of the tiny floor)
    energy[0, 0] = [1e12, 0.0, np.inf]
    energy[0, 1] = [np.nan, 1.0, 0.0]
    nis[1, 0] = [np.inf, -np.inf, np.nan]
    logdet[1, 1] = [np.nan, 1e12, -1e12]
    rmse[2, :2] = [np.inf, np.nan]
    n_meas[:2] = 2.0  # the non-finite rows are measured
    n_meas[2, 2:] = 0.0
    energy[3] = 1e300  # a paper-form difference of two huge energies
    energy[3, :, 1] = -1e300
    return _Out(energy, nis, logdet, n_meas, rmse, rng.random(n) < 0.3)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("wiring", ["safe", "literal"])
@pytest.mark.parametrize("form", REWARD_FORMS)
@pytest.mark.parametrize("mode", REWARD_MODES)
def test_period_rewards_is_the_numpy_rules(mode: str, form: str, wiring: str, seed: int) -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    cfg = dataclasses.replace(cfg, tuning=dataclasses.replace(cfg.tuning, mode=wiring, reward=form))
    out = _outputs(seed)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        want_adv = _np_probe_advantage(out, cfg)
        want_r = _np_period_reward(mode, out, cfg, want_adv, 1.7)
    want = np.where(out.diverged[:, None], -10.0, want_r)
    adv, r = period_rewards(mode, out, cfg, 1.7, -10.0)  # type: ignore[arg-type]
    np.testing.assert_array_equal(adv, want_adv)
    np.testing.assert_array_equal(r, want)
    # assert_array_equal takes -0.0 for 0.0 and nan for nan: compare the bits too
    assert adv.tobytes() == np.asarray(want_adv, dtype=np.float64).tobytes()
    assert r.tobytes() == want.tobytes()
    # the public single rules run the same pass
    assert probe_advantage(out, cfg).tobytes() == adv.tobytes()  # type: ignore[arg-type]
    assert period_reward(mode, out, cfg, want_adv, 1.7).tobytes() == want_r.tobytes()  # type: ignore[arg-type]
    for other in REWARD_FORMS:  # another form than the config's, and period_reward of its advantage
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            want_o = _np_probe_advantage(out, cfg, other)
        got_o = probe_advantage(out, cfg, other)  # type: ignore[arg-type]
        assert got_o.tobytes() == np.asarray(want_o, dtype=np.float64).tobytes()
        got_r = period_reward("innovation", out, cfg, want_o)  # type: ignore[arg-type]
        assert got_r.tobytes() == _np_period_reward("innovation", out, cfg, want_o).tobytes()


def test_period_rewards_rejects_an_unknown_mode() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    with pytest.raises(ValueError, match="reward_mode='bogus'"):
        period_rewards("bogus", _outputs(0), cfg, 2.0, -10.0)  # type: ignore[arg-type]
