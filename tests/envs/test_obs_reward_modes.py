"""No privileged observation: the observations never depend on the reward mode.

Every env kind (PettingZoo parallel and AEC, the centralised Gymnasium env, the native vector
env, the SB3 parameter-sharing adapter) is stepped with the same seed and the same actions under
every reward mode; the observations must be the same bits. Under ``reward_mode="error"`` the
reward is the true estimation error: before this rule, observation feature 9 was the last reward,
so the privileged learner also *observed* its true error at deployment.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from mas_rukf_env.envs import CovarianceTuningEnv, CovarianceTuningVectorEnv
from mas_rukf_env.envs.base import OBS_FEATURES, OBS_REWARD_MODE, REWARD_MODES
from mas_rukf_env.envs.parallel import MasRukfParallelEnv, raw_env
from mas_rukf_env.envs.sb3 import make_sb3_env

SHORT = {"plant__horizon": 1.5}  # 15 decision periods
FEATURE = OBS_FEATURES.index("last_energy_reward")


def _parallel(mode: str, action_mode: str) -> list[np.ndarray]:
    env = MasRukfParallelEnv(action_mode=action_mode, reward_mode=mode, **SHORT)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=7)
    seen = [np.stack([obs[a] for a in env.possible_agents])]
    while env.agents:
        space = env.action_space(env.agents[0])
        if action_mode == "continuous":
            acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        else:
            acts = {a: int(rng.integers(int(space.n))) for a in env.agents}  # type: ignore[attr-defined]
        obs, *_ = env.step(acts)
        if obs:
            seen.append(np.stack([obs[a] for a in env.possible_agents]))
    return seen


def _aec(mode: str, action_mode: str) -> list[np.ndarray]:
    env = raw_env(action_mode=action_mode, reward_mode=mode, **SHORT)
    env.reset(seed=7)
    rng = np.random.default_rng(0)
    seen = []
    for _agent in env.agent_iter():
        obs, _, term, trunc, _ = env.last()
        seen.append(np.asarray(obs).copy())
        act = None if term or trunc else int(rng.integers(5))
        env.step(act)
    return seen


def _gym(mode: str, action_mode: str) -> list[np.ndarray]:
    env = CovarianceTuningEnv(action_mode=action_mode, reward_mode=mode, **SHORT)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=7)
    seen = [obs]
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(_gym_action(env, rng))
        seen.append(obs)
        done = term or trunc
    return seen


def _gym_action(env: CovarianceTuningEnv, rng: np.random.Generator) -> Any:
    space = env.action_space
    if hasattr(space, "nvec"):
        return rng.integers(0, space.nvec)
    return rng.uniform(-1, 1, space.shape).astype(np.float32)


def _vector(mode: str, action_mode: str) -> list[np.ndarray]:
    venv = CovarianceTuningVectorEnv(num_envs=3, action_mode=action_mode, reward_mode=mode, **SHORT)
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=7)
    seen = [obs]
    for _ in range(20):  # past the episode's end: the autoreset too
        act = rng.integers(0, 5, (3, 6)) if action_mode == "move" else rng.uniform(-1, 1, (3, 6, 2))
        obs, *_ = venv.step(act)
        seen.append(obs)
    return seen


def _sb3(mode: str, action_mode: str) -> list[np.ndarray]:
    venv = make_sb3_env(num_envs=2, action_mode=action_mode, reward_mode=mode, seed=7, **SHORT)
    rng = np.random.default_rng(0)
    seen = [venv.reset()]
    for _ in range(20):
        if action_mode == "continuous":
            act = rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32)
        else:
            act = rng.integers(0, 5, venv.num_envs)
        obs, _, _, infos = venv.step(act)
        seen.append(obs)
        seen.extend(np.asarray(i["terminal_observation"]) for i in infos if "terminal_observation" in i)
    return seen


KINDS: dict[str, Callable[[str, str], list[np.ndarray]]] = {
    "parallel": _parallel,
    "aec": _aec,
    "gym": _gym,
    "vector": _vector,
    "sb3": _sb3,
}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_observations_are_the_same_bits_under_every_reward_mode(kind: str) -> None:
    action_mode = "move"
    ref = KINDS[kind](OBS_REWARD_MODE, action_mode)
    assert len(ref) > 10
    for mode in REWARD_MODES:
        got = KINDS[kind](mode, action_mode)
        assert len(got) == len(ref), mode
        for i, (a, b) in enumerate(zip(ref, got, strict=True)):
            assert a.tobytes() == b.tobytes(), f"{kind}: reward_mode={mode!r} changes observation {i}"


@pytest.mark.parametrize("action_mode", ["cell", "continuous"])
def test_every_action_mode_too(action_mode: str) -> None:
    ref = _parallel(OBS_REWARD_MODE, action_mode)
    for mode in REWARD_MODES:
        got = _parallel(mode, action_mode)
        assert [o.tobytes() for o in got] == [o.tobytes() for o in ref], mode


def test_feature_9_is_the_energy_reward_not_the_error() -> None:
    """Under the privileged mode the reward is the true error, and the observation is not it."""
    env = MasRukfParallelEnv(reward_mode="error", **SHORT)
    ref = MasRukfParallelEnv(reward_mode=OBS_REWARD_MODE, **SHORT)
    env.reset(seed=3)
    ref.reset(seed=3)
    acts = dict.fromkeys(env.possible_agents, 0)
    for _ in range(5):
        obs, rew, *_ = env.step(acts)
        _, rew_energy, *_ = ref.step(acts)
        for a in env.possible_agents:
            assert rew[a] <= 0.0  # minus the true RMSE
            assert obs[a][FEATURE] == np.float32(rew_energy[a])
            assert obs[a][FEATURE] != np.float32(rew[a])
