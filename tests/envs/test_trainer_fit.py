"""What third-party trainers rely on: unknown keyword arguments are a TypeError (TorchRL's GymEnv
retries without them), unknown reset options an error, errors in the user's shapes, registered
scenarios in spawned workers."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.envs import CovarianceTuningEnv, CovarianceTuningVectorEnv
from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv
from mas_rukf_env.errors import UnknownArgumentError

SHORT = {"plant__horizon": 0.5}

FRONT_ENDS = {
    "gym.make": lambda **kw: gym.make(mre.ENV_ID, **kw),
    "parallel_env": lambda **kw: mre.parallel_env(**kw),
    "vector": lambda **kw: CovarianceTuningVectorEnv(num_envs=2, **kw),
    "make_vec": lambda **kw: gym.make_vec(
        mre.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kw
    ),
    "sb3": lambda **kw: SB3ParameterSharingVecEnv(num_scenarios=2, **kw),
}


@pytest.mark.parametrize("front", FRONT_ENDS)
def test_unknown_keyword_is_a_type_error_and_a_value_error(front):
    make = FRONT_ENDS[front]
    # the words TorchRL's GymEnv looks for before it retries without frameskip
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'frameskip' \(frameskip=1\)"):
        make(frameskip=1, **SHORT)
    with pytest.raises(ValueError, match=r"frameskip=1"):  # what callers caught before
        make(frameskip=1, **SHORT)
    with pytest.raises(UnknownArgumentError, match=r"has no field 'bogus'"):
        make(plant__bogus=1)
    # a bad value of a known key stays a plain ValueError
    with pytest.raises(ValueError) as e:
        make(plant__horizon=-1.0)
    assert not isinstance(e.value, TypeError)


def test_torchrl_style_retry_without_frameskip():
    """TorchRL's GymEnv passes frameskip=1 and retries without it on a TypeError only."""

    def make(env_id, **kwargs):
        try:
            return gym.make(env_id, frameskip=1, **kwargs)
        except TypeError as err:  # torchrl/envs/libs/gym.py, GymEnv._build_env
            if "unexpected keyword argument 'frameskip'" not in str(err):
                raise
            return gym.make(env_id, **kwargs)

    env = make(mre.ENV_ID, **SHORT)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape


def test_single_env_reports_shapes_in_its_own_terms():
    env = CovarianceTuningEnv(action_mode="move", **SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected shape \(6,\) for action_mode='move', got \(5,\)"):
        env.step(np.zeros(5, dtype=np.int64))
    cenv = CovarianceTuningEnv(action_mode="continuous", **SHORT)
    cenv.reset(seed=0)
    with pytest.raises(
        ValueError, match=r"expected shape \(6, 2\) for action_mode='continuous', got \(12,\)"
    ):
        cenv.step(np.zeros(12))


RESETTERS = {
    "gym": (lambda: gym.make(mre.ENV_ID, **SHORT), ()),
    "parallel": (lambda: mre.parallel_env(**SHORT), ()),
    "vector": (lambda: CovarianceTuningVectorEnv(num_envs=2, **SHORT), ("reset_mask",)),
}


@pytest.mark.parametrize("kind", RESETTERS)
def test_unknown_reset_options_are_an_error(kind):
    make, allowed = RESETTERS[kind]
    env = make()
    env.reset(seed=0, options=None)
    env.reset(seed=0, options={})
    with pytest.raises(UnknownArgumentError, match=r"unknown option\(s\) \['mask'\]") as e:
        env.reset(seed=0, options={"mask": [True, False]})
    assert str(list(allowed)) in str(e.value) if allowed else "takes none" in str(e.value)
    with pytest.raises(ValueError, match="must be a dict"):
        env.reset(seed=0, options=[("reset_mask", True)])


def _ring_scenario() -> mre.ScenarioConfig:
    base = mre.get_scenario("default/uncertain-dynamics", plant__horizon=0.3)
    return dataclasses.replace(base, name="test/spawned-ring")


def test_registered_scenario_in_spawned_workers(capfd):
    """register_scenario() lives in the registering process; spawned workers get the config."""
    cfg = _ring_scenario()
    mre.register_scenario(cfg)
    registered = mre.get_scenario("test/spawned-ring")  # resolved here, pickled to the workers
    by_config = gym.vector.AsyncVectorEnv(
        [lambda: gym.make(mre.ENV_ID, scenario=registered)] * 2, context="spawn"
    )
    try:
        obs, _ = by_config.reset(seed=[0, 1])
        assert obs.shape == (2, cfg.n_agents * 14)
        _, rew, term, _, _ = by_config.step(by_config.action_space.sample())
        assert rew.shape == (2,) and not term.any()
    finally:
        by_config.close()
    by_name = [lambda: gym.make(mre.ENV_ID, scenario="test/spawned-ring")]
    with pytest.raises(Exception):  # noqa: B017  (the worker dies; gymnasium reports a broken pipe)
        gym.vector.AsyncVectorEnv(by_name, context="spawn", shared_memory=False).reset(seed=0)
    msg = capfd.readouterr().err  # the worker's own error, with the way out
    assert (
        "KeyError" in msg
        and "test/spawned-ring" in msg
        and "register_scenario" in msg
        and "ScenarioConfig" in msg
    )


def test_rendering_without_matplotlib_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'mas-rukf-env\[plots\]'"):
        CovarianceTuningEnv(render_mode="rgb_array", **SHORT)
    CovarianceTuningEnv(render_mode="ansi", **SHORT).reset(seed=0)  # text needs nothing
