"""Rendering: rgb_array frames, ansi tables, the human fallback, PettingZoo's render_test."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import render_test

import mas_rukf_env as mre
from mas_rukf_env.envs import CovarianceTuningEnv, CovarianceTuningVectorEnv, render

SHORT = {"plant__horizon": 2.0}


def test_pettingzoo_render_test() -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*render_mode='human'.*")
        render_test(lambda render_mode=None: mre.env(render_mode=render_mode, **SHORT))


def test_rgb_frame(tmp_path) -> None:
    par = mre.parallel_env(scenario="default/comm-delay", render_mode="rgb_array", plant__horizon=6.0)
    par.reset(seed=0)
    rng = np.random.default_rng(0)
    f0 = par.render()
    for _ in range(40):
        par.step({a: int(rng.integers(5)) for a in par.agents})
    f1 = par.render()
    assert f1.shape == f0.shape and f1.ndim == 3 and f1.shape[2] == 3 and f1.dtype == np.uint8
    assert f1.shape[0] >= 300 and f1.shape[1] >= 600
    assert len(np.unique(f1.reshape(-1, 3), axis=0)) > 20  # drawn, not blank
    assert not np.array_equal(f0, f1)  # the agents moved
    import matplotlib.image as mpimg

    mpimg.imsave("/tmp/mas_rukf_frame.png", f1)
    mpimg.imsave(tmp_path / "frame.png", f1)
    par.close()


def test_rgb_frame_after_divergence_and_in_continuous_mode() -> None:
    env = CovarianceTuningEnv(
        scenario="paper/uncertain-dynamics", action_mode="continuous", render_mode="rgb_array"
    )
    env.reset(seed=0)
    while True:
        *_, term, trunc, _ = env.step(np.full((6, 2), -1.0, dtype=np.float32))
        if term or trunc:
            break
    assert term
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3


def test_ansi() -> None:
    par = mre.parallel_env(render_mode="ansi", **SHORT)
    par.reset(seed=0)
    par.step(dict.fromkeys(par.agents, 0))
    text = par.render()
    lines = text.splitlines()
    assert isinstance(text, str) and len(lines) == 2 + 6
    assert "period 1/20" in lines[0] and "running" in lines[0]
    assert lines[2].split()[1] == "(1,3)"  # agent 0 moved up from the initial cell (0, 3)


def test_human_falls_back_with_one_warning(monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(render.sys, "platform", "linux")
    monkeypatch.setattr(render, "_HUMAN_WARNED", False)
    par = mre.parallel_env(render_mode="human", **SHORT)
    par.reset(seed=0)
    with pytest.warns(UserWarning, match="no-op") as rec:
        assert par.render() is None
        assert par.render() is None
        other = CovarianceTuningEnv(render_mode="human", **SHORT)
        other.reset(seed=0)
        assert other.render() is None
    assert len([w for w in rec if "no-op" in str(w.message)]) == 1


def test_render_modes_and_errors() -> None:
    assert mre.parallel_env(**SHORT).render_mode is None
    with pytest.raises(ValueError, match="render_mode"):
        mre.parallel_env(render_mode="rgb")
    par = mre.parallel_env(render_mode="rgb_array", **SHORT)
    with pytest.raises(RuntimeError):
        par.render()
    none_env = CovarianceTuningEnv(**SHORT)
    none_env.reset(seed=0)
    assert none_env.render() is None


def test_vector_render() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=2, render_mode="ansi", **SHORT)
    venv.reset(seed=0)
    out = venv.render()
    assert isinstance(out, tuple) and len(out) == 2 and all(isinstance(s, str) for s in out)
    venv = CovarianceTuningVectorEnv(num_envs=2, render_mode="rgb_array", **SHORT)
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and frames[0].dtype == np.uint8


def test_noise_events_are_shown() -> None:
    """An events scenario gets a timeline strip (red shading) and an ansi event column."""
    kw = {"plant__horizon": 4.0, "events__event_earliest": 0.2, "events__degradation_duration": (2.0, 3.0)}
    par = mre.parallel_env(scenario="default/sensor-degradation", render_mode="rgb_array", **kw)
    par.reset(seed=1)
    plain = mre.parallel_env(
        scenario="default/uncertain-dynamics", render_mode="rgb_array", plant__horizon=4.0
    )
    plain.reset(seed=1)
    core = par.unwrapped.core
    while not (core.state.vscale[0, int(core.state.k[0])] != 1.0).any():
        par.step({a: 4 for a in par.agents})
    frame, ref = par.render(), plain.render()

    def reddish(img):
        r, g, b = (img[..., c].astype(int) for c in range(3))
        return (r - g > 60) & (r - b > 60)

    h = frame.shape[0]
    assert reddish(frame[int(0.75 * h) :]).sum() > 200  # the timeline's shading
    assert reddish(ref[int(0.75 * ref.shape[0]) :]).sum() < 50
    text = render.render_ansi(core, 0)
    assert "event" in text.splitlines()[1] and "R x" in text
    assert "R x" not in render.render_ansi(plain.unwrapped.core, 0)
    par.close()
    plain.close()
