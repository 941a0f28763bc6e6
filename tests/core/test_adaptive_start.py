"""Adaptive filters started from a grid cell (``start_cell``, ``"sage-husa@i,j"``) and their setup scan.

Oracle: the numpy linear KF with the Sage-Husa / VB noise estimates of ``test_adaptive.py``,
started from the cell's Q and R instead of the nominal ones.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from mas_rukf_env.agents.adaptive_setup import FACTORS, tune_adaptive

import mas_rukf_env as mre
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.layout import OUT
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.modes import ADAPTIVE_FILTERS, ESTIMATORS
from mas_rukf_env.resolver import resolve

from .test_adaptive import _linear_cfg, _reference, _run


def test_start_cell_is_validated_with_field_and_value() -> None:
    with pytest.raises(ValueError, match=r"vb\.start_cell=\(4, 0\): must be a cell of the 4x4 grid"):
        mre.get_scenario("default/sensor-degradation", vb__start_cell=(4, 0))
    with pytest.raises(ValueError, match=r"SageHusaConfig\.start_cell"):
        mre.get_scenario("default/sensor-degradation", sage_husa__start_cell=(1.5, 0))
    cfg = mre.get_scenario("default/sensor-degradation", aukf__start_cell=[2, 1])
    assert cfg.aukf.start_cell == (2, 1)


@pytest.mark.parametrize("name", ADAPTIVE_FILTERS.names)
def test_init_starts_from_the_cell(name: str) -> None:
    cfg = mre.get_scenario("default/sensor-degradation")
    section = ADAPTIVE_FILTERS[name].config
    cfg_c = replace(cfg, **{section: replace(getattr(cfg, section), start_cell=(2, 1))})
    Qc, Rc = G.cell_matrices(cfg.grid, np.array((2, 1)))
    s = sim.init(
        cfg_c, [make_streams(0), make_streams(1)], adapt=[name, "sage-husa" if name != "sage-husa" else 0]
    )
    np.testing.assert_array_equal(s.Qa[0], np.broadcast_to(Qc, s.Qa[0].shape))
    np.testing.assert_array_equal(s.Ra[0], np.broadcast_to(Rc, s.Ra[0].shape))
    # the other scenario's mode has no start cell: the nominal covariances
    cp = sim.core_params(cfg)
    np.testing.assert_array_equal(s.Ra[1], np.broadcast_to(cp.Rnom, s.Ra[1].shape))
    if name == "vb-akf":  # beta_0 = alpha_0 diag(R_0)
        np.testing.assert_array_equal(
            s.ig[0, :, 1], cfg.vb.alpha0 * np.diag(Rc)[None].repeat(cfg.n_agents, 0)
        )


@pytest.mark.parametrize("est", ["sage-husa", "vb-akf"])
def test_cell_start_equals_the_numpy_reference_started_there(est: str) -> None:
    section = ADAPTIVE_FILTERS[est].config
    cfg = _linear_cfg(plant__horizon=2.0, **{f"{section}__start_cell": (1, 2)})
    first, outs, _ = _run(cfg, est, seed=5)
    assert not outs[-1].diverged[0]
    Q0, R0 = G.cell_matrices(cfg.grid, np.array((1, 2)))
    u = np.concatenate([o.u[0] for o in outs])
    y = np.concatenate([o.y[0] for o in outs])
    mask = np.concatenate([o.y_mask[0] for o in outs])
    xh = np.concatenate([o.x_hat[0] for o in outs])
    for i in range(cfg.n_agents):
        xs, *_ = _reference(
            first.xf[0, i, OUT],
            first.Pf[0, i, OUT],
            Q0,
            R0,
            u[:, i],
            y[:, i],
            mask[:, i],
            cfg.plant.dt,
            est,
            cfg,
        )
        np.testing.assert_allclose(xh[:, i], xs, rtol=1e-9, atol=1e-11)


def test_the_at_name_is_the_config_start() -> None:
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=3.0)
    found = resolve("vb-akf@2,1", cfg)
    assert (found.kind, found.cell, found.compiled) == ("vb-akf", (2, 1), True)
    assert "vb-akf@i,j" in ESTIMATORS
    a = mre.simulate(cfg, "vb-akf@2,1", seed=3)
    b = mre.simulate(replace(cfg, vb=replace(cfg.vb, start_cell=(2, 1))), "vb-akf", seed=3)
    c = mre.simulate(cfg, "vb-akf", seed=3)
    assert a.estimator == "vb-akf@2,1"
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    assert a.x_hat.shape != c.x_hat.shape or not np.array_equal(a.x_hat, c.x_hat)
    with pytest.raises(ValueError, match="outside the 4x4 grid"):
        mre.simulate(cfg, "sage-husa@4,0")
    with pytest.raises(ValueError, match="expected 'aukf@i,j'"):
        mre.simulate(cfg, "aukf@x")


def test_tune_adaptive_scans_training_seeds_only() -> None:
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=2.0)
    with pytest.raises(ValueError, match="20000 is not a training seed"):
        tune_adaptive(cfg, "sage-husa", seeds=[20000])
    with pytest.raises(ValueError, match="must be one of"):
        tune_adaptive(cfg, "rukf")
    st = tune_adaptive(cfg, "sage-husa", seeds=[30000, 30001], factors=(0.9, 0.98), cells=[(0, 3), (2, 1)])
    assert st.field == "b" and st.factor in (0.9, 0.98) and st.cell in ((0, 3), (2, 1))
    assert st.config.sage_husa.start_cell == st.cell and st.config.sage_husa.b == st.factor
    assert [s.cell for s in st.scores[0.9]] == [(0, 3), (2, 1)]
    # the choice is the best key of the scan (survival, then RMSE, then time lost)
    keys = [(s.key[:3], f) for f, sc in st.scores.items() for s in sc]
    assert min(keys)[0] == st.best.key[:3]
    assert set(FACTORS) == set(ADAPTIVE_FILTERS.names)


def test_tune_adaptive_scans_a_banks_switching() -> None:
    cfg = mre.get_scenario("default/sensor-degradation", plant__horizon=1.0)
    st = tune_adaptive(cfg, "imm", seeds=[30000], factors=(0.9, 0.98))
    assert st.field == "stay" and st.factor in (0.9, 0.98) and st.config.bank.stay == st.factor
    assert set(st.scores) == {0.9, 0.98} and st.config.sage_husa == cfg.sage_husa
