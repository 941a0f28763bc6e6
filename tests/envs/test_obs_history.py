"""``obs_history=k``: observations of the last k decision periods in every front end.

k = 1 is today's observation bit for bit; k > 1 is exactly the last k per-period observations
of a k = 1 env stepped with the same seed and actions (oldest first, the reset observation
repeated), checked against a manual loop; the API checkers pass with k > 1.
"""

from __future__ import annotations

import warnings
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import mas_rukf_env as mre
from mas_rukf_env.envs import OBS_DIM, OBS_HIGH, OBS_LOW, CovarianceTuningEnv, CovarianceTuningVectorEnv
from mas_rukf_env.envs.base import TuningCore, push_frame, repeat_frame
from mas_rukf_env.envs.parallel import MasRukfParallelEnv
from mas_rukf_env.envs.sb3 import make_sb3_env

ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
SHORT = {"plant__horizon": 2.0}  # 20 decision periods


def _actions(env: MasRukfParallelEnv, rng: np.random.Generator) -> dict:
    if env.core.action_mode == "continuous":
        return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
    n = int(env.action_space(env.agents[0]).n)
    return {a: int(rng.integers(n)) for a in env.agents}


@pytest.mark.parametrize("action_mode", ["move", "continuous"])
def test_obs_history_1_is_the_default_observation_bit_for_bit(action_mode: str) -> None:
    ref = MasRukfParallelEnv(action_mode=action_mode, **SHORT)
    one = MasRukfParallelEnv(action_mode=action_mode, obs_history=1, **SHORT)
    space = one.observation_space("agent_0")
    assert space.shape == (OBS_DIM,) and space.dtype == np.float32
    np.testing.assert_array_equal(space.low, OBS_LOW)
    np.testing.assert_array_equal(space.high, OBS_HIGH)
    assert one.state_space == ref.state_space
    rng = np.random.default_rng(0)
    oa, _ = ref.reset(seed=5)
    ob, _ = one.reset(seed=5)
    n = 0
    while True:
        for a in ref.possible_agents:
            assert oa[a].dtype == ob[a].dtype == np.float32
            assert oa[a].tobytes() == ob[a].tobytes()
            assert ob[a].tobytes() == one.core.frame[0, int(a.split("_")[1])].tobytes()
        if not ref.agents:
            break
        acts = _actions(ref, rng)
        oa, *_ = ref.step(acts)
        ob, *_ = one.step(acts)
        n += 1
    assert n == 20


@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("action_mode", ["move", "cell", "continuous"])
def test_stack_is_the_last_k_observations_of_a_manual_loop(k: int, action_mode: str) -> None:
    """Two episodes (the second reset unseeded, continuing the seed sequence) of a k-env against
    a deque over a 1-env's observations fed the same actions."""
    one = MasRukfParallelEnv(action_mode=action_mode, **SHORT)
    many = MasRukfParallelEnv(action_mode=action_mode, obs_history=k, **SHORT)
    assert many.observation_space("agent_0").shape == (k * OBS_DIM,)
    np.testing.assert_array_equal(many.observation_space("agent_0").low, np.tile(OBS_LOW, k))
    assert many.state_space.shape == (6 * k * OBS_DIM,)
    rng = np.random.default_rng(1)
    for seed in (3, None):
        o1, _ = one.reset(seed=seed)
        ok, _ = many.reset(seed=seed)
        hist = {a: deque([o1[a]] * k, maxlen=k) for a in one.possible_agents}  # repeated at reset
        while True:
            for a in one.possible_agents:
                np.testing.assert_array_equal(ok[a], np.concatenate(hist[a]))
            np.testing.assert_array_equal(many.state(), np.concatenate([ok[a] for a in many.possible_agents]))
            if not one.agents:
                assert not many.agents
                break
            acts = _actions(one, rng)
            o1, r1, *_ = one.step(acts)
            ok, rk, *_ = many.step(acts)
            assert r1 == rk  # the history changes the observation only
            for a in one.possible_agents:
                hist[a].append(o1[a])


def test_push_and_repeat_frame() -> None:
    rng = np.random.default_rng(2)
    frame = rng.normal(size=(3, 2, OBS_DIM)).astype(np.float32)
    stack = repeat_frame(frame, 3)
    assert stack.shape == (3, 2, 3 * OBS_DIM)
    for j in range(3):
        np.testing.assert_array_equal(stack[..., j * OBS_DIM : (j + 1) * OBS_DIM], frame)
    new = rng.normal(size=frame.shape).astype(np.float32)
    pushed = push_frame(stack, new)
    np.testing.assert_array_equal(pushed[..., : 2 * OBS_DIM], stack[..., OBS_DIM:])
    np.testing.assert_array_equal(pushed[..., 2 * OBS_DIM :], new)
    np.testing.assert_array_equal(push_frame(frame, new), new)  # k = 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_invalid_obs_history_is_refused(bad: object) -> None:
    with pytest.raises(ValueError, match="obs_history"):
        MasRukfParallelEnv(obs_history=bad, **SHORT)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="obs_history"):
        CovarianceTuningVectorEnv(num_envs=2, obs_history=bad, **SHORT)  # type: ignore[arg-type]


@pytest.mark.parametrize("same_step", [False, True])
def test_vector_env_stacks_each_sub_env_like_the_single_env(same_step: bool) -> None:
    """Sub-env b of a vector env (autoreset included: episodes of 10 periods) equals a single
    CovarianceTuningEnv seeded seed + b, stacked by hand; SAME_STEP's final_obs is the last stack."""
    k, N = 3, 2
    mode = AutoresetMode.SAME_STEP if same_step else AutoresetMode.NEXT_STEP
    vec = CovarianceTuningVectorEnv(num_envs=N, obs_history=k, autoreset_mode=mode, plant__horizon=1.0)
    singles = [CovarianceTuningEnv(plant__horizon=1.0) for _ in range(N)]
    assert vec.single_observation_space.shape == (6 * k * OBS_DIM,)
    obs, _ = vec.reset(seed=10)
    o1 = [s.reset(seed=10 + b)[0].reshape(6, OBS_DIM) for b, s in enumerate(singles)]
    hist = [deque([o] * k, maxlen=k) for o in o1]
    done = np.zeros(N, dtype=bool)
    rng = np.random.default_rng(3)
    for _ in range(25):
        for b in range(N):
            want = np.concatenate(hist[b], axis=-1).reshape(-1)  # agent-major: (A, k * D) flattened
            np.testing.assert_array_equal(obs[b], want)
        act = rng.integers(0, 5, size=(N, 6))
        obs, _, term, trunc, infos = vec.step(act)
        for b, s in enumerate(singles):
            if done[b] and not same_step:  # NEXT_STEP: this step was the reset
                o = s.reset()[0].reshape(6, OBS_DIM)
                hist[b] = deque([o] * k, maxlen=k)
                continue
            o, _, te, tr, _ = s.step(act[b])
            hist[b].append(o.reshape(6, OBS_DIM))
            if same_step and (te or tr):
                np.testing.assert_array_equal(
                    infos["final_obs"][b], np.concatenate(hist[b], axis=-1).reshape(-1)
                )
                o = s.reset()[0].reshape(6, OBS_DIM)
                hist[b] = deque([o] * k, maxlen=k)
        done = term | trunc


def test_checkers_pass_with_history() -> None:
    kw = {"obs_history": 3, **SHORT}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checkers report problems as warnings
        parallel_api_test(mre.parallel_env(**kw), num_cycles=100)
        api_test(mre.env(**kw), num_cycles=100)
        parallel_seed_test(lambda: mre.parallel_env(**kw), num_cycles=50)
        env = gym.make(ENV_ID, action_mode="continuous", **kw)
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(CovarianceTuningEnv(**kw), warn=True)
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kw)
    assert vec.observation_space.shape == (2, 6 * 3 * OBS_DIM)
    obs, _ = vec.reset(seed=0)
    assert obs in vec.observation_space


def test_sb3_adapter_with_history_trains_and_reports_terminal_stacks() -> None:
    venv = make_sb3_env(num_envs=2, seed=0, monitor=False, obs_history=2, plant__horizon=1.0)
    assert venv.num_envs == 12 and venv.observation_space.shape == (2 * OBS_DIM,)
    obs = venv.reset()
    assert obs.shape == (12, 2 * OBS_DIM)
    np.testing.assert_array_equal(obs[:, :OBS_DIM], obs[:, OBS_DIM:])  # repeated at reset
    prev = obs
    for t in range(10):
        obs, _, dones, infos = venv.step(np.full(12, 4))
        if t < 9:
            assert not dones.any()
            np.testing.assert_array_equal(obs[:, :OBS_DIM], prev[:, OBS_DIM:])  # shifted by one period
        prev = obs
    assert dones.all()  # 10 periods: the episode ended and was reset in the same step
    term = np.stack([i["terminal_observation"] for i in infos])
    assert term.shape == (12, 2 * OBS_DIM) and not np.array_equal(term, obs)
    np.testing.assert_array_equal(obs[:, :OBS_DIM], obs[:, OBS_DIM:])
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=48, n_epochs=1, seed=0)
    model.learn(96)
    assert model.observation_space.shape == (2 * OBS_DIM,)


def test_checkpoint_state_of_an_older_core_loads_with_one_period() -> None:
    """A TuningCore pickled before obs_history existed (no obs_history, obs_dim, frame) is
    restored with one period per observation and steps on."""
    core = TuningCore(mre.get_scenario("default/uncertain-dynamics", **SHORT))
    core.reset(seeds=[0])
    old = {k: v for k, v in vars(core).items() if k not in ("obs_history", "obs_dim", "frame")}
    restored = object.__new__(TuningCore)
    restored.__setstate__(old)
    assert restored.obs_history == 1 and restored.obs_dim == OBS_DIM
    obs, *_ = restored.step(np.full((1, 6), 4))
    assert obs.shape == (1, 6, OBS_DIM)
    np.testing.assert_array_equal(restored.frame, restored.obs)
