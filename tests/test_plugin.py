"""Tuners and reward modes from outside the package: ``register_tuner``, ``register_reward_mode``
and the entry points of ``examples/plugin`` (installed as pip would: its module and a
``*.dist-info`` with its ``entry_points.txt`` on ``sys.path``, in a subprocess)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from tuner_helpers import StayInCell

import mas_rukf_env as mre
from mas_rukf_env import tuners
from mas_rukf_env.core.layout import OUT

PLUGIN = Path(__file__).parent.parent / "examples" / "plugin"
SHORT = {"plant__horizon": 0.5}  # five decision periods


def test_a_registered_tuner_runs_by_name_in_its_mode(clean_registries):
    from mas_rukf_env.agents import make_tuner

    entry = mre.register_tuner("stay-in-cell", StayInCell)
    assert entry.action_mode is None and entry.family == "user"
    tuner, mode = make_tuner("stay-in-cell")
    assert isinstance(tuner, StayInCell) and mode == "cell"  # the tuner's own action_mode
    cfg = mre.get_scenario("default/uncertain-dynamics", **SHORT)
    res = mre.simulate(cfg, "stay-in-cell", seed=1)
    assert res.estimator == "stay-in-cell" and np.all(res.cells == (1, 1))
    ref = mre.simulate(cfg, StayInCell(), seed=1)
    np.testing.assert_array_equal(res.x_hat, ref.x_hat)
    assert "stay-in-cell" in tuners.tuner_names()
    from mas_rukf_env.train.study.evaluate import BASELINE_CHOICES
    from mas_rukf_env.train.study.reproduce import ESTIMATOR_CHOICES

    assert "stay-in-cell" in BASELINE_CHOICES and "stay-in-cell" in ESTIMATOR_CHOICES
    assert "no-such-tuner" not in BASELINE_CHOICES


def test_register_tuner_refuses_what_it_cannot_take(clean_registries):
    for name in ("heuristic", "rukf", "aukf", "best-constant"):
        with pytest.raises(ValueError, match="built-in name"):
            mre.register_tuner(name, StayInCell)
    for name in ("fixed:1,1", "a b", "", "mod:fn", 3):
        with pytest.raises(ValueError, match="must be a non-empty string"):
            mre.register_tuner(name, StayInCell)
    with pytest.raises(ValueError, match="not callable"):
        mre.register_tuner("x", StayInCell())
    with pytest.raises(ValueError, match="action_mode='grid'"):
        mre.register_tuner("x", StayInCell, action_mode="grid")
    mre.register_tuner("x", StayInCell)
    with pytest.raises(ValueError, match="already registered"):
        mre.register_tuner("x", StayInCell)
    mre.register_tuner("x", StayInCell, action_mode="cell", replace=True)
    mre.register_tuner("not-a-tuner", lambda: 3)
    with pytest.raises(TypeError, match="has no reset"):
        mre.resolve("not-a-tuner").make_tuner()


def test_a_registered_reward_mode_is_the_env_reward_clipped_and_penalised(clean_registries):
    mre.register_reward_mode("neg-nis", lambda out, cfg, adv: -out.nis[..., OUT])
    mre.register_reward_mode("nan", lambda out, cfg, adv: np.nan)
    with pytest.raises(ValueError, match="a built-in mode"):
        mre.register_reward_mode("energy", lambda out, cfg, adv: 0.0)
    env = mre.parallel_env(reward_mode="neg-nis", **SHORT)
    ref = mre.parallel_env(**SHORT)  # energy: the same episode, the same feature 9
    obs, infos = env.reset(seed=0)
    ref.reset(seed=0)
    while env.agents:
        acts = dict.fromkeys(env.agents, 4)
        obs, rew, _, _, infos = env.step(acts)
        robs, *_ = ref.step(acts)
        for a in env.agents:
            assert rew[a] == -infos[a]["nis"]
            np.testing.assert_array_equal(obs[a], robs[a])
    env = mre.parallel_env(reward_mode="nan", **SHORT)
    env.reset(seed=0)
    _, rew, *_ = env.step(dict.fromkeys(env.agents, 4))
    assert set(rew.values()) == {1e6}  # NaN counts as +REWARD_CLIP, as in the built-in modes
    with pytest.raises(ValueError, match=r"^reward_mode='no-such': must be one of \['energy'"):
        mre.parallel_env(reward_mode="no-such")


def _dist_info(site: Path, name: str, version: str, entry_points: dict[str, dict[str, str]]) -> None:
    d = site / f"{name.replace('-', '_')}-{version}.dist-info"
    d.mkdir(parents=True)
    (d / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    text = "".join(
        f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()) + "\n"
        for group, eps in entry_points.items()
    )
    (d / "entry_points.txt").write_text(text)


SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    import mas_rukf_env as mre
    from mas_rukf_env import reward_modes, tuners
    from mas_rukf_env._plugins import PluginError

    # listed by name, not imported
    assert "r-step" in tuners.tuner_names() and "nis-log" in reward_modes.reward_mode_names()
    assert "mas_rukf_plugin_example" not in sys.modules
    from mas_rukf_plugin_example import RStepTuner, nis_log_reward

    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
    res = mre.simulate(cfg, "r-step", seed=3)
    ref = mre.simulate(cfg, RStepTuner(), seed=3)
    assert res.estimator == "r-step"
    np.testing.assert_array_equal(res.x_hat, ref.x_hat)
    entry = tuners.tuner_entry("r-step")
    assert entry.source == "entry point of mas-rukf-plugin-example 0.1.0", entry.source

    from mas_rukf_env.train.cli import main
    assert main(["simulate", "--estimator", "r-step", "--seed", "1"]) in (0, None)

    from mas_rukf_env.train.benchmark import benchmark_episode, resolve_tuners
    (e,) = resolve_tuners(["r-step"])
    assert (e.label, e.family, e.kind) == ("r-step", "user", "policy"), e
    row = benchmark_episode(e, cfg, 20000, None)
    assert 0 < row["rmse_pen"] <= 10.0, row

    env = mre.parallel_env(reward_mode="nis-log", plant__horizon=1.0)
    env.reset(seed=0)
    _, rew, _, _, infos = env.step({a: 4 for a in env.agents})
    for a in env.agents:
        np.testing.assert_allclose(rew[a], -abs(np.log(infos[a]["nis"] / 2.0)))

    for call in (lambda: mre.simulate(cfg, "broken"), lambda: mre.parallel_env(reward_mode="broken-reward")):
        try:
            call()
        except PluginError as err:
            assert "broken-plugin 9.9" in str(err) and "no_such_module" in str(err), err
        else:
            raise AssertionError("a broken entry point loaded")
    print("plugin ok")
    """
)


def test_the_example_plugin_works_by_name_everywhere(tmp_path):
    """examples/plugin's entry points as pip would install them: simulate(), ``mas-rukf
    simulate``, ``mas-rukf benchmark``'s resolution, an env's reward_mode; a broken plugin's
    error names its distribution."""
    toml = pytest.importorskip("tomllib" if sys.version_info >= (3, 11) else "tomli")
    meta = toml.loads((PLUGIN / "pyproject.toml").read_text())["project"]
    site = tmp_path / "site"
    _dist_info(site, meta["name"], meta["version"], meta["entry-points"])
    _dist_info(
        site,
        "broken-plugin",
        "9.9",
        {"mas_rukf_env.tuners": {"broken": "no_such_module:make"},
         "mas_rukf_env.reward_modes": {"broken-reward": "no_such_module:fn"}},
    )  # fmt: skip
    path = os.pathsep.join([str(site), str(PLUGIN), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "plugin ok" in out.stdout
