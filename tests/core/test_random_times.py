"""Per-episode random timing (RandomizationConfig.random_times): the benchmark's ``bench/*`` tasks
draw their switch times and a time shift per episode, so a clock-keyed schedule learns nothing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core import sim
from mas_rukf_env.core.rng import SOURCES, make_streams
from mas_rukf_env.scenarios import BENCH_EVENT_EARLIEST, BENCH_TASKS, BENCH_TIMING

SHORT = {"plant__horizon": 4.0}


def _init(cfg, seeds):
    return sim.init(cfg, [make_streams(s) for s in seeds])


@pytest.mark.parametrize("task", BENCH_TASKS)
def test_bench_presets_are_the_defaults_with_random_times(task: str) -> None:
    b, d = mre.get_scenario(f"bench/{task}"), mre.get_scenario(f"default/{task}")
    assert b.randomization.random_times and not d.randomization.random_times
    if d.events.enabled or d.events.process_events:
        assert b.events.event_earliest == BENCH_EVENT_EARLIEST < d.events.event_earliest
    same = dataclasses.replace(b, name=d.name, randomization=d.randomization, events=d.events)
    assert same == d  # nothing else differs


def test_switch_times_and_shift_differ_per_episode_within_their_ranges() -> None:
    cfg = mre.get_scenario("bench/uncertain-dynamics", randomization__enabled=True)
    st = _init(cfg, range(40))
    rc = cfg.randomization
    sw, sh = st.switch, st.time_shift
    assert sw.shape == (40, 3) and sh.shape == (40,)
    assert np.all((sw[:, 0] >= rc.switch_first[0]) & (sw[:, 0] <= rc.switch_first[1]))
    gaps = np.diff(sw, axis=1)
    assert np.all((gaps >= rc.switch_gap[0]) & (gaps <= rc.switch_gap[1]))
    assert np.all((sh >= rc.time_shift[0]) & (sh <= rc.time_shift[1]))
    assert len(np.unique(sw[:, 0])) == 40 and len(np.unique(sh)) == 40
    # the same seed draws the same times
    np.testing.assert_array_equal(_init(cfg, [7]).switch, _init(cfg, [7]).switch)


def test_stationary_control_spreads_its_switches_over_the_horizon() -> None:
    """bench/uncertain-dynamics draws its switches from wider ranges than the event tasks, so
    that the end of an episode is not always quiet (the last switch after 34 s, the event tasks'
    latest, in a good share of episodes; some never make the third switch within 50 s)."""
    ud = mre.get_scenario("bench/uncertain-dynamics", randomization__enabled=True)
    sd = mre.get_scenario("bench/sensor-degradation", randomization__enabled=True)
    assert ud.randomization.switch_first == BENCH_TIMING["uncertain-dynamics"]["switch_first"]
    assert sd.randomization.switch_first == (2.0, 20.0) and sd.randomization.switch_gap == (3.0, 7.0)
    last_ud = _init(ud, range(200)).switch[:, 2]
    last_sd = _init(sd, range(200)).switch[:, 2]
    assert last_sd.max() <= 34.0
    assert 0.2 < np.mean(last_ud > 34.0) < 0.8
    assert np.any(last_ud > ud.plant.horizon)
    assert last_ud.min() >= 8.0


def test_fixed_times_without_random_times() -> None:
    """The paper's and default presets keep plant.switch_times and no shift."""
    cfg = mre.get_scenario("default/uncertain-dynamics", randomization__enabled=True)
    st = _init(cfg, range(5))
    np.testing.assert_array_equal(st.switch, np.broadcast_to(cfg.plant.switch_times, (5, 3)))
    np.testing.assert_array_equal(st.time_shift, 0.0)


def test_timing_draws_only_from_its_own_stream() -> None:
    """Switching random_times on shifts no other stream: the noise draws stay the same."""
    on = mre.get_scenario("bench/sensor-degradation", randomization__enabled=True, **SHORT)
    off = dataclasses.replace(on, randomization=dataclasses.replace(on.randomization, random_times=False))
    s_on, s_off = make_streams(3), make_streams(3)
    a, b = sim.init(on, [s_on]), sim.init(off, [s_off])
    for s in SOURCES:
        same = getattr(s_on, s).bit_generator.state == getattr(s_off, s).bit_generator.state
        assert same == (s != "timing"), s
    np.testing.assert_array_equal(a.vscale, b.vscale)  # the events are the same episode's


def test_the_times_act_on_the_loop() -> None:
    """A shifted episode's true trajectory differs from the unshifted one's; the shift 0 and the
    preset's switch times reproduce the fixed-time run bit for bit."""
    on = mre.get_scenario("bench/uncertain-dynamics", randomization__enabled=True, **SHORT)
    off = dataclasses.replace(on, randomization=dataclasses.replace(on.randomization, random_times=False))
    r_on = mre.simulate(on, "fixed:1,1", seed=5)
    r_off = mre.simulate(off, "fixed:1,1", seed=5)
    assert not np.array_equal(r_on.x, r_off.x)
    assert r_on.extra["time_shift"] > 0
    zero = dataclasses.replace(
        on,
        randomization=dataclasses.replace(
            on.randomization,
            time_shift=(0.0, 0.0),
            switch_first=(on.plant.switch_times[0],) * 2,
            switch_gap=(0.0, 0.0),
        ),
        plant=dataclasses.replace(on.plant, switch_times=(on.plant.switch_times[0],) * 3),
    )
    ref = dataclasses.replace(zero, randomization=dataclasses.replace(zero.randomization, random_times=False))
    np.testing.assert_array_equal(
        mre.simulate(zero, "fixed:1,1", seed=5).x, mre.simulate(ref, "fixed:1,1", seed=5).x
    )
