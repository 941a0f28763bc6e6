"""The env's draws ahead (:mod:`mas_rukf_env.core.drawahead`): a block of periods per generator
call gives the same episodes as drawing period by period, through resets and checkpoints."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mas_rukf_env.atomic import load_state, save_state
from mas_rukf_env.core import drawahead, sim, wiring
from mas_rukf_env.core.drawahead import DrawAhead, block_periods
from mas_rukf_env.envs.base import TuningCore, make_config

# the draw kinds: dropouts on, the neighbour probe (uniform draws), the literal wiring (no probe)
CASES = {
    "default": {},
    "dropouts": {"measurement__dropout_prob": 0.2, "fault__link_dropout_prob": 0.3},
    "neighbour": {"tuning__probe": "random-neighbour"},
    "literal": {"tuning__mode": "literal"},
}


def _cfg(case: str):
    return make_config("default/uncertain-dynamics", plant__horizon=1.3, **CASES[case])


def _core(cfg, B: int, K: int, monkeypatch: pytest.MonkeyPatch) -> TuningCore:
    monkeypatch.setattr(drawahead, "MAX_PERIODS", K)
    core = TuningCore(cfg, batch_size=B, max_cycles=None)
    assert core.draw_ahead.periods == min(K, block_periods(cfg))
    return core


def _run(core: TuningCore, steps: int, seed: int = 0) -> list[np.ndarray]:
    """``steps`` steps of random moves; done scenarios are reset (unseeded) one by one, so the
    scenarios' blocks run out of step with each other."""
    rng = np.random.default_rng(seed)
    B, A = core.batch_size, core.n_agents
    out = [core.reset(seeds=list(range(10, 10 + B)))[0]]
    for _ in range(steps):
        obs, r, term, trunc, infos = core.step(rng.integers(0, 5, size=(B, A)))
        out += [obs, r, term, trunc, infos["probe_move"]]
        done = np.flatnonzero(term | trunc)
        for b in done:
            out.append(core.reset([b])[0])
    return out


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("case", sorted(CASES))
def test_blocks_give_the_per_period_draws(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _cfg(case)
    # 13 periods per episode: blocks of 3 and 16 are cut by the resets
    ref = _run(_core(cfg, 3, 1, monkeypatch), 30)
    for K in (3, 16):
        assert _same(_run(_core(cfg, 3, K, monkeypatch), 30), ref), (case, K)


def test_one_period_blocks_are_sim_step_s_own_draws(monkeypatch: pytest.MonkeyPatch) -> None:
    """K = 1 draws what sim.step draws without ``draws=``: the env without DrawAhead."""
    cfg = _cfg("dropouts")
    ref = _run(_core(cfg, 2, 16, monkeypatch), 20)
    core = _core(cfg, 2, 1, monkeypatch)

    def nxt(idx, streams):  # no draws ahead at all: sim.step draws from the streams
        raws = [wiring.probe_draw(cfg, streams[b].probe, (core.n_agents,)) for b in idx]
        return None, np.stack(raws)

    monkeypatch.setattr(core.draw_ahead, "next", nxt)
    assert _same(_run(core, 20), ref)


@pytest.mark.parametrize("how", ["deepcopy", "state-file"])
def test_a_checkpoint_inside_a_block_resumes_the_same_draws(
    how: str, tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mas_rukf_env.train.learn.checkpoints import state_classes

    cfg = _cfg("dropouts")
    core = _core(cfg, 3, 16, monkeypatch)
    _run(core, 5)  # 5 periods into a 16-period block
    assert np.all(core.draw_ahead.cursor == 5)
    if how == "deepcopy":
        loaded = copy.deepcopy(core)
    else:
        save_state(str(tmp_path / "s.npz"), core, state_classes(), "test")
        loaded = load_state(str(tmp_path / "s.npz"), state_classes(), "test")
    # the blocks are stored (the generators are ahead of them), numba's generator lists are not
    assert "_gens" not in core.draw_ahead.__getstate__()
    np.testing.assert_array_equal(loaded.draw_ahead.wz, core.draw_ahead.wz)
    assert loaded.draw_ahead._gens is None
    rng = np.random.default_rng(1)
    for _ in range(20):
        act = rng.integers(0, 5, size=(3, core.n_agents))
        a, b = core.step(act), loaded.step(act)
        assert all(np.array_equal(x, y) for x, y in zip(a[:4], b[:4]))
        if np.any(a[2] | a[3]):
            break


def test_a_checkpoint_from_before_draws_ahead_continues_the_streams(monkeypatch: pytest.MonkeyPatch) -> None:
    """An old core's state has no ``draw_ahead``: its streams are where the episode is."""
    cfg = _cfg("default")
    core = _core(cfg, 2, 1, monkeypatch)  # one-period blocks: the streams are never ahead
    _run(core, 4)
    state = dict(core.__dict__)
    del state["draw_ahead"]
    old = object.__new__(TuningCore)
    old.__setstate__(copy.deepcopy(state))
    assert isinstance(old.draw_ahead, DrawAhead) and np.all(old.draw_ahead.cursor == old.draw_ahead.periods)
    act = np.zeros((2, core.n_agents), dtype=np.int64)
    for _ in range(5):
        a, b = core.step(act), old.step(act)
        assert all(np.array_equal(x, y) for x, y in zip(a[:2], b[:2]))


def test_the_block_stays_within_its_bytes() -> None:
    cfg = make_config("default/uncertain-dynamics")
    assert block_periods(cfg) == drawahead.MAX_PERIODS  # 2.9 KiB a period
    big = make_config("default/uncertain-dynamics", fault__link_dropout_prob=0.1)
    T, A = big.tuning.period, big.n_agents
    K = block_periods(big)
    assert K * 8 * T * A * (6 + A) <= drawahead.BLOCK_BYTES < (K + 1) * 8 * T * A * (6 + A + 1)
    da = DrawAhead(big, 2)
    assert da.wz.nbytes + da.vz.nbytes + da.lu.nbytes <= 2 * drawahead.BLOCK_BYTES


def test_sim_step_checks_the_draws_it_is_given() -> None:
    cfg = make_config("default/uncertain-dynamics")
    core = TuningCore(cfg, batch_size=2)
    core.reset(seeds=[0, 1])
    draws, _ = core.draw_ahead.next(np.array([0, 1]), core.streams)
    draws = type(draws)(*(d[:1] for d in draws))  # one scenario's, not two
    A = cfg.n_agents
    Q, R = np.broadcast_to(np.eye(4), (2, A, 4, 4)).copy(), np.broadcast_to(np.eye(2), (2, A, 2, 2)).copy()
    with pytest.raises(ValueError, match="draws: expected"):
        sim.step(core.state, sim.FilterChoice(Q, R, Q, R), core.streams, cfg, draws=draws)  # type: ignore[arg-type]


def _numpy_block(cfg, st, K: int) -> dict[str, np.ndarray | None]:
    """numpy's bulk draws of K periods from one scenario's streams (the oracle)."""
    T, A = cfg.tuning.period, cfg.n_agents
    probe = cfg.tuning.mode == "safe" and cfg.tuning.probe != "none"
    return {
        "wz": st.process.standard_normal((K, T, A, 4)),
        "vz": st.measurement.standard_normal((K, T, A, 2)),
        "mu": st.meas_dropout.random((K, T, A)) if cfg.measurement.dropout_prob > 0 else None,
        "lu": st.link_dropout.random((K, T, A, A)) if cfg.fault.link_dropout_prob > 0 else None,
        "pr": wiring.probe_draw(cfg, st.probe, (K, A)) if probe else None,
    }


@pytest.mark.parametrize("parallel", [False, True])
@pytest.mark.parametrize("case", sorted(CASES))
def test_numba_s_fill_is_numpy_s(case: str, parallel: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """:func:`fill_blocks` (numba's generators, over threads) and its serial twin against
    numpy's bulk draws: the same numbers, a top-up continues them, and the generators end in
    the same states."""
    import numba

    from mas_rukf_env.core.rng import make_streams

    if parallel:
        if numba.get_num_threads() < 2:
            pytest.skip("one numba thread")
        monkeypatch.setattr(sim, "PARALLEL_MIN_BATCH", 1)
    cfg = _cfg(case)
    da = DrawAhead(cfg, 5)
    K = da.periods
    sa = [make_streams(s) for s in range(5)]
    sb = [make_streams(s) for s in range(5)]
    sa[2] = None  # a scenario that was never reset is not drawn
    da._refill(sa)  # type: ignore[arg-type]
    assert da.cursor.tolist() == [0, 0, K, 0, 0]
    da.cursor[:] = [3, 0, K, K, 1]  # scenario 0 used 3 periods, 3 all, 4 one; 1 none
    before = {
        k: None if getattr(da, k) is None else getattr(da, k).copy() for k in ("wz", "vz", "mu", "lu", "pr")
    }
    da._refill(sa)  # type: ignore[arg-type]
    assert da.cursor.tolist() == [0, 0, K, 0, 0]
    for b, used in ((0, 3), (1, 0), (3, K), (4, 1)):
        first = _numpy_block(cfg, sb[b], K)
        more = _numpy_block(cfg, sb[b], used)
        for name, x in first.items():
            got, old = getattr(da, name), before[name]
            assert (x is None) == (got is None), name
            if x is None:
                continue
            np.testing.assert_array_equal(old[:, b], x, err_msg=f"{name} first block of {b}")
            want = np.concatenate([x[used:], more[name]])  # type: ignore[index]
            np.testing.assert_array_equal(got[:, b], want, err_msg=f"{name} topped-up block of {b}")
        for n in drawahead._STREAMS:
            assert getattr(sa[b], n).bit_generator.state == getattr(sb[b], n).bit_generator.state, (b, n)


@pytest.mark.parametrize("case", ["default", "dropouts"])
def test_sub_batch_steps_are_each_scenario_alone(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stepping scenarios of a batch in changing subsets (so their blocks fall out of step, and
    the others are paused) gives each scenario the episode it has alone in a batch of one."""
    cfg = _cfg(case)
    B = 3
    core = _core(cfg, B, 16, monkeypatch)
    core.reset(seeds=[20, 21, 22])
    alone = [_core(cfg, 1, 16, monkeypatch) for _ in range(B)]
    for b, c in enumerate(alone):
        c.reset(seeds=[20 + b])
    rng = np.random.default_rng(4)
    subsets = [[0, 1, 2], [0, 2], [1], [0, 1, 2], [2], [0, 1], [0, 1, 2], [1, 2]]
    for step in range(12):
        idx = np.array(subsets[step % len(subsets)])
        idx = idx[core.ready[idx]]
        if idx.size == 0:
            break
        act = rng.integers(0, 5, size=(idx.size, core.n_agents))
        obs, r, te, tr, infos = core.step(act, None if idx.size == B else idx)
        for k, b in enumerate(idx):
            o1, r1, te1, tr1, i1 = alone[b].step(act[k : k + 1])
            np.testing.assert_array_equal(obs[k], o1[0], err_msg=f"step {step} scenario {b}")
            np.testing.assert_array_equal(r[k], r1[0])
            assert (te[k], tr[k]) == (te1[0], tr1[0])
            np.testing.assert_array_equal(infos["probe_move"][k], i1["probe_move"][0])
    for b in range(B):
        np.testing.assert_array_equal(core.state.x[b], alone[b].state.x[0])
