"""Scenarios over threads: a batch run as chunks of scenarios on several threads
(``threads.run_chunks``) gives the one-call kernel's bits for any thread count and any chunking."""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

from mas_rukf_env import get_scenario
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.layout import OUT
from mas_rukf_env.core.rng import make_streams

STATE_FIELDS = list(sim.SimState._fields)
OUT_FIELDS = ["energy", "nis", "logdet", "n_meas", "msgs", "postfit", "hph", "rmse", "nees", "steps", "x"]
MAX_THREADS = numba.config.NUMBA_NUM_THREADS


def _episode(cfg, seeds, aukf, n_periods: int) -> tuple[sim.SimState, list[sim.PeriodOutput]]:
    """n_periods of a batch from fresh streams, random cells (the same for every call)."""
    B, A = len(seeds), cfg.n_agents
    C, D = cfg.grid.shape
    rng = np.random.default_rng(5)
    streams = [make_streams(s) for s in seeds]
    state = sim.init(cfg, streams, aukf=aukf)
    state.xf[POISONED, 0, OUT, 0] = np.nan  # these scenarios are lost in their first period
    outs = []
    for _ in range(n_periods):
        Qo, Ro = G.cell_matrices(cfg.grid, rng.integers(0, [C, D], size=(B, A, 2)))
        Qp, Rp = G.cell_matrices(cfg.grid, rng.integers(0, [C, D], size=(B, A, 2)))
        state, out = sim.step(state, sim.FilterChoice(Qo, Ro, Qp, Rp), streams, cfg, record=True)
        outs.append(out)
    return state, outs


def _assert_same(a, b) -> None:
    for name in STATE_FIELDS:
        np.testing.assert_array_equal(getattr(a[0], name), getattr(b[0], name), err_msg=name, strict=True)
    for oa, ob in zip(a[1], b[1], strict=True):
        for name in OUT_FIELDS:
            np.testing.assert_array_equal(getattr(oa, name), getattr(ob, name), err_msg=name, strict=True)


@pytest.fixture
def threads():
    """Set numba's thread count for one test, restoring it after."""
    before = numba.get_num_threads()
    yield numba.set_num_threads
    numba.set_num_threads(before)


# a batch where some scenarios diverge early (tiny bound), one runs the AUKF, with dropouts
CFG = dict(
    measurement__dropout_prob=0.1,
    fault__link_dropout_prob=0.1,
    randomization__enabled=True,
)
SEEDS = list(range(11))
POISONED = [2, 7]
AUKF = [s % 5 == 3 for s in SEEDS]


def test_chunked_kernel_equals_one_call_for_every_chunking(threads, monkeypatch) -> None:
    cfg = get_scenario("default/comm-delay", **CFG)
    threads(1)
    serial = _episode(cfg, SEEDS, AUKF, 6)
    run = sim.RUN_PERIOD
    for n in (1, 3, len(SEEDS), 64):  # chunks per call (more chunks than scenarios is capped)

        def chunked(*args, n=n):  # type: ignore[no-untyped-def]
            B = args[-1]
            k = min(n, B)
            for c in range(k):
                run(*args[:-2], c * B // k, (c + 1) * B // k)

        monkeypatch.setattr(sim, "RUN_PERIOD", chunked)
        _assert_same(serial, _episode(cfg, SEEDS, AUKF, 6))


def test_run_chunks_covers_the_range_once_on_the_threads() -> None:
    """Every index in exactly one chunk, on up to ``threads`` threads, ``per_thread`` chunks
    each (capped by the range); one thread or one item: one call on this thread."""
    import threading

    from mas_rukf_env.core.threads import run_chunks

    for n, threads_, per in ((11, 2, 4), (3, 4, 4), (64, 3, 2), (1, 2, 4), (10, 1, 4)):
        seen: list[tuple[int, int, int]] = []
        lock = threading.Lock()

        def fn(lo: int, hi: int, seen=seen, lock=lock) -> None:  # type: ignore[no-untyped-def]
            with lock:
                seen.append((lo, hi, threading.get_ident()))

        run_chunks(fn, n, threads_, per)
        covered = sorted(i for lo, hi, _ in seen for i in range(lo, hi))
        assert covered == list(range(n)), (n, threads_, per)
        assert len(seen) == (1 if threads_ <= 1 or n <= 1 else min(n, per * threads_))
        assert len({t for *_, t in seen}) <= max(1, threads_)


def _chunks_in_child(q) -> None:  # type: ignore[no-untyped-def]
    from mas_rukf_env.core.threads import run_chunks

    seen: list[int] = []
    run_chunks(lambda lo, hi: seen.extend(range(lo, hi)), 8, 2)
    q.put(sorted(seen))


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="no fork on this platform")
def test_run_chunks_works_in_a_forked_child() -> None:
    """A child forked after the pool started gets a pool of its own (the parent's threads do
    not exist there: submitting to the parent's pool would wait for ever)."""
    import multiprocessing as mp

    from mas_rukf_env.core.threads import run_chunks

    run_chunks(lambda lo, hi: None, 8, 2)  # the parent's pool exists now
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_chunks_in_child, args=(q,))
    p.start()
    p.join(60)
    if p.is_alive():
        p.kill()
    assert p.exitcode == 0, "the forked child hung or failed"
    assert q.get(timeout=5) == list(range(8))


def test_run_chunks_passes_an_error_on() -> None:
    from mas_rukf_env.core.threads import run_chunks

    def fn(lo: int, hi: int) -> None:
        if lo > 0:
            raise RuntimeError(f"chunk {lo}")

    with pytest.raises(RuntimeError, match="chunk"):
        run_chunks(fn, 8, 2)


@pytest.mark.skipif(MAX_THREADS < 2, reason="numba was started with one thread (NUMBA_NUM_THREADS=1)")
def test_any_thread_count_gives_the_same_bits(threads, monkeypatch) -> None:
    monkeypatch.setattr(sim, "PARALLEL_MIN_BATCH", 2)  # thread this batch of 11
    calls: list[int] = []
    import mas_rukf_env.core.threads as TH

    real = TH.run_chunks
    monkeypatch.setattr(sim, "run_chunks", lambda fn, n, t, *a: calls.append(t) or real(fn, n, t, *a))
    cfg = get_scenario("default/uncertain-dynamics", **CFG)
    threads(1)
    one = _episode(cfg, SEEDS, AUKF, 8)
    assert np.flatnonzero(one[0].status).tolist() == POISONED  # the others ran every period
    assert not calls  # one thread: one kernel call
    for n in sorted({2, MAX_THREADS}):
        threads(n)
        _assert_same(one, _episode(cfg, SEEDS, AUKF, 8))
        assert calls and calls[-1] == n  # the chunks ran on n threads


def test_paused_scenarios_are_untouched_and_the_others_step_as_alone(threads) -> None:
    """``sim.step(..., active=mask)``: the active scenarios get the bits of a step of their
    sub-batch alone, the paused ones keep every bit of their state (one or more threads)."""
    cfg = get_scenario("default/uncertain-dynamics", **CFG)
    B, A = len(SEEDS), cfg.n_agents
    C, D = cfg.grid.shape
    active = np.array([s % 3 != 1 for s in SEEDS])
    idx = np.flatnonzero(active)
    for n in sorted({1, min(2, MAX_THREADS)}):
        threads(n)
        streams = [make_streams(s) for s in SEEDS]
        state = sim.init(cfg, streams, aukf=AUKF)
        state.xf[POISONED, 0, OUT, 0] = np.nan
        rng = np.random.default_rng(1)
        Qo, Ro = G.cell_matrices(cfg.grid, rng.integers(0, [C, D], size=(B, A, 2)))
        choice = sim.FilterChoice(Qo, Ro, Qo, Ro)
        draws = sim._draw(cfg, streams, cfg.tuning.period, A)
        before = state.copy()
        whole, out = sim.step(state.copy(), choice, streams, cfg, draws=sim.Draws(*draws), inplace=True, active=active)  # fmt: skip
        sub_choice = sim.FilterChoice(*(m[idx] for m in (Qo, Ro, Qo, Ro)))
        sub_draws = sim.Draws(*(d[idx] if d.shape[0] == B else d[: idx.size] for d in draws))
        alone, out_alone = sim.step(
            before.take(idx), sub_choice, [streams[b] for b in idx], cfg, draws=sub_draws
        )
        for name in STATE_FIELDS:
            got = getattr(whole, name)
            np.testing.assert_array_equal(got[idx], getattr(alone, name), err_msg=name, strict=True)
            np.testing.assert_array_equal(
                got[~active], getattr(before, name)[~active], err_msg=name, strict=True
            )
        for name in ("energy", "nis", "rmse", "steps", "diverged", "newly_diverged", "t_div"):
            np.testing.assert_array_equal(
                getattr(out.rows(idx), name), getattr(out_alone, name), err_msg=name
            )
        assert not out.newly_diverged[~active].any()


@pytest.mark.parametrize("estimator", ["rukf", "fixed:1,2", "aukf"])
def test_simulate_many_is_simulate_per_seed(estimator: str) -> None:
    """``simulate_many`` on two threads: every result the same bits as ``simulate`` alone, in
    the order of the seeds (the wall time aside)."""
    import mas_rukf_env as mre

    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=2.0, **CFG)
    seeds = [5, 0, 3]
    many = mre.simulate_many(cfg, estimator, seeds=seeds, threads=2)
    for seed, got in zip(seeds, many, strict=True):
        want = mre.simulate(cfg, estimator, seed=seed)
        for f in dataclasses.fields(want):
            if f.name in ("wall_time", "extra"):
                continue
            a, b = getattr(got, f.name), getattr(want, f.name)
            if isinstance(b, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=f.name, strict=True)
            else:
                assert a == b or (a != a and b != b), f.name
    with pytest.raises(ValueError, match="threads"):
        mre.simulate_many(cfg, "rukf", seeds=[0, 1], threads=0)


def test_simulate_many_runs_episodes_side_by_side() -> None:
    """The compiled episode releases the GIL: two threads overlap in time (each episode's
    compiled loop is timed in its own thread, and the spans intersect)."""
    import threading
    import time

    import mas_rukf_env as mre
    from mas_rukf_env.core import episode as EP

    # 20 s episodes (~15 ms each): long against the start-up jitter of two threads on a loaded
    # machine (5 s episodes of ~4 ms once missed each other by 0.8 ms beside another test worker)
    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=20.0)
    mre.simulate(cfg, "rukf", seed=0)  # compiled
    spans: list[tuple[float, float]] = []
    real = EP.run_episode

    def timed(*args):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        out = real(*args)
        spans.append((t0, time.perf_counter()))
        return out

    EP.run_episode = timed
    try:
        barrier = threading.Barrier(2)

        def go(seed: int) -> None:
            barrier.wait()
            mre.simulate(cfg, "rukf", seed=seed)

        ts = [threading.Thread(target=go, args=(s,)) for s in (1, 2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
    finally:
        EP.run_episode = real
    (a0, a1), (b0, b1) = spans
    assert max(a0, b0) < min(a1, b1), spans
