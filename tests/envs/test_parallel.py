"""PettingZoo ParallelEnv: API checkers, seeding, wiring against the core and simulate()."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, seed_test
from pettingzoo.utils import parallel_to_aec

import mas_rukf_env as mre
from mas_rukf_env import mas_rukf_v0
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import qlearning as QL
from mas_rukf_env.core.layout import NOM, OUT, PROBE
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.envs import OBS_DIM, MasRukfParallelEnv

SHORT = {"plant__horizon": 2.0}
PRESETS = ["paper/comm-delay", "default/uncertain-dynamics"]
MODES = ["move", "cell", "continuous"]


def _random_actions(env: MasRukfParallelEnv, rng: np.random.Generator) -> dict:
    if env.core.action_mode == "continuous":
        return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
    n = int(env.action_space(env.agents[0]).n)
    return {a: int(rng.integers(n)) for a in env.agents}


@pytest.mark.parametrize("scenario", PRESETS)
@pytest.mark.parametrize("action_mode", MODES)
def test_pettingzoo_api_checkers(scenario: str, action_mode: str) -> None:
    kw = {"scenario": scenario, "action_mode": action_mode, **SHORT}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checkers warn about API problems: make them fail
        parallel_api_test(mre.parallel_env(**kw), num_cycles=1000)
        api_test(parallel_to_aec(mre.parallel_env(**kw)), num_cycles=1000)
        api_test(mre.env(**kw), num_cycles=1000)
        api_test(mas_rukf_v0.raw_env(**kw), num_cycles=50)
        seed_test(lambda: mre.env(**kw), num_cycles=100)
        parallel_seed_test(lambda: mre.parallel_env(**kw), num_cycles=100)


def test_max_cycles() -> None:
    max_cycles_test(mas_rukf_v0)
    par = mas_rukf_v0.parallel_env(max_cycles=7, **SHORT)
    par.reset(seed=0)
    n = 0
    while par.agents:
        _, _, term, trunc, _ = par.step(_random_actions(par, np.random.default_rng(0)))
        n += 1
    assert n == 7 and all(trunc.values()) and not any(term.values())


def test_metadata_and_cached_spaces() -> None:
    par = mre.parallel_env(
        scenario="paper/comm-delay", action_mode="move", reward_mode="innovation", render_mode=None
    )
    assert par.metadata == {
        "name": "mas_rukf_v0",
        "render_modes": ["human", "rgb_array", "ansi"],
        "is_parallelizable": True,
        "render_fps": 10,
    }
    assert par.possible_agents == [f"agent_{i}" for i in range(6)]
    spaces_o = {id(par.observation_space(a)) for a in par.possible_agents}
    spaces_a = {id(par.action_space(a)) for a in par.possible_agents}
    assert len(spaces_o) == 1 and len(spaces_a) == 1
    assert par.action_space("agent_0").n == 5
    assert mre.parallel_env(action_mode="cell").action_space("agent_3").n == 16
    box = mre.parallel_env(action_mode="continuous").action_space("agent_1")
    assert box.shape == (2,) and box.dtype == np.float32 and np.all(box.low == -1) and np.all(box.high == 1)
    obs_space = par.observation_space("agent_0")
    assert obs_space.shape == (OBS_DIM,) and obs_space.dtype == np.float32
    assert np.all(np.isfinite(obs_space.low)) and np.all(np.isfinite(obs_space.high))
    with pytest.raises(KeyError):
        par.observation_space("agent_6")


@pytest.mark.parametrize("action_mode", MODES)
def test_observations_in_space_and_state(action_mode: str) -> None:
    rng = np.random.default_rng(1)
    for scenario in PRESETS:
        par = mre.parallel_env(scenario=scenario, action_mode=action_mode, plant__horizon=4.0)
        obs, _ = par.reset(seed=2)
        space = par.observation_space("agent_0")
        steps = 0
        while True:
            for o in obs.values():
                assert o.dtype == np.float32 and o in space
            state = par.state()
            assert state.dtype == np.float32 and state in par.state_space
            np.testing.assert_array_equal(state, np.concatenate([obs[a] for a in par.possible_agents]))
            if not par.agents:
                break
            obs, rew, _, _, _ = par.step(_random_actions(par, rng))
            assert all(type(r) is float and np.isfinite(r) for r in rew.values())
            steps += 1
        assert steps >= 1


def _rollout(seed: int, n_steps: int, scenario: str = "default/uncertain-dynamics", **kw) -> tuple:
    par = mre.parallel_env(scenario=scenario, **kw)
    rng = np.random.default_rng(123)
    obs, _ = par.reset(seed=seed)
    all_obs, all_rew = [np.stack(list(obs.values()))], []
    for _ in range(n_steps):
        if not par.agents:
            obs, _ = par.reset()
            all_obs.append(np.stack(list(obs.values())))
        obs, rew, _, _, _ = par.step(_random_actions(par, rng))
        all_obs.append(np.stack(list(obs.values())))
        all_rew.append(list(rew.values()))
    return np.array(all_obs), np.array(all_rew)


@pytest.mark.parametrize("action_mode", MODES)
def test_multi_step_exact_determinism(action_mode: str) -> None:
    o1, r1 = _rollout(7, 220, action_mode=action_mode)
    o2, r2 = _rollout(7, 220, action_mode=action_mode)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    o3, _ = _rollout(8, 20, action_mode=action_mode)
    assert not np.array_equal(o1[:21], o3)


def test_unseeded_resets_continue_the_seed_sequence() -> None:
    # seeded reset, episode, unseeded reset: reproducible, and the second episode differs from the first
    o1, _ = _rollout(5, 45, plant__horizon=2.0)
    o2, _ = _rollout(5, 45, plant__horizon=2.0)
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1[1:21], o1[22:42])


def test_literal_wiring_probe_is_output_cell_and_reset_to_nominal() -> None:
    par = mre.parallel_env(scenario="paper/uncertain-dynamics", action_mode="move", **SHORT)
    par.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(10):
        acts = _random_actions(par, rng)
        prev = par.core.cells[0].copy()
        _, _, _, _, infos = par.step(acts)
        st = par.core.state
        np.testing.assert_array_equal(st.xf[:, :, PROBE], st.xf[:, :, NOM])
        np.testing.assert_array_equal(st.Pf[:, :, PROBE], st.Pf[:, :, NOM])
        for i, a in enumerate(par.possible_agents):
            want = G.apply_move(prev[i], np.array(acts[a]), (4, 4))
            assert infos[a]["cell"] == infos[a]["probe_cell"] == tuple(want)
            assert infos[a]["probe_move"] == acts[a] and infos[a]["probe_base"] == tuple(prev[i])


def test_safe_wiring_probe_moves_come_from_the_probe_stream() -> None:
    seed = 11
    par = mre.parallel_env(scenario="default/uncertain-dynamics", action_mode="cell", **SHORT)
    par.reset(seed=seed)
    probe_stream = make_streams(seed).probe
    rng = np.random.default_rng(0)
    for _ in range(10):
        _, _, _, _, infos = par.step(_random_actions(par, rng))
        want = probe_stream.integers(0, 5, size=6)
        for i, a in enumerate(par.possible_agents):
            assert infos[a]["probe_move"] == want[i]
            assert infos[a]["probe_base"] == infos[a]["cell"]
            assert infos[a]["probe_cell"] == tuple(G.apply_move(np.array(infos[a]["cell"]), want[i], (4, 4)))


def test_safe_wiring_same_probe_tracks_the_output_filter() -> None:
    par = mre.parallel_env(
        scenario="default/uncertain-dynamics", action_mode="move", tuning__probe="same", **SHORT
    )
    par.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(8):
        _, _, _, _, infos = par.step(_random_actions(par, rng))
        assert all(d["probe_move"] == QL.STAY and d["probe_cell"] == d["cell"] for d in infos.values())
        st = par.core.state
        # same cell, started from the output filter's (x, P): the same estimate
        np.testing.assert_array_equal(st.xf[:, :, PROBE], st.xf[:, :, OUT])
        assert not np.array_equal(st.xf[:, :, PROBE], st.xf[:, :, NOM])


@pytest.mark.parametrize("scenario", ["default/uncertain-dynamics", "paper/uncertain-dynamics"])
def test_env_with_tabular_learner_reproduces_simulate_rukf(scenario: str) -> None:
    """The env plus the tabular Q-learner outside it is exactly simulate(estimator="rukf")."""
    seed = 3
    cfg = mre.get_scenario(scenario, plant__horizon=3.0)
    res = mre.simulate(cfg, estimator="rukf", seed=seed)
    par = mre.parallel_env(scenario=cfg, action_mode="move")
    par.reset(seed=seed)
    A, (C, D) = cfg.n_agents, cfg.grid.shape
    table = np.zeros((A, C, D, 5))
    cells = np.broadcast_to(np.array(cfg.grid.init_cell), (A, 2)).copy()
    policy = make_streams(seed).policy  # simulate's literal learner explores with this stream
    p = 0
    while par.agents:
        if cfg.tuning.mode == "literal":
            moves = QL.epsilon_greedy(table, cells, cfg.tuning.epsilon, policy)
        else:
            moves = QL.greedy(table, cells) if p > 0 else np.full(A, QL.STAY)
        _, _, _, _, infos = par.step({a: int(moves[i]) for i, a in enumerate(par.possible_agents)})
        inf = [infos[a] for a in par.possible_agents]
        base = np.array([d["probe_base"] for d in inf])
        pm = np.array([d["probe_move"] for d in inf])
        adv = np.array([d["probe_advantage"] for d in inf])
        table = QL.q_update(table, base, pm, adv, cfg.tuning.alpha, cfg.tuning.gamma)
        cells = np.array([d["cell"] for d in inf])
        np.testing.assert_array_equal(cells, res.cells[p])
        np.testing.assert_array_equal(np.array([d["probe_cell"] for d in inf]), res.probe_cells[p])
        np.testing.assert_array_equal(adv, res.rewards[p])
        np.testing.assert_array_equal([d["nis"] for d in inf], res.nis[p])
        p += 1
    assert p == len(res.rewards)
    np.testing.assert_array_equal(table, res.q_table)


def test_fixed_cell_matches_simulate_fixed() -> None:
    cfg = mre.get_scenario("default/comm-uncertainty", plant__horizon=2.0)
    res = mre.simulate(cfg, estimator="fixed:2,1", seed=4)
    par = mre.parallel_env(scenario=cfg, action_mode="cell", reward_mode="error")
    par.reset(seed=4)
    p = 0
    while par.agents:
        _, rew, _, _, infos = par.step(dict.fromkeys(par.agents, 2 * 4 + 1))
        np.testing.assert_array_equal([infos[a]["nis"] for a in par.possible_agents], res.nis[p])
        assert all(rew[a] == -infos[a]["rmse"] for a in par.possible_agents)
        p += 1
    # the output estimate feeding the controller is the same: the true error at the end agrees
    np.testing.assert_allclose(par.core.state.xf[0, :, OUT], res.x_hat[-1], rtol=0, atol=0)


def test_divergence_terminates_all_agents_with_penalty() -> None:
    par = mre.parallel_env(scenario="paper/uncertain-dynamics", action_mode="move", divergence_penalty=-7.5)
    par.reset(seed=0)
    while par.agents:
        obs, rew, term, trunc, infos = par.step(dict.fromkeys(par.agents, 4))
    assert all(term.values()) and not any(trunc.values())
    assert all(r == -7.5 for r in rew.values())
    t_div = infos["agent_0"]["t_div"]
    assert np.isfinite(t_div) and 0 < t_div < 50 and infos["agent_0"]["diverged"]
    for o in obs.values():
        assert o in par.observation_space("agent_0")
    with pytest.raises(RuntimeError):
        par.step(dict.fromkeys(par.possible_agents, 4))


def test_reward_modes() -> None:
    for mode in ("innovation", "nis", "error"):
        par = mre.parallel_env(reward_mode=mode, **SHORT)
        par.reset(seed=1)
        _, rew, _, _, infos = par.step(dict.fromkeys(par.agents, 4))
        for a in par.possible_agents:
            if mode == "innovation":  # safe mode: the output filter beating its probe
                assert rew[a] == -infos[a]["probe_advantage"]
            elif mode == "nis":
                assert rew[a] == -abs(infos[a]["nis"] - 2.0)
            else:
                assert rew[a] == -infos[a]["rmse"]
    with pytest.raises(ValueError, match="reward_mode"):
        mre.parallel_env(reward_mode="bogus")


def _state_copy(par: MasRukfParallelEnv) -> dict:
    c = par.core
    return {
        "x": c.state.x.copy(),
        "xf": c.state.xf.copy(),
        "cells": c.cells.copy(),
        "obs": c.obs.copy(),
        "probe": c.streams[0].probe.bit_generator.state,
        "proc": c.streams[0].process.bit_generator.state,
    }


@pytest.mark.parametrize(
    ("action_mode", "bad"),
    [
        ("move", {"agent_0": 5}),
        ("move", {"agent_0": -1}),
        ("move", {"agent_0": 1.0}),
        ("move", {"agent_0": np.array([1, 2])}),
        ("move", {"agent_0": True}),
        ("cell", {"agent_2": 16}),
        ("continuous", {"agent_0": np.array([np.nan, 0.0], dtype=np.float32)}),
        ("continuous", {"agent_0": np.array([np.inf, 0.0])}),
        ("continuous", {"agent_0": np.array([1.5, 0.0])}),
        ("continuous", {"agent_0": np.zeros(3)}),
        ("continuous", {"agent_0": 0.5}),
    ],
)
def test_invalid_actions_raise_before_anything_changes(action_mode: str, bad: dict) -> None:
    par = mre.parallel_env(action_mode=action_mode, **SHORT)
    ref = mre.parallel_env(action_mode=action_mode, **SHORT)
    par.reset(seed=9)
    ref.reset(seed=9)
    good = _random_actions(par, np.random.default_rng(0))
    par.step(good)
    ref.step(good)
    before = _state_copy(par)
    with pytest.raises(ValueError):
        par.step({**good, **bad})
    after = _state_copy(par)
    for k in before:
        if isinstance(before[k], np.ndarray):
            np.testing.assert_array_equal(before[k], after[k])
        else:
            assert before[k] == after[k]
    # the failed call left no trace: the next valid step matches an env that never saw it
    o1 = par.step(good)[0]
    o2 = ref.step(good)[0]
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_missing_or_unknown_agents_and_step_before_reset() -> None:
    par = mre.parallel_env(**SHORT)
    with pytest.raises(RuntimeError):
        par.step(dict.fromkeys(par.possible_agents, 4))
    par.reset(seed=0)
    acts = dict.fromkeys(par.agents, 4)
    with pytest.raises(ValueError, match="missing"):
        par.step({k: v for k, v in acts.items() if k != "agent_3"})
    with pytest.raises(ValueError, match="unknown"):
        par.step({**acts, "agent_9": 4})
    with pytest.raises(ValueError):
        par.step([4] * 6)


def test_randomisation_arguments() -> None:
    plain = mre.parallel_env(**SHORT)
    assert not plain.cfg.randomization.enabled
    rnd = mre.parallel_env(randomize=True, split="test", **SHORT)
    assert rnd.cfg.randomization.enabled and rnd.cfg.randomization.split == "test"
    R = []
    for seed in (0, 1):
        rnd.reset(seed=seed)
        R.append(rnd.core.state.R_true[0, 0, 0])
    assert R[0] != R[1]
    plain.reset(seed=0)
    assert plain.core.state.R_true[0, 0, 0] == pytest.approx(1e-2)
    cfg = mre.get_scenario("default/comm-delay", plant__horizon=2.0)
    assert mre.parallel_env(scenario=cfg).cfg == cfg
    with pytest.raises(ValueError, match="split"):
        mre.parallel_env(split="validation")
    with pytest.raises(KeyError):
        mre.parallel_env(scenario="no/such-scenario")
