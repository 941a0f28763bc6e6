"""Gymnasium centralised env: checkers on every action mode, registration, mapping of actions."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import mas_rukf_env as mre
from mas_rukf_env.core import grid as G
from mas_rukf_env.core.layout import OUT
from mas_rukf_env.envs import OBS_DIM, CovarianceTuningEnv

ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
SHORT = {"plant__horizon": 2.0}
PRESETS = ["paper/comm-uncertainty", "default/uncertain-dynamics"]
MODES = ["move", "cell", "joint-cell", "continuous"]


@pytest.mark.parametrize("scenario", PRESETS)
@pytest.mark.parametrize("action_mode", MODES)
def test_gymnasium_and_sb3_check_env(scenario: str, action_mode: str) -> None:
    env = gym.make(ENV_ID, scenario=scenario, action_mode=action_mode, **SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checkers report problems as warnings
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(CovarianceTuningEnv(scenario=scenario, action_mode=action_mode, **SHORT), warn=True)
    env.close()


def test_gymnasium_check_env_with_render_modes() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array", **SHORT)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*render_mode='human'.*")
        gym_check_env(env.unwrapped)


def test_registration() -> None:
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps is None
    assert spec.vector_entry_point is not None
    env = gym.make(ENV_ID, scenario="default/comm-delay", action_mode="cell", **SHORT)
    assert isinstance(env.unwrapped, CovarianceTuningEnv)
    assert env.unwrapped.cfg.name == "default/comm-delay"


@pytest.mark.parametrize("action_mode", MODES)
def test_spaces(action_mode: str) -> None:
    env = CovarianceTuningEnv(action_mode=action_mode, **SHORT)
    assert env.observation_space.shape == (6 * OBS_DIM,) and env.observation_space.dtype == np.float32
    space = env.action_space
    if action_mode == "move":
        assert isinstance(space, gym.spaces.MultiDiscrete) and list(space.nvec) == [5] * 6
    elif action_mode == "cell":
        assert isinstance(space, gym.spaces.MultiDiscrete) and list(space.nvec) == [16] * 6
    elif action_mode == "joint-cell":
        assert isinstance(space, gym.spaces.Discrete) and space.n == 16
    else:
        assert isinstance(space, gym.spaces.Box) and space.shape == (6, 2) and space.dtype == np.float32


@pytest.mark.parametrize("action_mode", MODES)
def test_truncates_itself_at_the_horizon(action_mode: str) -> None:
    env = gym.make(ENV_ID, action_mode=action_mode, **SHORT)
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    n = 0
    while True:
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        n += 1
        assert obs in env.observation_space and obs.dtype == np.float32
        assert type(reward) is float and type(term) is bool and type(trunc) is bool
        assert reward == pytest.approx(float(np.mean(info["reward"])), rel=0, abs=0)
        if term or trunc:
            break
    assert trunc and not term and n == env.unwrapped.cfg.n_periods == 20
    assert obs[10] == 1.0  # time fraction
    with pytest.raises(RuntimeError):
        env.unwrapped.step(env.action_space.sample())


def test_centralised_env_equals_the_parallel_env() -> None:
    genv = CovarianceTuningEnv(scenario="default/comm-uncertainty", **SHORT)
    par = mre.parallel_env(scenario="default/comm-uncertainty", **SHORT)
    og, _ = genv.reset(seed=5)
    op, _ = par.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(20):
        np.testing.assert_array_equal(og, np.concatenate([op[a] for a in par.possible_agents]))
        act = rng.integers(0, 5, 6)
        og, rg, *_ = genv.step(act)
        op, rp, *_ = par.step({a: int(act[i]) for i, a in enumerate(par.possible_agents)})
        assert rg == float(np.mean(list(rp.values())))


def test_joint_cell_applies_one_cell_to_every_agent() -> None:
    env = CovarianceTuningEnv(action_mode="joint-cell", **SHORT)
    env.reset(seed=0)
    for a in (0, 7, 15):
        _, _, _, _, info = env.step(np.int64(a))
        np.testing.assert_array_equal(info["cell"], np.broadcast_to(G.index_cell(a, (4, 4)), (6, 2)))
    for bad in (16, -1, np.array([3]), 2.0):
        with pytest.raises(ValueError):
            env.step(bad)


def test_cell_mode_sets_the_output_filter_covariances() -> None:
    env = CovarianceTuningEnv(scenario="paper/uncertain-dynamics", action_mode="cell", **SHORT)
    env.reset(seed=0)
    cells = np.array([0, 5, 10, 15, 3, 12])
    _, _, _, _, info = env.step(cells)
    np.testing.assert_array_equal(info["cell"], G.index_cell(cells, (4, 4)))
    np.testing.assert_array_equal(info["prev_cell"], np.zeros((6, 2), dtype=int))
    np.testing.assert_allclose(
        info["log_scales"],
        np.log10(np.array(env.cfg.grid.q_values)[info["cell"][:, 0]])[:, None] * [1, 0]
        + np.log10(np.array(env.cfg.grid.r_values)[info["cell"][:, 1]])[:, None] * [0, 1],
    )


def test_continuous_mapping_and_safe_probe() -> None:
    env = CovarianceTuningEnv(scenario="default/uncertain-dynamics", action_mode="continuous", **SHORT)
    env.reset(seed=0)
    (lq, hq), (lr, hr) = G.log_range(env.cfg.grid)
    act = np.array([[-1, -1], [1, 1], [0, 0], [-1, 1], [0.5, -0.5], [1, -1]], dtype=np.float32)
    obs, _, _, _, info = env.step(act)
    want = np.stack([lq + (act[:, 0] + 1) / 2 * (hq - lq), lr + (act[:, 1] + 1) / 2 * (hr - lr)], -1)
    np.testing.assert_allclose(info["log_scales"], want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(obs.reshape(6, OBS_DIM)[:, :2], act, atol=1e-6)
    step = np.array([(hq - lq) / 3, (hr - lr) / 3])
    probe = np.clip(want + G.MOVES[info["probe_move"]] * step, [lq, lr], [hq, hr])
    np.testing.assert_allclose(info["probe_log_scales"], probe, rtol=0, atol=1e-12)
    # the output filter got those scales: compare with the matrices the grid maps them to
    Q, _ = G.scale_matrices(env.cfg.grid, want[:, 0], want[:, 1])
    assert np.all(np.diff(Q[:, 2, 2][[0, 2, 1]]) > 0)
    # the nearest cell is reported
    np.testing.assert_array_equal(info["cell"][:2], [[0, 0], [3, 3]])


def test_invalid_actions() -> None:
    env = CovarianceTuningEnv(action_mode="move", **SHORT)
    with pytest.raises(RuntimeError):
        env.step(np.zeros(6, dtype=np.int64))
    env.reset(seed=0)
    x = env.core.state.x.copy()
    for bad in (np.zeros(5, dtype=int), np.full(6, 5), np.zeros(6), np.zeros((6, 2), dtype=int), "up"):
        with pytest.raises(ValueError):
            env.step(bad)
    np.testing.assert_array_equal(env.core.state.x, x)
    assert env.core.periods[0] == 0
    cenv = CovarianceTuningEnv(action_mode="continuous", **SHORT)
    cenv.reset(seed=0)
    for bad in (np.full((6, 2), np.nan), np.full((6, 2), 1.01), np.zeros(12)):
        with pytest.raises(ValueError):
            cenv.step(bad)
    with pytest.raises(ValueError, match="action_mode"):
        CovarianceTuningEnv(action_mode="joint-move")


def test_divergence_terminates_with_t_div() -> None:
    env = CovarianceTuningEnv(scenario="paper/uncertain-dynamics", action_mode="move")
    env.reset(seed=1)
    while True:
        obs, reward, term, trunc, info = env.step(np.full(6, 4))
        if term or trunc:
            break
    assert term and not trunc and reward == -10.0
    assert info["diverged"] and np.isfinite(info["t_div"]) and info["t_div"] == pytest.approx(info["time"])
    assert obs in env.observation_space


def test_infos_are_consistent_with_the_state() -> None:
    env = CovarianceTuningEnv(**SHORT)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(6, 4))
    st = env.core.state
    t = float(st.k[0]) * env.cfg.plant.dt
    x0 = 0.5 * np.array([np.cos(t), np.sin(t)])
    xh = st.xf[0, :, OUT, :2]
    assert info["time"] == pytest.approx(0.1)
    assert info["aem_est"] == pytest.approx(np.sqrt(((xh - x0) ** 2).sum()))
    np.testing.assert_allclose(info["tracking_error"], np.linalg.norm(st.x[0, :, :2] - x0, axis=1))
    assert info["t_div"] == np.inf and info["diverged"] is False
    for key in ("rmse", "nis", "reward", "probe_advantage", "probe_move"):
        assert info[key].shape == (6,)
    for key in ("cell", "probe_cell", "prev_cell", "probe_base", "log_scales"):
        assert info[key].shape == (6, 2)
