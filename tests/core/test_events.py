"""Noise events within an episode (config.EventsConfig): schedules, streams, the kernel's use of them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.config import EventsConfig, RandomizationConfig
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.rng import SOURCES, make_streams
from mas_rukf_env.scenarios import list_scenarios

EVENT_PRESETS = ("default/sensor-degradation", "default/measurement-outliers", "default/process-bursts")
# events early and short enough for a 4 s episode
EARLY = {"events__event_earliest": 0.5, "plant__horizon": 4.0}


def _loop(cfg, seed: int = 3, periods: int = 40):
    """A fixed-cell closed loop of ``periods`` periods: states, the final stream states, events."""
    streams = [make_streams(seed)]
    st = sim.init(cfg, streams)
    Q, R = G.cell_matrices(cfg.grid, np.ones((1, cfg.n_agents, 2), dtype=np.int64))
    xs = []
    for _ in range(periods):
        st, _ = sim.step(st, sim.FilterChoice(Q, R, Q, R), streams, cfg, run_nominal=False, run_probe=False)
        xs.append(st.x.copy())
    rng = {s: getattr(streams[0], s).bit_generator.state for s in SOURCES}
    return np.array(xs), rng, st


def test_existing_presets_have_no_events_and_new_ones_both_measurement_models() -> None:
    names = list_scenarios()
    for name in names:
        cfg = mre.get_scenario(name)
        bench = tuple(p.replace("default/", "bench/") for p in EVENT_PRESETS)
        assert cfg.events.enabled == any(name.startswith(p) for p in (*EVENT_PRESETS, *bench)), name
        if not cfg.events.enabled:
            st = sim.init(cfg, [make_streams(0)])
            assert st.vscale.shape == st.wscale.shape == (1, 1, 1)
    for p in EVENT_PRESETS:
        assert p in names and p + "+range-bearing" in names
        rb = mre.get_scenario(p + "+range-bearing")
        assert rb.measurement.model == "range-bearing" and rb.events == mre.get_scenario(p).events


@pytest.mark.parametrize("name", EVENT_PRESETS)
def test_events_draw_only_from_their_stream_and_act(name: str) -> None:
    """Turning the events on shifts no other stream and leaves the first step's draws alone."""
    on = mre.get_scenario(name, **EARLY)
    off = dataclasses.replace(on, events=EventsConfig())
    x_on, rng_on, st_on = _loop(on)
    x_off, rng_off, _ = _loop(off)
    for s in SOURCES:
        if s != "events":
            assert rng_on[s] == rng_off[s], s
    assert rng_on["events"] != rng_off["events"]
    assert (st_on.vscale != 1).any() or (st_on.wscale != 1).any()
    assert not np.array_equal(x_on, x_off)  # the events act on the loop


def test_unit_factor_events_are_bit_identical_to_none() -> None:
    """Windows with factor 1 multiply the noise by exactly 1: nothing else changes."""
    on = mre.get_scenario(
        "default/sensor-degradation",
        events__degradation_factor=(1.0, 1.0),
        events__burst_windows=2,
        events__burst_factor=(1.0, 1.0),
        **EARLY,
    )
    off = dataclasses.replace(on, events=EventsConfig())
    x_on, _, st = _loop(on)
    x_off, _, _ = _loop(off)
    assert st.vscale.shape[1] > 1 and st.wscale.shape[1] > 1  # the multiplier path did run
    np.testing.assert_array_equal(x_on, x_off)


@pytest.mark.parametrize("which", ["vscale", "wscale"])
def test_kernel_multiplies_the_noise_std(which: str) -> None:
    """A constant multiplier c of the measurement (process) noise equals c * L_R (c * L_Q)."""
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0)
    c = 3.0
    s0 = sim.init(cfg, [make_streams(5)])
    N, A = cfg.plant.n_steps, cfg.n_agents
    scaled = s0._replace(**{which: np.full((1, N, A), c)})
    fact = "LR" if which == "vscale" else "LQ"
    direct = s0._replace(**{fact: c * getattr(s0, fact)})
    Q, R = G.cell_matrices(cfg.grid, np.ones((1, A, 2), dtype=np.int64))
    ch = sim.FilterChoice(Q, R, Q, R)
    sa, sb, s_ref = scaled, direct, s0
    streams = [[make_streams(5)] for _ in range(3)]
    for _ in range(20):
        sa, _ = sim.step(sa, ch, streams[0], cfg)
        sb, _ = sim.step(sb, ch, streams[1], cfg)
        s_ref, _ = sim.step(s_ref, ch, streams[2], cfg)
    np.testing.assert_allclose(sa.x, sb.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sa.xf, sb.xf, rtol=1e-9, atol=1e-12)
    assert not np.allclose(sa.xf, s_ref.xf, atol=1e-6)


def _events(cfg, seed: int):
    return sim._episode_events(cfg, make_streams(seed).events)


def test_degradation_windows_per_agent_and_shared() -> None:
    base = mre.get_scenario("default/sensor-degradation")
    ev = base.events
    dt = base.plant.dt
    for per_agent in (True, False):
        cfg = dataclasses.replace(base, events=dataclasses.replace(ev, degradation_per_agent=per_agent))
        for seed in range(5):
            vs, ws = _events(cfg, seed)
            assert vs.shape == (cfg.plant.n_steps, cfg.n_agents) and ws.shape == (1, 1)
            f = vs**2
            on = f > 1.0
            assert not on[: int(round(ev.event_earliest / dt))].any()  # none before event_earliest
            assert np.all(
                (f[on] >= ev.degradation_factor[0] - 1e-9) & (f[on] <= ev.degradation_factor[1] + 1e-9)
            )
            # a window's length is at least the shortest duration (windows may overlap)
            frac = on.mean(axis=0)
            assert np.all(frac >= ev.degradation_duration[0] / cfg.plant.horizon - 1e-9)
            assert np.all(
                frac <= ev.degradation_windows * ev.degradation_duration[1] / cfg.plant.horizon + 1e-9
            )
            if per_agent:
                assert len({tuple(np.flatnonzero(on[:, a])) for a in range(cfg.n_agents)}) > 1
            else:
                assert all(np.array_equal(on[:, 0], on[:, a]) for a in range(cfg.n_agents))


def test_outlier_models() -> None:
    cfg = mre.get_scenario("default/uncertain-dynamics")
    ev = EventsConfig(outliers="contaminated", outlier_prob=0.1, outlier_sigma=7.0)
    vs, _ = _events(dataclasses.replace(cfg, events=ev), 0)
    assert set(np.unique(vs)) == {1.0, 7.0}
    assert abs((vs == 7.0).mean() - 0.1) < 0.01  # 30 000 draws
    # Student-t: v / sqrt(chi2_dof / dof), so 1 / s^2 = chi2_dof / dof has mean 1 and variance 2 / dof
    ev = EventsConfig(outliers="student-t", outlier_dof=4.0)
    vs, _ = _events(dataclasses.replace(cfg, events=ev), 0)
    g = 1.0 / vs**2
    assert abs(g.mean() - 1.0) < 0.03 and abs(g.var() - 0.5) < 0.05
    # windowed outliers: none outside the windows
    ev = EventsConfig(
        outliers="contaminated", outlier_prob=0.5, outlier_windows=1, outlier_duration=(2.0, 3.0)
    )
    vs, _ = _events(dataclasses.replace(cfg, events=ev), 1)
    rows = np.flatnonzero((vs != 1.0).any(axis=1))
    assert 0 < rows.size and (rows[-1] - rows[0] + 1) * cfg.plant.dt <= 3.0 + 1e-9


def test_randomised_event_strengths_test_split_outside_training() -> None:
    rc = RandomizationConfig()
    for name, key in (
        ("default/sensor-degradation", "log10_degradation"),
        ("default/process-bursts", "log10_burst"),
    ):
        got = {}
        for split in ("train", "test"):
            cfg = mre.get_scenario(name, randomization__enabled=True, randomization__split=split)
            lo, hi = getattr(rc, f"{key}_{split}")
            peaks = []
            for seed in range(12):
                vs, ws = _events(cfg, seed)
                f = (vs if key == "log10_degradation" else ws) ** 2
                peaks.append(math.log10(f.max()))
            assert all(lo - 1e-9 <= p <= hi + 1e-9 for p in peaks), (name, split, peaks)
            got[split] = peaks
        assert max(got["train"]) <= min(got["test"]) + 1e-9
    tr, te = rc.event_outlier_prob_train, rc.event_outlier_prob_test
    assert tr[1] <= te[0] and rc.log10_degradation_train[1] <= rc.log10_degradation_test[0]


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("degradation_windows", -1, "integer"),
        ("degradation_factor", (0.5, 10.0), "1 <= low"),
        ("degradation_factor", (20.0, 10.0), "low <= high"),
        ("burst_duration", (0.0, 1.0), "0 < low"),
        ("outliers", "cauchy", "must be one of"),
        ("outlier_prob", 1.5, "probability"),
        ("outlier_sigma", 0.5, ">= 1"),
        ("outlier_dof", 0.0, "> 0"),
        ("event_earliest", -1.0, ">= 0"),
        ("outlier_per_agent", 1, "bool"),
    ],
)
def test_events_config_names_the_bad_field(field: str, value, words: str) -> None:
    with pytest.raises(ValueError, match=f"EventsConfig.{field}=") as e:
        EventsConfig(**{field: value})
    assert words in str(e.value)


def test_randomization_event_ranges_validated() -> None:
    with pytest.raises(ValueError, match=r"RandomizationConfig\.event_outlier_prob_test="):
        RandomizationConfig(event_outlier_prob_test=(0.5, 1.5))
    with pytest.raises(ValueError, match=r"RandomizationConfig\.log10_burst_train="):
        RandomizationConfig(log10_burst_train=(-1.0, 1.0))


def test_period_records_and_sim_result_carry_the_events() -> None:
    cfg = mre.get_scenario("default/measurement-outliers", events__outlier_duration=(1.0, 2.0), **EARLY)
    streams = [make_streams(2)]
    st = sim.init(cfg, streams)
    Q, R = G.cell_matrices(cfg.grid, np.ones((1, cfg.n_agents, 2), dtype=np.int64))
    T = cfg.tuning.period
    for _ in range(cfg.n_periods):
        k0 = int(st.k[0])
        full = st.vscale
        st, out = sim.step(st, sim.FilterChoice(Q, R, Q, R), streams, cfg, record=True)
        np.testing.assert_array_equal(out.vscale[0], full[0, k0 : k0 + T])
        assert np.all(out.wscale == 1.0)
    res = mre.simulate(cfg, "fixed:1,1", seed=2)
    flags = res.event_flags()
    np.testing.assert_array_equal(flags, st.vscale[0] != 1.0)
    d = res.x[..., :2] - res.x_hat[..., :2]
    assert res.event_rms() == pytest.approx(float(np.sqrt((d**2).sum(-1)[flags].mean())))
    assert math.isnan(
        mre.simulate(
            mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0), "fixed:1,1"
        ).event_rms()
    )


def test_env_and_simulate_see_the_same_events() -> None:
    """The env (seeded reset) draws the events of ``simulate`` with the same seed."""
    cfg = mre.get_scenario("default/process-bursts", **EARLY)
    par = mre.parallel_env(scenario=cfg)
    par.reset(seed=9)
    res = mre.simulate(cfg, "fixed:1,1", seed=9)
    np.testing.assert_array_equal(par.unwrapped.core.state.wscale[0], res.extra["wscale"])
    assert (res.extra["wscale"] != 1.0).any()
