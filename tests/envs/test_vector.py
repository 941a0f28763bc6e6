"""Native vector env: N single envs == one vector env, bit for bit, including autoresets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import mas_rukf_env  # noqa: F401  (registers the env id)
from mas_rukf_env.envs import OBS_DIM, CovarianceTuningEnv, CovarianceTuningVectorEnv

ENV_ID = "mas_rukf_env/CovarianceTuning-v0"


def test_make_vec_with_vector_entry_point() -> None:
    venv = gym.make_vec(ENV_ID, num_envs=64, vectorization_mode="vector_entry_point", plant__horizon=1.0)
    assert isinstance(venv, CovarianceTuningVectorEnv) and venv.num_envs == 64
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.single_observation_space.shape == (6 * OBS_DIM,)
    assert venv.observation_space.shape == (64, 6 * OBS_DIM)
    assert venv.single_action_space == gym.spaces.MultiDiscrete([5] * 6)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (64, 6 * OBS_DIM) and obs.dtype == np.float32 and obs in venv.observation_space
    assert info["cell"].shape == (64, 6, 2) and info["_cell"].all()
    venv.action_space.seed(0)
    obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
    assert rew.shape == (64,) and rew.dtype == np.float64 and term.shape == trunc.shape == (64,)
    assert obs in venv.observation_space
    # different seeds give different trajectories
    assert len({obs[b].tobytes() for b in range(64)}) == 64
    venv.close()


def _single_rollout(seeds, actions, action_mode, kwargs, same_step=False):
    """N single envs driven with the vector env's autoreset semantics."""
    envs = [CovarianceTuningEnv(action_mode=action_mode, **kwargs) for _ in seeds]
    obs = [e.reset(seed=s) for e, s in zip(envs, seeds)]
    out = [([o for o, _ in obs], None, None, None, [i for _, i in obs], None)]
    need_reset = [False] * len(envs)
    for act in actions:
        step = []
        for b, e in enumerate(envs):
            if need_reset[b]:
                o, i = e.reset()
                step.append((o, 0.0, False, False, i, None))
                need_reset[b] = False
                continue
            o, r, te, tr, i = e.step(act[b])
            final = None
            if (te or tr) and same_step:
                final = (o, i)
                o, i = e.reset()
            elif te or tr:
                need_reset[b] = True
            step.append((o, r, te, tr, i, final))
        out.append(tuple(list(x) for x in zip(*step)))
    return out


def _check_equal(vec_out, single_out, same_step=False):
    for t, ((vo, vr, vte, vtr, vi), (so, sr, ste, str_, si, sfinal)) in enumerate(zip(vec_out, single_out)):
        np.testing.assert_array_equal(vo, np.stack(so), err_msg=f"obs at step {t}")
        if t > 0:
            np.testing.assert_array_equal(vr, np.array(sr), err_msg=f"reward at step {t}")
            np.testing.assert_array_equal(vte, np.array(ste))
            np.testing.assert_array_equal(vtr, np.array(str_))
        for key in si[0]:
            np.testing.assert_array_equal(
                vi[key], np.stack([np.asarray(d[key]) for d in si]), err_msg=f"info {key} at step {t}"
            )
        if same_step and t > 0:
            done = np.array([f is not None for f in sfinal])
            if done.any():
                np.testing.assert_array_equal(vi["_final_obs"], done)
                for b in np.flatnonzero(done):
                    np.testing.assert_array_equal(vi["final_obs"][b], sfinal[b][0])
                    assert vi["final_info"]["t_div"][b] == sfinal[b][1]["t_div"]
            else:
                assert "final_obs" not in vi


@pytest.mark.parametrize(
    ("scenario", "action_mode", "same_step"),
    [
        ("default/uncertain-dynamics", "move", False),
        ("paper/comm-delay", "cell", False),
        ("default/comm-delay", "continuous", False),
        ("default/comm-uncertainty", "joint-cell", False),
        ("default/uncertain-dynamics", "move", True),
    ],
)
def test_vector_equals_single_envs_bit_for_bit(scenario, action_mode, same_step) -> None:
    seeds = [3, 10, 11]
    kwargs = {"scenario": scenario, "plant__horizon": 1.0}  # 10 steps per episode: autoresets happen
    mode = AutoresetMode.SAME_STEP if same_step else AutoresetMode.NEXT_STEP
    venv = CovarianceTuningVectorEnv(num_envs=3, action_mode=action_mode, autoreset_mode=mode, **kwargs)
    venv.action_space.seed(1)
    actions = [venv.action_space.sample() for _ in range(35)]
    vo, vi = venv.reset(seed=seeds)
    vec_out = [(vo, None, None, None, vi)]
    n_done = 0
    for act in actions:
        o, r, te, tr, i = venv.step(act)
        n_done += int((te | tr).sum())
        vec_out.append((o, r, te, tr, i))
    assert n_done >= 6  # at least two episode ends per sub-env
    _check_equal(vec_out, _single_rollout(seeds, actions, action_mode, kwargs, same_step), same_step)


def test_next_step_autoreset_semantics() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=2, plant__horizon=0.5)
    venv.reset(seed=0)
    acts = np.full((2, 6), 4)
    for _ in range(4):
        venv.step(acts)
    obs, rew, term, trunc, _ = venv.step(acts)
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, info = venv.step(acts)  # the reset step
    np.testing.assert_array_equal(rew, 0.0)
    assert not (term | trunc).any()
    assert np.all(obs.reshape(2, 6, OBS_DIM)[:, :, 10] == 0.0) and np.all(info["period"] == 0)


def test_reset_seeds() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=3, plant__horizon=1.0)
    obs, _ = venv.reset(seed=40)
    for b in range(3):
        single, _ = CovarianceTuningEnv(plant__horizon=1.0).reset(seed=40 + b)
        np.testing.assert_array_equal(obs[b], single)
    # reset_mask resets only the masked sub-environments
    venv.step(np.zeros((3, 6), dtype=np.int64))
    before = venv.core.state.x.copy()
    obs, info = venv.reset(seed=[None, 41, None], options={"reset_mask": np.array([False, True, False])})
    assert info["_cell"].tolist() == [False, True, False]
    np.testing.assert_array_equal(venv.core.state.x[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(venv.core.periods, [1, 0, 1])
    with pytest.raises(ValueError):
        venv.reset(seed=[1, 2])


def test_disabled_autoreset_requires_a_masked_reset() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=2, plant__horizon=0.2, autoreset_mode="Disabled")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 6), dtype=np.int64))
    _, _, _, trunc, _ = venv.step(np.zeros((2, 6), dtype=np.int64))
    assert trunc.all()
    with pytest.raises(RuntimeError):
        venv.step(np.zeros((2, 6), dtype=np.int64))
    venv.reset(options={"reset_mask": np.array([True, True])})
    venv.step(np.zeros((2, 6), dtype=np.int64))


def test_invalid_actions_change_nothing() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=4, plant__horizon=1.0)
    with pytest.raises(RuntimeError):
        venv.step(np.zeros((4, 6), dtype=np.int64))
    venv.reset(seed=0)
    x = venv.core.state.x.copy()
    bad = np.zeros((4, 6), dtype=np.int64)
    bad[2, 3] = 7
    for a in (bad, np.zeros((3, 6), dtype=np.int64), np.zeros((4, 6))):
        with pytest.raises(ValueError):
            venv.step(a)
    np.testing.assert_array_equal(venv.core.state.x, x)
    assert np.all(venv.core.periods == 0)


@pytest.mark.parametrize("n", [1, 5])
def test_observations_within_bounds(n: int) -> None:
    venv = CovarianceTuningVectorEnv(
        num_envs=n, scenario="paper/uncertain-dynamics", action_mode="continuous", plant__horizon=12.0
    )
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=0)
    diverged = 0
    for _ in range(120):
        # near the lowest q and r: the paper's system loses the plant (divergence)
        act = np.clip(-1 + 0.1 * rng.random(venv.action_space.shape), -1, 1).astype(np.float32)
        obs, _, term, _, _ = venv.step(act)
        diverged += int(term.sum())
        assert obs.dtype == np.float32 and obs in venv.observation_space
    assert diverged > 0  # the paper's system diverges: the bounds hold after divergence too
