"""SB3 parameter-sharing VecEnv: seeding, truncation info, autoreset, deterministic PPO."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from mas_rukf_env.envs import OBS_DIM, CovarianceTuningVectorEnv
from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv, make_sb3_env
from mas_rukf_env.errors import UnknownArgumentError

SHORT = {"plant__horizon": 1.0}


def test_vecenv_shape_and_api() -> None:
    venv = make_sb3_env("default/comm-uncertainty", num_envs=3, action_mode="move", seed=5, **SHORT)
    assert isinstance(venv, VecEnv) and venv.num_envs == 18
    assert venv.observation_space.shape == (OBS_DIM,) and venv.action_space.n == 5
    obs = venv.reset()
    assert obs.shape == (18, OBS_DIM) and obs.dtype == np.float32
    obs, rew, done, infos = venv.step(np.zeros(18, dtype=np.int64))
    assert obs.dtype == np.float32 and rew.dtype == np.float32 and rew.shape == done.shape == (18,)
    assert len(infos) == 18 and all(isinstance(i, dict) for i in infos)
    assert venv.get_attr("render_mode") == [None] * 18
    assert venv.get_attr("num_envs", indices=[0, 1]) == [3, 3]
    venv.set_attr("some_flag", 7)
    assert venv.get_attr("some_flag", indices=2) == [7]
    assert venv.env_is_wrapped(VecMonitor) == [False] * 18
    assert len(venv.env_method("state")) == 18
    venv.close()
    with pytest.raises(ValueError):
        SB3ParameterSharingVecEnv(action_mode="joint-cell")


def test_seed_gives_each_copy_its_own_seed() -> None:
    venv = SB3ParameterSharingVecEnv("default/uncertain-dynamics", num_scenarios=3, **SHORT)
    seeds = venv.seed(10)
    assert len(seeds) == 18 and seeds[:6] == [10] * 6 and seeds[6] == 11 and seeds[12] == 12
    venv.reset()
    obs = [venv.step(np.full(18, 4))[0] for _ in range(3)][-1].reshape(3, 6, OBS_DIM)
    assert not np.array_equal(obs[0], obs[1]) and not np.array_equal(obs[1], obs[2])
    # the same as the vector env seeded with [10, 11, 12]
    ref = CovarianceTuningVectorEnv(num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP, **SHORT)
    ref.reset(seed=[10, 11, 12])
    ro = [ref.step_agents(np.full((3, 6), 4))[0] for _ in range(3)][-1]
    np.testing.assert_array_equal(obs, ro)
    # seeds are used once: the next reset continues each copy's sequence (reset observations carry
    # no noise, so compare after one step)

    def first_step() -> np.ndarray:
        venv.reset()
        return venv.step(np.full(18, 4))[0]

    venv.seed(10)
    first = first_step()
    second = first_step()
    venv.seed(10)
    again = first_step()
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, second)


def test_time_limit_truncation_and_autoreset() -> None:
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, seed=0, **SHORT)
    venv.reset()
    n = venv.venv.cfg.n_periods
    for k in range(n):
        obs, _, done, infos = venv.step(np.full(12, 4))
        if k < n - 1:
            assert not done.any() and all("terminal_observation" not in i for i in infos)
    assert done.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == (OBS_DIM,) and term.dtype == np.float32 and term[10] == 1.0
        assert obs[i, 10] == 0.0  # the returned observation is the reset one
    obs, _, done, _ = venv.step(np.full(12, 4))
    assert not done.any() and np.all(obs[:, 10] == 0.1)


def test_divergence_is_not_truncation() -> None:
    venv = make_sb3_env("paper/uncertain-dynamics", num_envs=1, seed=0)
    venv.reset()
    for _ in range(500):
        _, rew, done, infos = venv.step(np.full(6, 4))
        if done.any():
            break
    assert done.all() and all(i["TimeLimit.truncated"] is False for i in infos)
    np.testing.assert_array_equal(rew, -10.0)


def test_continuous_actions() -> None:
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, action_mode="continuous", seed=0, **SHORT)
    venv.reset()
    obs, *_ = venv.step(np.zeros((12, 2), dtype=np.float32))
    assert obs.shape == (12, OBS_DIM)
    with pytest.raises(ValueError):
        venv.step(np.zeros((12, 3), dtype=np.float32))


def _train(seed: int, action_mode: str = "move") -> list[np.ndarray]:
    torch.set_num_threads(1)
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, action_mode=action_mode, **SHORT)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=2000)
    return [p.detach().cpu().numpy().copy() for p in model.policy.parameters()]


def test_ppo_training_is_deterministic() -> None:
    a = _train(0)
    b = _train(0)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _train(1)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c))


def test_ppo_training_is_deterministic_continuous() -> None:
    a = _train(0, "continuous")
    b = _train(0, "continuous")
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_render_tiles_scenarios() -> None:
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, seed=0, render_mode="rgb_array", **SHORT)
    venv.reset()
    img = venv.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert len(venv.get_images()) == 12


def test_make_sb3_env_monitors_episodes() -> None:
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, seed=0, **SHORT)
    assert isinstance(venv, VecMonitor) and isinstance(venv.unwrapped, SB3ParameterSharingVecEnv)
    assert venv.num_envs == 12 and venv.num_scenarios == 2 and venv.n_agents == 6
    venv.reset()
    n = venv.cfg.n_periods
    total = np.zeros(12)
    for _ in range(n):
        _, rew, done, infos = venv.step(np.full(12, 4))
        total += rew
    assert done.all()
    np.testing.assert_allclose([i["episode"]["r"] for i in infos], total, rtol=1e-5)
    assert all(i["episode"]["l"] == n for i in infos)
    raw = make_sb3_env("default/uncertain-dynamics", num_envs=2, seed=0, monitor=False, **SHORT)
    assert isinstance(raw, SB3ParameterSharingVecEnv)


def test_ppo_logs_episode_returns_and_eval_freq_counts_vector_steps(tmp_path) -> None:
    torch.set_num_threads(1)
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=2, seed=0, **SHORT)
    eval_env = make_sb3_env("default/uncertain-dynamics", num_envs=1, seed=100, **SHORT)
    every = 240  # timesteps between evaluations; EvalCallback counts calls of venv.step
    cb = EvalCallback(
        eval_env, eval_freq=max(1, every // venv.num_envs), n_eval_episodes=1, log_path=str(tmp_path / "a")
    )
    model = PPO("MlpPolicy", venv, n_steps=20, batch_size=60, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=720, callback=cb)
    assert len(model.ep_info_buffer) > 0  # what rollout/ep_rew_mean is computed from
    assert cb.evaluations_timesteps == [240, 480, 720]
    # without the conversion: every 240 calls = 240 * 12 timesteps, none in this budget
    cb2 = EvalCallback(eval_env, eval_freq=every, n_eval_episodes=1, log_path=str(tmp_path / "b"))
    PPO("MlpPolicy", venv, n_steps=20, batch_size=60, n_epochs=1, seed=0, device="cpu").learn(
        720, callback=cb2
    )
    assert cb2.evaluations_timesteps == []


def test_sb3_progress_bar() -> None:
    pytest.importorskip("rich", reason="SB3's progress bar needs rich (the [rl] extra installs it)")
    torch.set_num_threads(1)
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=1, seed=0, **SHORT)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=48, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=96, progress_bar=True)
    assert model.num_timesteps == 96


def test_unknown_reset_options_are_an_error() -> None:
    venv = make_sb3_env("default/uncertain-dynamics", num_envs=1, seed=0, **SHORT)
    venv.set_options({"bogus": 1})
    with pytest.raises(UnknownArgumentError, match="bogus"):
        venv.reset()
