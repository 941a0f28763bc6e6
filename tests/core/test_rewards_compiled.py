"""The env's compiled rewards (``rewards.period_rewards``) against the rules they twin:
``probe_advantage`` + ``period_reward`` + the divergence penalty, bit for bit, for every reward
mode, advantage form and wiring, with unmeasured agents, diverged scenarios and non-finite
filter outputs (a diverging filter reports +-1e12, inf or nan)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mas_rukf_env import get_scenario
from mas_rukf_env.core.rewards import (
    REWARD_FORMS,
    REWARD_MODES,
    period_reward,
    period_rewards,
    probe_advantage,
)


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
        want_adv = probe_advantage(out, cfg)  # type: ignore[arg-type]
        want = period_reward(mode, out, cfg, want_adv, 1.7)  # type: ignore[arg-type]
    want = np.where(out.diverged[:, None], -10.0, want)
    adv, r = period_rewards(mode, out, cfg, 1.7, -10.0)  # type: ignore[arg-type]
    np.testing.assert_array_equal(adv, want_adv)
    np.testing.assert_array_equal(r, want)
    # assert_array_equal takes -0.0 for 0.0 and nan for nan: compare the bits too
    assert adv.tobytes() == np.asarray(want_adv, dtype=np.float64).tobytes()
    assert r.tobytes() == want.tobytes()


def test_period_rewards_rejects_an_unknown_mode() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    with pytest.raises(ValueError, match="reward_mode='bogus'"):
        period_rewards("bogus", _outputs(0), cfg, 2.0, -10.0)  # type: ignore[arg-type]
