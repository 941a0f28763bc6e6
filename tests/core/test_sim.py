"""The closed loop: batching, determinism, convergence, divergence handling, AUKF, sync_filter."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mas_rukf_env import get_scenario, simulate
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.layout import NOM, OUT, PROBE, ST_BOUND, ST_NONFINITE
from mas_rukf_env.core.rng import make_streams

STATE_FIELDS = list(sim.SimState._fields)
RECORDS = ("x", "x_hat", "u", "y", "y_mask", "vscale", "wscale")
# every array PeriodOutput reports (taken from the dataclass, so new fields are covered too)
OUT_ARRAYS = [f.name for f in dataclasses.fields(sim.PeriodOutput) if f.name not in RECORDS]


def _cell_choice(cfg, out_cells: np.ndarray, probe_cells: np.ndarray) -> sim.FilterChoice:
    Qo, Ro = G.cell_matrices(cfg.grid, out_cells)
    Qp, Rp = G.cell_matrices(cfg.grid, probe_cells)
    return sim.FilterChoice(Qo, Ro, Qp, Rp)


def _assert_state_equal(a: sim.SimState, b: sim.SimState) -> None:
    for name in STATE_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)


# --------------------------------------------------------------------------------------------
# (a) a batch is the same as a loop of batches of one
# --------------------------------------------------------------------------------------------


def test_batched_equals_looped() -> None:
    cfg = get_scenario(
        "default/uncertain-dynamics",
        measurement__dropout_prob=0.1,
        fault__link_dropout_prob=0.1,
        fault__mode="delay",
        randomization__enabled=True,
        filter__consensus_gain=0.01,
    )
    seeds = [0, 11, 222, 3333]
    B, A = len(seeds), cfg.n_agents
    C, D = cfg.grid.shape
    n_periods = 25
    rng = np.random.default_rng(99)
    out_cells = rng.integers(0, [C, D], size=(n_periods, B, A, 2))
    probe_cells = rng.integers(0, [C, D], size=(n_periods, B, A, 2))
    aukf = [False, True, False, False]

    streams = [make_streams(s) for s in seeds]
    state = sim.init(cfg, streams, aukf=aukf)
    outs = []
    for p in range(n_periods):
        state = sim.sync_filter(state, PROBE, OUT)
        state, out = sim.step(
            state, _cell_choice(cfg, out_cells[p], probe_cells[p]), streams, cfg, record=True
        )
        outs.append(out)
    # the scenarios really are different (seeds, domain randomisation, choices)
    assert not np.allclose(state.x[0], state.x[1])
    assert len({float(q) for q in state.R_true[:, 0, 0]}) == B

    for b, seed in enumerate(seeds):
        st1 = [make_streams(seed)]
        s1 = sim.init(cfg, st1, aukf=aukf[b])
        for p in range(n_periods):
            s1 = sim.sync_filter(s1, PROBE, OUT)
            s1, o1 = sim.step(
                s1,
                _cell_choice(cfg, out_cells[p, b : b + 1], probe_cells[p, b : b + 1]),
                st1,
                cfg,
                record=True,
            )
            for name in [*OUT_ARRAYS, *RECORDS]:
                full = getattr(outs[p], name)
                one = getattr(o1, name)
                ref = full if name == "t" else full[b : b + 1]
                np.testing.assert_array_equal(one, ref, err_msg=f"{name} b={b} p={p}", strict=True)
        _assert_state_equal(s1, state.take([b]))


# --------------------------------------------------------------------------------------------
# (b) determinism
# --------------------------------------------------------------------------------------------

RESULT_ARRAYS = [
    "t",
    "x",
    "x_hat",
    "u",
    "x0",
    "aem",
    "rem",
    "aem_true",
    "rem_true",
    "rmse",
    "tracking",
    "cells",
    "probe_cells",
    "rewards",
    "nis",
    "nees",
    "q_table",
]


def test_same_seed_bit_identical_different_seed_differs() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    a = simulate(cfg, "rukf", seed=5)
    b = simulate(cfg, "rukf", seed=5)
    c = simulate(cfg, "rukf", seed=6)
    for name in RESULT_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    assert a.diverged == b.diverged
    assert (a.t_div == b.t_div) or (math.isnan(a.t_div) and math.isnan(b.t_div))
    n = min(len(a.t), len(c.t))
    assert not np.array_equal(a.x[:n], c.x[:n])
    assert not np.array_equal(a.probe_cells, c.probe_cells)


def test_step_is_pure() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0)]
    s0 = sim.init(cfg, streams)
    before = s0.copy()
    cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
    s1, _ = sim.step(s0, _cell_choice(cfg, cells, cells), streams, cfg)
    _assert_state_equal(s0, before)
    assert s1.k[0] == cfg.tuning.period and s0.k[0] == 0
    assert not np.array_equal(s1.x, s0.x)


def test_step_validates_shapes() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0)]
    s = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
    good = _cell_choice(cfg, cells, cells)
    with pytest.raises(ValueError, match="streams"):
        sim.step(s, good, streams * 2, cfg)
    with pytest.raises(ValueError, match="Q_out"):
        sim.step(s, dataclasses.replace(good, Q_out=good.Q_out[:, :3]), streams, cfg)
    with pytest.raises(ValueError, match="R_probe"):
        sim.step(s, dataclasses.replace(good, R_probe=np.zeros((1, cfg.n_agents, 3, 3))), streams, cfg)


# --------------------------------------------------------------------------------------------
# (c) the working default: a tuned cell converges, the nominal UKF loses the plant
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cell", ["fixed:2,1", "fixed:1,2"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tuned_fixed_cell_converges(cell: str, seed: int) -> None:
    res = simulate(get_scenario("default/uncertain-dynamics"), cell, seed=seed)
    assert not res.diverged
    assert len(res.t) == 5000
    assert res.window_rms("rmse", 15, 50) < 0.1
    assert res.window_rms("tracking", 15, 50) < 0.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nominal_ukf_loses_the_plant(seed: int) -> None:
    res = simulate(get_scenario("default/uncertain-dynamics"), "nominal", seed=seed)
    assert res.diverged
    assert 5.0 < res.t_div < 15.0
    assert res.t[-1] == pytest.approx(res.t_div)
    assert math.isnan(res.window_rms("rmse", 15, 50))


# --------------------------------------------------------------------------------------------
# (d) NaN never leaves the core
# --------------------------------------------------------------------------------------------


def _assert_output_finite(out: sim.PeriodOutput, record: bool = True) -> None:
    for name in [*OUT_ARRAYS, *RECORDS]:
        v = getattr(out, name)
        if name == "t_div":
            # nan while running, by contract; a time once diverged
            assert np.array_equal(np.isnan(v), ~out.diverged)
            continue
        if name in RECORDS and not record:
            assert v is None
            continue
        assert v is not None
        assert np.all(np.isfinite(v)), name


@pytest.mark.parametrize(
    ("overrides", "bit"),
    [
        ({"plant__Q_true": [1e2] * 4}, ST_BOUND),  # kicked out of the bound
        ({"plant__Q_true": [1e100] * 4, "plant__divergence_bound": 1e300}, ST_NONFINITE),  # overflow
        ({"plant__divergence_bound": 1.0}, ST_BOUND),  # starts outside a tiny bound
    ],
)
def test_divergence_is_flagged_and_sanitised(overrides, bit) -> None:
    cfg = get_scenario("default/uncertain-dynamics", **overrides)
    streams = [make_streams(0), make_streams(1)]
    state = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (2, cfg.n_agents, 2))
    choice = _cell_choice(cfg, cells, cells)
    seen_div = np.zeros(2, dtype=bool)
    for _ in range(5):
        state, out = sim.step(state, choice, streams, cfg, record=True)
        _assert_output_finite(out)
        np.testing.assert_array_equal(out.newly_diverged, out.diverged & ~seen_div)
        seen_div |= out.diverged
        if seen_div.all():
            break
    assert seen_div.all()
    assert np.all(state.diverged)
    assert np.all(state.status & bit)
    assert np.all(np.isfinite(state.t_div))
    np.testing.assert_array_equal(out.t_div, state.t_div)
    # the step counter stops at the divergence
    np.testing.assert_allclose(state.k * cfg.plant.dt, state.t_div, rtol=1e-12)
    assert np.all(state.t_div > 0)

    # stepping a diverged state changes nothing and reports nothing
    frozen = state.copy()
    s2, o2 = sim.step(state, choice, streams, cfg, record=True)
    _assert_state_equal(s2, frozen)
    _assert_output_finite(o2)
    np.testing.assert_array_equal(o2.steps, 0)
    assert o2.diverged.all() and not o2.newly_diverged.any()
    np.testing.assert_array_equal(o2.energy, 0.0)
    np.testing.assert_array_equal(o2.n_meas, 0.0)


def test_tiny_bound_diverges_in_first_step() -> None:
    cfg = get_scenario("default/uncertain-dynamics", plant__divergence_bound=1.0)
    res = simulate(cfg, "fixed:2,1", seed=0)
    assert res.diverged
    assert res.t_div == pytest.approx(cfg.plant.dt)
    assert len(res.t) == 1


def test_injected_nan_estimate_is_caught() -> None:
    """A non-finite output estimate inside the state is flagged, and the outputs stay finite."""
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0), make_streams(1)]
    state = sim.init(cfg, streams)
    state.xf[1, 2, OUT, 0] = np.nan
    cells = np.broadcast_to(np.array([2, 1]), (2, cfg.n_agents, 2))
    state, out = sim.step(state, _cell_choice(cfg, cells, cells), streams, cfg, record=True)
    _assert_output_finite(out)
    np.testing.assert_array_equal(out.diverged, [False, True])
    assert state.status[1] & ST_NONFINITE
    assert out.t_div[1] == pytest.approx(cfg.plant.dt)
    np.testing.assert_array_equal(out.steps, [cfg.tuning.period, 1])


# --------------------------------------------------------------------------------------------
# (e) the AUKF
# --------------------------------------------------------------------------------------------


def test_aukf_runs_finite_and_adapts() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    res = simulate(cfg, "aukf", seed=0)
    nom = simulate(cfg, "nominal", seed=0)
    for name in ["x", "x_hat", "u", "rmse", "tracking", "aem", "rem", "nis", "nees"]:
        assert np.all(np.isfinite(getattr(res, name))), name
    assert len(res.t) > 100
    n = min(len(res.t), len(nom.t))
    assert not np.allclose(res.x_hat[:n], nom.x_hat[:n])

    # at the core level: after a full window the noise estimates have moved off the nominal ones
    streams = [make_streams(0)]
    state = sim.init(cfg, streams, aukf=True)
    cp = sim.core_params(cfg)
    A = cfg.n_agents
    Q = np.broadcast_to(cp.Qnom, (1, A, 4, 4))
    R = np.broadcast_to(cp.Rnom, (1, A, 2, 2))
    choice = sim.FilterChoice(Q, R, Q, R)
    n_per = cfg.aukf.window // cfg.tuning.period + 2
    for _ in range(n_per):
        state, out = sim.step(state, choice, streams, cfg, run_nominal=False, run_probe=False)
        _assert_output_finite(out, record=False)
    assert not state.diverged[0]
    np.testing.assert_array_equal(state.wcount, n_per * cfg.tuning.period)
    assert not np.allclose(state.Ra[0], cp.Rnom)
    assert not np.allclose(state.Qa[0], cp.Qnom)
    assert np.all(np.diagonal(state.Ra[0], axis1=-2, axis2=-1) > 0)
    assert np.all(np.diagonal(state.Qa[0], axis1=-2, axis2=-1) > 0)
    assert np.all((state.fade >= 1.0) & (state.fade <= cfg.aukf.fading_max))
    assert np.all(np.isfinite(state.xf)) and np.all(np.isfinite(state.Pf))


# --------------------------------------------------------------------------------------------
# (f) sync_filter
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("dst", "src"), [(PROBE, OUT), (PROBE, NOM), (NOM, OUT)])
def test_sync_filter_copies_the_right_filter(dst: int, src: int) -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0), make_streams(1)]
    state = sim.init(cfg, streams)
    rng = np.random.default_rng(0)
    state.xf[:] = rng.standard_normal(state.xf.shape)
    state.Pf[:] = rng.standard_normal(state.Pf.shape)
    before = state.copy()
    out = sim.sync_filter(state, dst, src)
    _assert_state_equal(state, before)  # the input is not modified
    np.testing.assert_array_equal(out.xf[:, :, dst], before.xf[:, :, src])
    np.testing.assert_array_equal(out.Pf[:, :, dst], before.Pf[:, :, src])
    for f in {NOM, PROBE, OUT} - {dst}:
        np.testing.assert_array_equal(out.xf[:, :, f], before.xf[:, :, f])
        np.testing.assert_array_equal(out.Pf[:, :, f], before.Pf[:, :, f])
    assert not np.shares_memory(out.xf, state.xf)
    for name in set(STATE_FIELDS) - {"xf", "Pf"}:
        np.testing.assert_array_equal(getattr(out, name), getattr(before, name))


@pytest.mark.parametrize("rows", [np.array([2, 0]), np.array([True, False, True, False])])
def test_sync_filter_rows_in_place(rows: np.ndarray) -> None:
    """``rows`` (indices or a mask) copies only those scenarios; ``inplace`` changes the input."""
    cfg = get_scenario("default/uncertain-dynamics")
    state = sim.init(cfg, [make_streams(s) for s in range(4)])
    rng = np.random.default_rng(1)
    state.xf[:] = rng.standard_normal(state.xf.shape)
    state.Pf[:] = rng.standard_normal(state.Pf.shape)
    before = state.copy()
    out = sim.sync_filter(state, PROBE, NOM, inplace=True, rows=rows)
    assert out.xf is state.xf and out.Pf is state.Pf
    picked = {0, 2}
    for b in range(4):
        src = NOM if b in picked else PROBE
        np.testing.assert_array_equal(out.xf[b, :, PROBE], before.xf[b, :, src])
        np.testing.assert_array_equal(out.Pf[b, :, PROBE], before.Pf[b, :, src])
        for f in (NOM, OUT):
            np.testing.assert_array_equal(out.xf[b, :, f], before.xf[b, :, f])


def test_init_shapes_and_consistency() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(s) for s in range(3)]
    st = sim.init(cfg, streams)
    A = cfg.n_agents
    assert st.batch_size == 3
    assert st.x.shape == (3, A, 4) and st.xf.shape == (3, A, 3, 4) and st.Pf.shape == (3, A, 3, 4, 4)
    np.testing.assert_array_equal(st.x[0], np.array(cfg.plant.x_init))
    # the three filters start from the same sampled estimate, different per seed
    np.testing.assert_array_equal(st.xf[:, :, 0], st.xf[:, :, 2])
    assert not np.array_equal(st.xf[0], st.xf[1])
    assert not np.array_equal(st.xf[0, :, 0], st.x[0])
    np.testing.assert_allclose(np.einsum("bij,bkj->bik", st.LQ, st.LQ), st.Q_true, atol=1e-280)
    np.testing.assert_allclose(np.einsum("bij,bkj->bik", st.LR, st.LR), st.R_true, rtol=1e-12)
    assert not st.diverged.any() and np.all(np.isnan(st.t_div))


# --------------------------------------------------------------------------------------------
# period outputs against the recorded trajectories, and the metrics
# --------------------------------------------------------------------------------------------


def test_period_rmse_matches_records() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(3), make_streams(4)]
    state = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (2, cfg.n_agents, 2))
    choice = _cell_choice(cfg, cells, cells)
    for _ in range(3):
        state, out = sim.step(state, choice, streams, cfg, record=True)
        se = ((out.x[..., :2] - out.x_hat[..., :2]) ** 2).sum(-1)  # (B, T, A)
        np.testing.assert_allclose(out.rmse, np.sqrt(se.mean(axis=1)), rtol=1e-12)
        np.testing.assert_allclose(out.t, (np.arange(cfg.tuning.period) + 1) * cfg.plant.dt)
        assert np.all(out.nees > 0) and np.all(out.nis[..., OUT] > 0)
        # the side filters were not run in a fixed-cell simulate(), but they are here
        assert np.all(out.energy > 0)
    # the records continue the state
    np.testing.assert_array_equal(out.x[:, -1], state.x)
    np.testing.assert_array_equal(out.x_hat[:, -1], state.xf[:, :, OUT])


def test_skipped_side_filters_report_nothing() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0)]
    state = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
    s1, out = sim.step(
        state, _cell_choice(cfg, cells, cells), streams, cfg, run_nominal=False, run_probe=False
    )
    np.testing.assert_array_equal(out.energy[..., NOM], 0.0)
    np.testing.assert_array_equal(out.energy[..., PROBE], 0.0)
    assert np.all(out.energy[..., OUT] > 0)
    np.testing.assert_array_equal(s1.xf[:, :, NOM], state.xf[:, :, NOM])
    np.testing.assert_array_equal(s1.xf[:, :, PROBE], state.xf[:, :, PROBE])


def test_metrics_closed_forms() -> None:
    from mas_rukf_env.core import metrics as M

    x0, dx0 = M.leader(np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(x0, [[0.5, 0.0], [0.0, 0.5]], atol=1e-15)
    np.testing.assert_allclose(dx0, [[0.0, 0.5], [-0.5, 0.0]], atol=1e-15)
    pos = np.array([[[3.0, 4.0, 9.0, 9.0], [0.0, 0.0, 1.0, 1.0], [0.0, 1.0, 0.0, 0.0]]])  # (1, 3, 4)
    lead = np.array([[0.0, 0.0]])
    assert M.aem(pos, lead)[0] == pytest.approx(math.sqrt(25 + 0 + 1))
    # pairs: |p0-p1|^2 = 25, |p0-p2|^2 = 9 + 9 = 18, |p1-p2|^2 = 1
    assert M.rem(pos)[0] == pytest.approx(math.sqrt(25 + 18 + 1))
    assert M.tracking_error(pos, lead)[0] == pytest.approx(math.sqrt(26 / 3))
    hat = pos.copy()
    hat[0, 0, :2] = [3.0, 5.0]
    assert M.rmse(pos, hat)[0] == pytest.approx(math.sqrt(1 / 3))


def test_horizon_end_stops_the_clock() -> None:
    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=0.5)
    streams = [make_streams(0)]
    state = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
    choice = _cell_choice(cfg, cells, cells)
    for p in range(cfg.n_periods):
        state, out = sim.step(state, choice, streams, cfg)
        assert out.steps[0] == cfg.tuning.period and state.k[0] == (p + 1) * cfg.tuning.period
    before = state.copy()
    state, out = sim.step(state, choice, streams, cfg)
    assert out.steps[0] == 0 and not out.diverged[0]
    np.testing.assert_array_equal(out.n_meas, 0.0)
    _assert_state_equal(state, before)
    res = simulate(cfg, "rukf", seed=0)
    assert len(res.t) == 50 and res.cells.shape == (5, cfg.n_agents, 2)


def test_take_and_put_sub_batches() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    full = sim.init(cfg, [make_streams(s) for s in range(3)])
    one = sim.init(cfg, [make_streams(7)])
    sub = full.take([1])
    _assert_state_equal(sub, sim.init(cfg, [make_streams(1)]))
    merged = full.put([1], one)
    _assert_state_equal(merged.take([1]), one)
    _assert_state_equal(merged.take([0, 2]), full.take([0, 2]))
    assert not np.array_equal(full.xf[1], one.xf[0])  # put did not modify full


def test_received_estimates_are_carried_only_when_links_drop() -> None:
    """Without link dropouts the state holds no (A, A) buffer of received estimates, and
    carrying one anyway (the dropout path) gives the same bits: every step reads afresh."""
    cfg = get_scenario("default/comm-delay")
    drop = get_scenario("default/comm-delay", fault__link_dropout_prob=0.2)
    B, A = 2, cfg.n_agents
    assert sim.init(drop, [make_streams(s) for s in range(B)]).recv.shape == (B, A, A, 4)
    s0 = sim.init(cfg, [make_streams(s) for s in range(B)])
    assert s0.recv.shape == (B, 0, 0, 4)
    full = s0._replace(recv=np.repeat(s0.xf[:, None, :, OUT], A, axis=1))
    rng = np.random.default_rng(3)
    runs = []
    for state in (s0, full):
        streams = [make_streams(s) for s in range(B)]
        for _ in range(12):
            cells = rng.integers(0, cfg.grid.shape, size=(B, A, 2))
            state, out = sim.step(state, _cell_choice(cfg, cells, cells), streams, cfg)
        runs.append((state, out))
        rng = np.random.default_rng(3)
    for name in STATE_FIELDS:
        if name != "recv":
            np.testing.assert_array_equal(getattr(runs[0][0], name), getattr(runs[1][0], name), err_msg=name)
    np.testing.assert_array_equal(runs[0][1].energy, runs[1][1].energy)
    assert runs[0][1].msgs.sum() > 0


def test_init_adapt_takes_the_registry_codes_and_names() -> None:
    """``adapt=`` accepts ADAPTIVE_FILTERS' names and codes (and ADAPT_NONE); others fail."""
    cfg = get_scenario("default/uncertain-dynamics")
    streams = [make_streams(0), make_streams(1)]
    st = sim.init(cfg, streams, adapt=["vb-akf", 0])
    assert st.adapt.tolist() == [sim.ADAPT_MODES["vb-akf"], 0]
    assert (
        sim.init(cfg, streams, adapt=sim.ADAPT_MODES["aukf"]).adapt.tolist() == [sim.ADAPT_MODES["aukf"]] * 2
    )
    with pytest.raises(ValueError, match="ADAPT_"):
        sim.init(cfg, streams, adapt=[0, 9])
    with pytest.raises(ValueError, match="not an adaptive filter; one of"):
        sim.init(cfg, streams, adapt="kalman-magic")
