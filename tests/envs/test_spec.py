"""TuningSpec: one validated description from which every env kind is built."""

from __future__ import annotations

import dataclasses
import pickle
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.envs import spec as spec_module
from mas_rukf_env.envs.base import TuningCore, build_core
from mas_rukf_env.envs.gym_env import CovarianceTuningEnv
from mas_rukf_env.envs.parallel import MasRukfParallelEnv, parallel_env
from mas_rukf_env.envs.spec import TuningSpec
from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv

SHORT = {"plant__horizon": 1.0}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("obs_history", 0, "obs_history=0: must be an integer >= 1"),
        ("obs_history", True, "obs_history=True: must be an integer >= 1"),
        ("obs_history", 2.0, "obs_history=2.0: must be an integer >= 1"),
        (
            "action_mode",
            "grid",
            "action_mode='grid': must be one of ['move', 'cell', 'joint-cell', 'continuous']",
        ),
        ("reward_mode", "nope", "reward_mode='nope': must be one of"),
        ("num_envs", 0, "num_envs=0: must be an integer >= 1"),
        ("divergence_penalty", float("nan"), "divergence_penalty=nan: must be finite"),
        ("nis_target", -1.0, "nis_target=-1.0: must be finite and >= 0"),
        ("max_cycles", 0, "max_cycles=0: must be an integer >= 1 or None"),
        ("max_memory_gb", 0, "max_memory_gb=0: must be a number > 0"),
        ("split", "val", "split='val': must be 'train', 'test' or None"),
        ("randomize", 1, "randomize=1: must be a bool or None"),
        ("scenario", 3, "scenario=3: must be a preset name or a ScenarioConfig"),
        ("overrides", {"plant__horizon": -1.0}, "horizon"),
    ],
)
def test_the_spec_rejects_a_bad_value_naming_the_field(field: str, value: Any, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)) as e:
        TuningSpec(**{field: value})
    assert "\n" not in str(e.value)
    # every env kind gives the spec's message: one check, not one per front end
    kinds = (CovarianceTuningVectorEnv,) if field == "num_envs" else (CovarianceTuningEnv, MasRukfParallelEnv)
    for make in (*kinds, CovarianceTuningVectorEnv):
        kw = {field: value} if field != "overrides" else value
        with pytest.raises(ValueError, match=re.escape(message)):
            make(**kw)


def test_obs_history_is_validated_once_per_env(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[Any] = []
    check = spec_module.check_obs_history
    monkeypatch.setattr(spec_module, "check_obs_history", lambda k: (calls.append(k), check(k))[1])
    for make in (
        lambda: CovarianceTuningEnv(obs_history=3, **SHORT),
        lambda: MasRukfParallelEnv(obs_history=3, **SHORT),
        lambda: CovarianceTuningVectorEnv(2, obs_history=3, **SHORT),
        lambda: gym.make(mre.ENV_ID, obs_history=3, **SHORT),
    ):
        calls.clear()
        assert make().unwrapped.core.obs_history == 3
        assert calls == [3]


def _steps(spec: TuningSpec, seed: int, n: int) -> dict[str, np.ndarray]:
    """The observations of the three env kinds of ``spec`` over ``n`` periods of the same
    actions, as ``(n + 1, A * k * 14)`` each."""
    A = spec.cfg.n_agents
    acts = np.random.default_rng(1).integers(0, 5, size=(n, A))
    gym_env = CovarianceTuningEnv.from_spec(spec)
    par = MasRukfParallelEnv.from_spec(spec)
    vec = CovarianceTuningVectorEnv.from_spec(dataclasses.replace(spec, num_envs=2))
    o_g = [gym_env.reset(seed=seed)[0]]
    o_p = [np.concatenate(list(par.reset(seed=seed)[0].values()))]
    o_v = [vec.reset(seed=seed)[0][0]]
    for a in acts:
        o_g.append(gym_env.step(a)[0])
        o_p.append(np.concatenate(list(par.step({f"agent_{i}": int(a[i]) for i in range(A)})[0].values())))
        o_v.append(vec.step(np.stack([a, a]))[0][0])
    return {"gym": np.array(o_g), "parallel": np.array(o_p), "vector": np.array(o_v)}


def test_the_three_env_kinds_of_one_spec_agree() -> None:
    spec = TuningSpec(obs_history=2, reward_mode="nll", overrides=SHORT)
    obs = _steps(spec, seed=7, n=5)
    assert obs["gym"].shape == (6, 6 * 2 * 14)
    np.testing.assert_array_equal(obs["gym"], obs["parallel"])
    np.testing.assert_array_equal(obs["gym"], obs["vector"])
    # ... and another seed gives other observations (the comparison can fail)
    assert not np.array_equal(_steps(spec, seed=8, n=5)["gym"], obs["gym"])


def test_old_keyword_constructors_build_the_spec_of_their_keywords() -> None:
    want = TuningSpec(action_mode="cell", reward_mode="nis", obs_history=2, split="test", overrides=SHORT)
    envs = [
        CovarianceTuningEnv(
            "default/uncertain-dynamics", "cell", "nis", None, None, "test", obs_history=2, **SHORT
        ),
        parallel_env(action_mode="cell", reward_mode="nis", split="test", obs_history=2, **SHORT),
        mre.parallel_env(action_mode="cell", reward_mode="nis", split="test", obs_history=2, **SHORT),
        gym.make(
            mre.ENV_ID, action_mode="cell", reward_mode="nis", split="test", obs_history=2, **SHORT
        ).unwrapped,
    ]
    for e in envs:
        assert e.tuning_spec == want and e.core.spec == want
        assert e.cfg.randomization.split == "test" and e.core.obs_dim == 28
    venv = gym.make_vec(
        mre.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
        action_mode="cell", reward_mode="nis", split="test", obs_history=2, **SHORT,
    )  # fmt: skip
    assert venv.unwrapped.tuning_spec == dataclasses.replace(want, num_envs=3)
    assert CovarianceTuningVectorEnv(3, "default/uncertain-dynamics", "cell").tuning_spec == TuningSpec(
        action_mode="cell", num_envs=3
    )
    cfg = mre.get_scenario("default/uncertain-dynamics", **SHORT)
    core = TuningCore(cfg, 2, "cell", "nis", obs_history=2)
    assert core.spec == TuningSpec(
        scenario=cfg, action_mode="cell", reward_mode="nis", obs_history=2, num_envs=2
    )
    with pytest.raises(ValueError, match="action_mode='joint-cell': must be one of"):
        TuningCore(cfg, action_mode="joint-cell")


def test_a_spec_passes_through_gym_make_and_make_vec() -> None:
    spec = TuningSpec(action_mode="joint-cell", obs_history=3, overrides=SHORT)
    env = gym.make(mre.ENV_ID, tuning_spec=spec)
    assert env.unwrapped.tuning_spec is spec and env.observation_space.shape == (6 * 3 * 14,)
    assert env.unwrapped.core.action_mode == "cell" and env.action_space.n == 16
    venv = gym.make_vec(mre.ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", tuning_spec=spec)
    assert venv.num_envs == 4 and venv.unwrapped.tuning_spec == dataclasses.replace(spec, num_envs=4)
    with pytest.raises(ValueError, match="num_envs=4: the tuning_spec has num_envs=2"):
        CovarianceTuningVectorEnv(4, tuning_spec=dataclasses.replace(spec, num_envs=2))
    assert build_core(dataclasses.replace(spec, num_envs=5)).batch_size == 5


def test_a_spec_and_keywords_together_are_refused() -> None:
    spec = TuningSpec(overrides=SHORT)
    with pytest.raises(ValueError, match=r"tuning_spec given with \['obs_history', 'plant__horizon'\]"):
        CovarianceTuningEnv(obs_history=2, tuning_spec=spec, plant__horizon=2.0)
    # a keyword at its default is no second description
    assert (
        CovarianceTuningEnv(action_mode="move", divergence_penalty=-10, tuning_spec=spec).tuning_spec is spec
    )
    with pytest.raises(ValueError, match="tuning_spec='move': must be a TuningSpec or None"):
        CovarianceTuningEnv(tuning_spec="move")
    with pytest.raises(ValueError, match=r"num_envs=2: CovarianceTuningEnv runs one scenario"):
        CovarianceTuningEnv.from_spec(dataclasses.replace(spec, num_envs=2))
    with pytest.raises(ValueError, match="num_envs=2: MasRukfParallelEnv runs one scenario"):
        MasRukfParallelEnv.from_spec(dataclasses.replace(spec, num_envs=2))
    with pytest.raises(
        ValueError, match=r"action_mode='joint-cell': must be one of \['move', 'cell', 'continuous'\]"
    ):
        MasRukfParallelEnv.from_spec(dataclasses.replace(spec, action_mode="joint-cell"))


def test_a_spec_is_a_frozen_value() -> None:
    a = TuningSpec(obs_history=2, overrides=SHORT)
    b = TuningSpec(obs_history=2, overrides=dict(SHORT))
    assert a == b and hash(a) == hash(b) and a != dataclasses.replace(a, obs_history=3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.obs_history = 3  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(a)) == a and a.cfg.plant.horizon == 1.0
    assert "ScenarioConfig 'default/uncertain-dynamics'" in repr(TuningSpec(scenario=a.cfg))
    with pytest.raises(ValueError, match="obs_history=0"):
        dataclasses.replace(a, obs_history=0)


def test_setting_max_cycles_keeps_the_spec_true_and_validated() -> None:
    import mas_rukf_env as mre

    env = mre.parallel_env()
    env.max_cycles = 3
    assert env.tuning_spec.max_cycles == 3 and env.core.max_cycles == 3
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, trunc, _ = env.step({a: 4 for a in env.agents})
    assert all(trunc.values())
    with pytest.raises(ValueError, match="max_cycles=0"):
        env.max_cycles = 0
    assert env.tuning_spec.max_cycles == 3
