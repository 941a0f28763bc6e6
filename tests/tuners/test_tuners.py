"""The built-in tuners: the tabular learner's arithmetic, behaviour on the default preset, baselines."""

from __future__ import annotations

import numpy as np
import pytest
from mas_rukf_env.agents import (
    FixedCellTuner,
    NearestOracleTuner,
    NisBandTuner,
    RandomTuner,
    TabularQTuner,
    load_q_tables,
    save_q_tables,
)

import mas_rukf_env as mre
from mas_rukf_env.core.grid import MOVES

SHORT = {"plant__horizon": 0.3}  # three decision periods of 10 steps


def _run(env, tuner, seed=0):
    obs, infos = env.reset(seed=seed)
    tuner.reset(env)
    history = []
    while env.agents:
        actions = tuner.act(obs, infos)
        obs, _, _, _, infos = env.step(actions)
        history.append((actions, {a: dict(i) for a, i in infos.items()}))
    tuner.finish(infos) if hasattr(tuner, "finish") else None
    return history


def _hand_update(Q, s, a, r, alpha, gamma):
    C, D = Q.shape[:2]
    ni = min(max(s[0] + MOVES[a][0], 0), C - 1)
    nj = min(max(s[1] + MOVES[a][1], 0), D - 1)
    Q[s[0], s[1], a] += alpha * (r + gamma * Q[ni, nj].max() - Q[s[0], s[1], a])


@pytest.mark.parametrize("mode", ["safe", "literal"])
def test_tabular_update_matches_hand_computation_over_3_periods(mode):
    cfg = mre.get_scenario(
        "default/uncertain-dynamics",
        tuning__mode=mode,
        tuning__epsilon=0.5,
        tuning__alpha=0.3,
        tuning__gamma=0.8,
        **SHORT,
    )
    env = mre.parallel_env(scenario=cfg, action_mode="move")
    tuner = TabularQTuner(seed=3)
    history = _run(env, tuner)
    assert len(history) == 3
    A = cfg.n_agents
    C, D = cfg.grid.shape
    Q = np.zeros((A, C, D, 5))
    # the tuner learns from each period's infos when it picks the next action, and from the last
    # period's in finish()
    for k in range(3):
        actions, infos = history[k]
        for i in range(A):
            inf = infos[f"agent_{i}"]
            if mode == "safe":
                s, a = tuple(inf["probe_base"]), inf["probe_move"]
            else:
                s, a = tuple(inf["prev_cell"]), actions[f"agent_{i}"]
            _hand_update(Q[i], s, a, inf["probe_advantage"], 0.3, 0.8)
    assert np.any(Q != 0)
    np.testing.assert_allclose(tuner.tables, Q, rtol=1e-12, atol=1e-15)


def test_env_driven_learner_equals_simulate_rukf():
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=5.0)
    a = mre.simulate(cfg, TabularQTuner(), seed=4)
    b = mre.simulate(cfg, "rukf", seed=4)
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.q_table, b.q_table)


def test_safe_learner_keeps_the_loop_and_is_near_best_fixed_cell():
    """Default preset: the safe learner survives every test seed, within a margin of the best cell."""
    cfg = mre.get_scenario("default/uncertain-dynamics")
    seeds = [11, 12, 13]
    learner = [mre.simulate(cfg, "rukf", seed=s) for s in seeds]
    # the best fixed cell on these seeds (scan of the cells whose ratio q/r is high enough to survive)
    scan = {}
    for i in range(4):
        for j in range(4):
            res = [mre.simulate(cfg, f"fixed:{i},{j}", seed=s, record=True) for s in seeds]
            if all(not r.diverged for r in res):
                scan[(i, j)] = np.mean([r.window_rms("rmse", 15, 50) for r in res])
    best = min(scan.values())
    rmse = np.mean([r.window_rms("rmse", 15, 50) for r in learner])
    assert all(not r.diverged for r in learner)
    assert rmse < 1.5 * best, (rmse, best, scan)
    nominal = [mre.simulate(cfg, "nominal", seed=s) for s in seeds]
    assert all(r.diverged and 5.0 < r.t_div < 15.0 for r in nominal)


def test_heuristic_survives_default_and_moves_toward_larger_q():
    cfg = mre.get_scenario("default/uncertain-dynamics")
    res = mre.simulate(cfg, NisBandTuner(), seed=2)
    assert not res.diverged
    # it starts at the failing cell (0, 3); mean NIS is large there so it raises Q
    assert res.cells[-1, :, 0].mean() > 0


def test_fixed_cell_tuner_equals_fixed_estimator():
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=3.0)
    env = mre.parallel_env(scenario=cfg, action_mode="cell")
    obs, infos = env.reset(seed=5)
    tuner = FixedCellTuner((2, 1))
    tuner.reset(env)
    while env.agents:
        obs, _, _, _, infos = env.step(tuner.act(obs, infos))
    ref = mre.simulate(cfg, "fixed:2,1", seed=5)
    np.testing.assert_allclose(env.core.state.xf[0, :, 2], ref.x_hat[-1], rtol=0, atol=0)


def test_nearest_oracle_picks_the_true_cell_on_the_default_grid():
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
    env = mre.parallel_env(scenario=cfg, action_mode="cell")
    obs, infos = env.reset(seed=0)
    t = NearestOracleTuner()
    t.reset(env)
    acts = t.act(obs, infos)
    # Q_true = 1e-4 Q_shape -> q index 0; R_true = 1e-2 I -> nearest of logspace(-3, -1.5, 4) is 10^-2 -> j = 2
    assert set(acts.values()) == {0 * 4 + 2}


def test_random_tuner_is_seeded():
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
    runs = [mre.simulate(cfg, RandomTuner(seed=1), seed=0).cells for _ in range(2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert len({tuple(c) for c in runs[0].reshape(-1, 2).tolist()}) > 1


def test_q_tables_round_trip_and_reject_corrupt_files(tmp_path):
    cfg = mre.get_scenario("default/uncertain-dynamics", **SHORT)
    env = mre.parallel_env(scenario=cfg, action_mode="move")
    tuner = TabularQTuner()
    _run(env, tuner)
    path = tmp_path / "q.npz"
    save_q_tables(str(path), tuner, {"scenario": cfg.name})
    loaded = load_q_tables(str(path))
    np.testing.assert_array_equal(loaded.tables, tuner.tables)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:50])
    with pytest.raises(ValueError, match="not a readable"):
        load_q_tables(str(bad))
    with pytest.raises(ValueError, match="no such"):
        load_q_tables(str(tmp_path / "missing.npz"))


def test_tuners_reject_the_wrong_action_mode():
    env = mre.parallel_env(scenario="default/uncertain-dynamics", action_mode="continuous")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action_mode"):
        TabularQTuner().reset(env)
    with pytest.raises(ValueError, match="action_mode"):
        NisBandTuner().reset(env)


def test_random_neighbour_probe_always_moves_and_env_equals_simulate():
    from mas_rukf_env.core.grid import MOVES, neighbour_moves

    rng = np.random.default_rng(0)
    cells = np.array([[i, j] for i in range(4) for j in range(4)] * 50)
    moves = neighbour_moves(cells, rng.random(len(cells)), (4, 4))
    new = cells + MOVES[moves]
    assert np.all((new >= 0) & (new < 4)) and np.all(moves < 4)
    # a corner has two neighbours, each drawn about half the time
    corner = moves[(cells[:, 0] == 0) & (cells[:, 1] == 0)]
    assert set(corner.tolist()) == {0, 3}
    cfg = mre.get_scenario("default/uncertain-dynamics", tuning__probe="random-neighbour", plant__horizon=5.0)
    a = mre.simulate(cfg, "rukf", seed=7)
    b = mre.simulate(cfg, TabularQTuner(), seed=7)
    assert np.all(np.any(a.probe_cells != a.cells, axis=-1))
    np.testing.assert_array_equal(a.probe_cells, b.probe_cells)
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.q_table, b.q_table)
