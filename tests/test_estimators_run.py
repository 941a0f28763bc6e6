"""Every compiled estimator of the registry (mas_rukf_env.modes.ESTIMATORS) runs through simulate."""

from __future__ import annotations

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.modes import ESTIMATORS


@pytest.mark.parametrize("name", ESTIMATORS.names)
def test_each_registered_estimator_runs_via_simulate(name: str) -> None:
    cfg = mre.get_scenario("default/measurement-outliers", plant__horizon=1.0)
    concrete = name.replace("i,j", "2,1")
    res = mre.simulate(cfg, concrete, seed=0)
    assert res.estimator == concrete
    assert res.x_hat.shape == (100, cfg.n_agents, 4) and np.isfinite(res.x_hat).all()
    if name in ("imm", "mmae"):
        mu = res.extra["model_prob"]
        np.testing.assert_allclose(mu.sum(axis=2), 1.0, atol=1e-12)
