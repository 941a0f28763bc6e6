"""Faults: the delay ring buffer, measurement and link dropouts, fault modes in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mas_rukf_env import get_scenario, simulate
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.faults import delayed_read
from mas_rukf_env.core.rng import make_streams

# --------------------------------------------------------------------------------------------
# (a) delayed_read on the ring buffer
# --------------------------------------------------------------------------------------------

H, A = 8, 3


def _signal(s: float, j: int, q: int) -> float:
    """A known value for step s, agent j, component q (quadratic in s: interpolation shows)."""
    return (q + 1) * s + 0.01 * s * s + 100.0 * j


def _buffer(k: int) -> np.ndarray:
    """The ring buffer as the kernel holds it at step k: slot s % H holds step s for s <= k.

    Slots never written are NaN, so reading one would show.
    """
    hist = np.full((H, A, 4), np.nan)
    for s in range(max(0, k - H + 1), k + 1):
        for j in range(A):
            for q in range(4):
                hist[s % H, j, q] = _signal(s, j, q)
    return hist


def _read(hist: np.ndarray, k: int, lag: float, j: int) -> np.ndarray:
    out = np.full((A, A, 4), np.nan)
    delayed_read(hist[None], 0, k, lag, j, out, 1)  # as the kernel reads it: scenario 0, agent 1
    assert np.isnan(np.delete(out, j, axis=1)).all() and np.isnan(out[[0, 2]]).all()
    return out[1, j]


def _expected(kk: float, j: int) -> np.ndarray:
    """Linear interpolation of the signal between the two integer steps around kk."""
    i0 = math.floor(kk)
    fr = kk - i0
    return np.array(
        [
            (1 - fr) * _signal(i0, j, q) + fr * _signal(i0 + 1, j, q) if fr > 0 else _signal(i0, j, q)
            for q in range(4)
        ]
    )


@pytest.mark.parametrize("k", [H - 1, 37, 64])  # 37 and 64: the buffer has wrapped around
@pytest.mark.parametrize("lag", [0, 1, 2, 5, H - 1])
def test_delayed_read_integer_lag(k: int, lag: int) -> None:
    hist = _buffer(k)
    for j in range(A):
        np.testing.assert_array_equal(
            _read(hist, k, float(lag), j), [_signal(k - lag, j, q) for q in range(4)]
        )


@pytest.mark.parametrize("k", [9, 37, 64])
@pytest.mark.parametrize("lag", [0.25, 0.5, 1.75, 3.3, 6.9, H - 1.5])
def test_delayed_read_fractional_lag(k: int, lag: float) -> None:
    hist = _buffer(k)
    for j in range(A):
        got = _read(hist, k, lag, j)
        np.testing.assert_allclose(got, _expected(k - lag, j), rtol=1e-13)
        # and it lies strictly between the neighbouring steps' values
        lo = [_signal(math.floor(k - lag), j, q) for q in range(4)]
        hi = [_signal(math.floor(k - lag) + 1, j, q) for q in range(4)]
        assert np.all((got > np.minimum(lo, hi)) & (got < np.maximum(lo, hi)))


def test_delayed_read_linear_signal_exact() -> None:
    """For a signal linear in the step the interpolated read is the signal at k - lag."""
    k = 45
    hist = np.full((H, 1, 4), np.nan)
    for s in range(k - H + 1, k + 1):
        hist[s % H, 0, :] = s
    for lag in np.linspace(0.0, H - 1.0, 57):
        np.testing.assert_allclose(_read(hist, k, float(lag), 0), k - lag, rtol=1e-14)


@pytest.mark.parametrize(("k", "lag"), [(0, 0.0), (0, 3.5), (3, 3.0), (3, 5.0), (3, 5.5), (2, 2.4)])
def test_delayed_read_clamps_at_step_zero(k: int, lag: float) -> None:
    hist = _buffer(k)
    for j in range(A):
        np.testing.assert_array_equal(_read(hist, k, lag, j), [_signal(0, j, q) for q in range(4)])


def test_delayed_read_never_reads_the_future() -> None:
    k = 20
    hist = _buffer(k)
    np.testing.assert_array_equal(_read(hist, k, -2.5, 1), [_signal(k, 1, q) for q in range(4)])


# --------------------------------------------------------------------------------------------
# (b) dropout frequencies
# --------------------------------------------------------------------------------------------


def _fixed_choice(cfg, B: int = 1):
    cells = np.broadcast_to(np.array([2, 1]), (B, cfg.n_agents, 2))  # robust to dropouts
    Q, R = G.cell_matrices(cfg.grid, cells)
    return sim.FilterChoice(Q, R, Q, R)


def _run_periods(cfg, n_periods: int, seed: int = 0):
    streams = [make_streams(seed)]
    state = sim.init(cfg, streams)
    choice = _fixed_choice(cfg)
    outs = []
    for _ in range(n_periods):
        state, out = sim.step(state, choice, streams, cfg, run_nominal=False, run_probe=False)
        outs.append(out)
    return state, outs


def _within(frac: float, p: float, n: int, k: float = 4.0) -> bool:
    return abs(frac - p) <= k * math.sqrt(p * (1 - p) / n)


def test_no_dropout_counts_every_measurement_and_message() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    deg = (np.array(cfg.graph.adjacency) > 0).sum(axis=1)
    _, outs = _run_periods(cfg, 10)
    for out in outs:
        assert out.steps[0] == cfg.tuning.period
        np.testing.assert_array_equal(out.n_meas[0], cfg.tuning.period)
        np.testing.assert_array_equal(out.msgs[0], deg * cfg.tuning.period)


def test_measurement_dropout_frequency() -> None:
    p = 0.3
    cfg = get_scenario("default/uncertain-dynamics", measurement__dropout_prob=p)
    state, outs = _run_periods(cfg, 100)
    assert not state.diverged[0]
    steps = sum(int(o.steps[0]) for o in outs)
    got = sum(float(o.n_meas[0].sum()) for o in outs)
    n = steps * cfg.n_agents
    assert steps == 100 * cfg.tuning.period
    assert _within(got / n, 1 - p, n), got / n
    # each agent drops on its own, not all together
    per_agent = np.sum([o.n_meas[0] for o in outs], axis=0) / steps
    assert np.all([_within(f, 1 - p, steps, 5.0) for f in per_agent])
    # the messages are untouched by measurement dropouts
    deg = (np.array(cfg.graph.adjacency) > 0).sum(axis=1)
    np.testing.assert_array_equal(np.sum([o.msgs[0] for o in outs], axis=0), deg * steps)


def test_link_dropout_frequency() -> None:
    p = 0.25
    cfg = get_scenario("default/uncertain-dynamics", fault__link_dropout_prob=p)
    adj = np.array(cfg.graph.adjacency) > 0
    deg = adj.sum(axis=1)
    n_edges = int(adj.sum()) // 2
    state, outs = _run_periods(cfg, 100)
    assert not state.diverged[0]
    steps = sum(int(o.steps[0]) for o in outs)
    assert steps == 100 * cfg.tuning.period
    got = sum(float(o.msgs[0].sum()) for o in outs)
    # one draw per undirected edge and step: both directions of an edge drop together
    frac = got / (deg.sum() * steps)
    assert _within(frac, 1 - p, n_edges * steps), frac
    # measurements are untouched by link dropouts
    np.testing.assert_array_equal(np.sum([o.n_meas[0] for o in outs], axis=0), steps)


# --------------------------------------------------------------------------------------------
# (c) fault modes change the loop
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def no_fault():
    return simulate(get_scenario("default/uncertain-dynamics"), "fixed:1,2", seed=0)


def _finite(res) -> bool:
    return all(np.all(np.isfinite(getattr(res, f))) for f in ("x", "x_hat", "u", "rmse", "tracking", "aem"))


@pytest.mark.parametrize("mode", ["delay", "uncertainty", "phase"])
def test_fault_modes_run_and_differ(no_fault, mode: str) -> None:
    cfg = get_scenario("default/uncertain-dynamics", fault__mode=mode)
    res = simulate(cfg, "fixed:1,2", seed=0)
    assert _finite(res)
    assert len(res.t) > 1000
    n = min(len(res.t), len(no_fault.t))
    if mode == "delay":
        # the buffer starts filled with the initial estimates: a delayed read changes nothing
        # in the first step, only later
        np.testing.assert_array_equal(res.x[0], no_fault.x[0])
    # same seed and noise, different trajectories
    assert not np.allclose(res.x[:n], no_fault.x[:n])
    assert np.abs(res.u[:n] - no_fault.u[:n]).max() > 1e-3


def test_delay_run_tracks_with_a_fixed_cell() -> None:
    """A real delay leaves a tracking offset (AEM near 1 per the design notes) but no divergence."""
    res = simulate(get_scenario("default/comm-delay"), "fixed:1,2", seed=0)
    assert not res.diverged
    assert _finite(res)
    assert res.window_rms("rmse", 15, 50) < 0.1


def test_delay_buffer_long_enough() -> None:
    cfg = get_scenario("default/comm-delay")
    cp = sim.core_params(cfg)
    assert cp.n_hist * cfg.plant.dt > cfg.fault.max_delay
    assert cfg.fault.max_delay == pytest.approx(0.5)


def _dyn_cfg(ds: float, **overrides):
    from mas_rukf_env.envs.base import make_config

    return make_config(
        "default/uncertain-dynamics", True, "test", randomization__dynamics_scale_test=(ds, ds), **overrides
    )


def test_dynamics_scale_zero_is_a_plant_without_fault_and_disturbance() -> None:
    """ds scales the true plant's deviation from Table 1 row 1 and its disturbance: at ds = 0
    the episode equals one whose Table 1 rows all equal row 1 and whose disturbance is off."""
    import mas_rukf_env as mre

    row1 = tuple([tuple(mre.get_scenario("default/uncertain-dynamics").plant.f_gains[0])] * 4)
    a = mre.simulate(_dyn_cfg(0.0), "fixed:2,2", seed=4)
    b = mre.simulate(_dyn_cfg(1.0, plant__f_gains=row1, plant__disturbance_amp=0.0), "fixed:2,2", seed=4)
    c = mre.simulate(_dyn_cfg(1.0), "fixed:2,2", seed=4)
    assert a.extra["dynamics_scale"] == 0.0 and c.extra["dynamics_scale"] == 1.0
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)
    # the scale changes the plant only, never the episode's noise draws
    np.testing.assert_array_equal(a.extra["R_true"], c.extra["R_true"])


def test_dynamics_scale_is_drawn_from_the_split_range() -> None:
    from mas_rukf_env.core import sim
    from mas_rukf_env.core.rng import make_streams
    from mas_rukf_env.envs.base import make_config

    test = make_config("default/uncertain-dynamics", True, "test")
    train = make_config("default/uncertain-dynamics", True, "train")
    ds = sim.init(test, [make_streams(s) for s in range(200)]).dynamics_scale
    lo, hi = test.randomization.dynamics_scale_test
    assert np.all((ds >= lo) & (ds <= hi)) and ds.std() > 0.2 * (hi - lo)
    assert np.all(sim.init(train, [make_streams(s) for s in range(20)]).dynamics_scale == 1.0)
