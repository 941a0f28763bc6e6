"""Same seed, same trajectory, bit for bit.

* across processes (with different ``PYTHONHASHSEED``): a subprocess runs short episodes on every
  front end and prints a SHA-256 of every observation, reward, flag and info;
* across the single env and the vector env, and regardless of how many other sub-environments a
  vector env holds (sub-env 0 of N = 1, 4, 16, and sub-env k against a single env with seed k);
* adding a noise source does not shift the others: every source has its own generator
  (:mod:`mas_rukf_env.core.rng`), so turning on measurement or link dropouts (or a fault mode)
  leaves the process, measurement, probe, init and domain streams drawing exactly the same
  numbers. Checked three ways: a dropout probability of 1e-300 (the dropout stream is drawn,
  nothing is ever dropped) gives the identical closed loop; with true-state feedback (so
  estimates cannot steer the plant) the true plant trajectory is identical with and without
  real dropouts; and the other streams' generator states match step by step.

Run as a script (``python tests/reliability/test_determinism.py``) it prints the hashes as JSON.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.core.rng import SOURCES
from mas_rukf_env.envs import CovarianceTuningEnv, CovarianceTuningVectorEnv
from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv

ROOT = Path(__file__).resolve().parents[2]

# every noise source active: domain randomisation, sampled initial errors, process and
# measurement noise, measurement and link dropouts, safe-mode random probes, a real delay
NOISY: dict[str, Any] = {
    "scenario": "default/comm-delay",
    "randomize": True,
    "plant__horizon": 0.6,
    "measurement__dropout_prob": 0.2,
    "fault__link_dropout_prob": 0.3,
}


class Hasher:
    def __init__(self) -> None:
        self.h = hashlib.sha256()
        self.n = 0

    def add(self, v: Any) -> None:
        if isinstance(v, dict):
            for k in sorted(v, key=str):
                self.h.update(str(k).encode())
                self.add(v[k])
        elif isinstance(v, list | tuple) and not (v and isinstance(v[0], int | float | bool)):
            for x in v:
                self.add(x)
        else:
            a = np.ascontiguousarray(np.asarray(v))
            self.h.update(f"{a.dtype.str}{a.shape}".encode())
            self.h.update(a.tobytes())
        self.n += 1

    def hexdigest(self) -> str:
        return self.h.hexdigest()


def _actions(rng: np.random.Generator, shape: tuple[int, ...], mode: str) -> np.ndarray:
    if mode == "continuous":
        return rng.uniform(-1, 1, shape + (2,)).astype(np.float32)
    return rng.integers(0, 5 if mode == "move" else 16, size=shape)


def trajectory_hashes(seed: int = 11) -> dict[str, str]:
    """SHA-256 of two episodes on each front end (seeded reset, then an unseeded one)."""
    out: dict[str, str] = {}
    for mode in ("move", "continuous"):
        h = Hasher()
        par = mre.parallel_env(action_mode=mode, **NOISY)
        rng = np.random.default_rng(0)
        for ep in range(2):
            h.add(par.reset(seed=seed if ep == 0 else None))
            while par.agents:
                a = _actions(rng, (6,), mode)
                h.add(par.step({ag: a[i] for i, ag in enumerate(par.possible_agents)}))
        out[f"parallel-{mode}"] = h.hexdigest()

        h = Hasher()
        env = CovarianceTuningEnv(action_mode=mode, **NOISY)
        rng = np.random.default_rng(0)
        for ep in range(2):
            h.add(env.reset(seed=seed if ep == 0 else None))
            done = False
            while not done:
                o, r, te, tr, info = env.step(_actions(rng, (6,), mode))
                h.add((o, r, te, tr, info))
                done = te or tr
        out[f"gym-{mode}"] = h.hexdigest()

        h = Hasher()
        venv = CovarianceTuningVectorEnv(num_envs=4, action_mode=mode, **NOISY)
        rng = np.random.default_rng(0)
        h.add(venv.reset(seed=seed))
        for _ in range(2 * venv.core.episode_length + 1):
            h.add(venv.step(_actions(rng, (4, 6), mode)))
        out[f"vector-{mode}"] = h.hexdigest()

        h = Hasher()
        sb3 = SB3ParameterSharingVecEnv(num_scenarios=3, action_mode=mode, **NOISY)
        sb3.seed(seed)
        rng = np.random.default_rng(0)
        h.add(sb3.reset())
        for _ in range(2 * sb3.venv.core.episode_length):
            obs, r, d, infos = sb3.step(_actions(rng, (18,), mode))
            h.add((obs, r, d, [sorted(map(str, i.items())) for i in infos]))
        out[f"sb3-{mode}"] = h.hexdigest()
    return out


def _in_subprocess(hashseed: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONHASHSEED": hashseed}
    res = subprocess.run(
        [sys.executable, str(Path(__file__).resolve())],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_same_seed_same_hash_across_processes() -> None:
    here = trajectory_hashes()
    a = _in_subprocess("0")
    b = _in_subprocess("12345")
    assert a == b == here
    assert len(set(here.values())) == len(here)  # different front ends / modes differ
    assert trajectory_hashes(seed=12) != here  # and the seed matters


# --------------------------------------------------------------------------------------------
# single env == vector env, whatever else the vector env holds
# --------------------------------------------------------------------------------------------


def _run_vector(N: int, seed: int, steps: int, rng0: np.random.Generator, **kw: Any) -> list[tuple]:
    """Sub-env 0's trajectory (obs, reward, flags, infos) in a vector env of N."""
    venv = CovarianceTuningVectorEnv(num_envs=N, **{**NOISY, **kw})
    other = np.random.default_rng(1000 + N)  # the other sub-envs get unrelated actions
    obs, info = venv.reset(seed=seed)
    traj = [(obs[0], {k: v[0] for k, v in info.items() if not k.startswith("_")})]
    for _ in range(steps):
        a = other.integers(0, 5, size=(N, 6))
        a[0] = rng0.integers(0, 5, size=6)
        obs, r, te, tr, info = venv.step(a)
        traj.append((obs[0], r[0], te[0], tr[0], {k: v[0] for k, v in info.items() if not k.startswith("_")}))
    return traj


def _same(t1: list, t2: list) -> None:
    h1, h2 = Hasher(), Hasher()
    for x in t1:
        h1.add(x)
    for x in t2:
        h2.add(x)
    assert h1.n == h2.n and h1.hexdigest() == h2.hexdigest()


def test_sub_env_0_is_the_same_in_vector_envs_of_1_4_16() -> None:
    steps = 3 * 6 + 2  # three episodes of 6 periods (NEXT_STEP autoresets in between)
    ref = _run_vector(1, 21, steps, np.random.default_rng(5))
    for N in (4, 16):
        _same(ref, _run_vector(N, 21, steps, np.random.default_rng(5)))


def test_vector_sub_env_k_equals_a_single_env_seeded_k() -> None:
    N, seed, k = 16, 40, 11
    venv = CovarianceTuningVectorEnv(num_envs=N, autoreset_mode="SameStep", **NOISY)
    env = CovarianceTuningEnv(**NOISY)
    rng = np.random.default_rng(2)
    vo, _ = venv.reset(seed=seed)
    so, _ = env.reset(seed=seed + k)
    np.testing.assert_array_equal(vo[k], so)
    for _ in range(2 * env.core.episode_length):
        a = rng.integers(0, 5, size=(N, 6))
        vo, vr, vte, vtr, vinfo = venv.step(a)
        so, sr, ste, strn, _ = env.step(a[k])
        if ste or strn:
            np.testing.assert_array_equal(vinfo["final_obs"][k], so)
            so, _ = env.reset()
        np.testing.assert_array_equal(vo[k], so)
        assert vr[k] == sr and vte[k] == ste and vtr[k] == strn
        np.testing.assert_array_equal(venv.core.state.x[k], env.core.state.x[0])


# --------------------------------------------------------------------------------------------
# a new noise source does not shift the others
# --------------------------------------------------------------------------------------------


def _closed_loop(steps: int = 8, seed: int = 3, **kw: Any) -> dict[str, Any]:
    """Run the gym env with fixed actions; return states, observations and stream states."""
    env = CovarianceTuningEnv(**{"plant__horizon": 1.0, "randomize": True, **kw})
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"obs": [obs], "x": [env.core.state.x.copy()], "xf": [], "rewards": [], "rng": []}
    out["episode_noise"] = (env.core.state.Q_true.copy(), env.core.state.R_true.copy())
    out["fault_scale"] = env.core.state.fault_scale.copy()
    for _ in range(steps):
        obs, r, te, tr, _ = env.step(rng.integers(0, 5, size=6))
        out["obs"].append(obs)
        out["rewards"].append(r)
        out["x"].append(env.core.state.x.copy())
        out["xf"].append(env.core.state.xf.copy())
        out["rng"].append({s: getattr(env.core.streams[0], s).bit_generator.state for s in SOURCES})
        assert not (te or tr)
    return out


def _eq(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_eq(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_eq(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return a == b


def _streams(run: dict[str, Any], names: tuple[str, ...]) -> list[dict[str, Any]]:
    return [{s: st[s] for s in names} for st in run["rng"]]


@pytest.fixture
def equal_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """The env draws its streams a block of periods ahead (``core.drawahead``), and the
    link-dropout uniforms would make the block shorter: with blocks of one length in both runs,
    the streams' positions compare too."""
    from mas_rukf_env.core import drawahead

    monkeypatch.setattr(drawahead, "BLOCK_BYTES", 1 << 20)


OTHER_THAN = {
    "meas_dropout": tuple(s for s in SOURCES if s != "meas_dropout"),
    "link_dropout": tuple(s for s in SOURCES if s != "link_dropout"),
}


@pytest.mark.parametrize("scenario", ["default/comm-delay", "paper/comm-uncertainty+range-bearing"])
def test_dropouts_drawn_but_never_dropping_change_nothing(scenario: str, equal_blocks: None) -> None:
    off = _closed_loop(scenario=scenario)
    for kw, source in (
        ({"measurement__dropout_prob": 1e-300}, "meas_dropout"),
        ({"fault__link_dropout_prob": 1e-300}, "link_dropout"),
    ):
        on = _closed_loop(scenario=scenario, **kw)
        # the closed loop is bit-for-bit the same ...
        for key in ("obs", "rewards", "x", "xf", "episode_noise", "fault_scale"):
            assert _eq(on[key], off[key]), (kw, key)
        # ... every other stream drew exactly the same numbers ...
        assert _eq(_streams(on, OTHER_THAN[source]), _streams(off, OTHER_THAN[source]))
        # ... and the dropout stream really was drawn (only in the run that has dropouts)
        assert not _eq(_streams(on, (source,)), _streams(off, (source,)))
        assert _eq(_streams(off, (source,))[-1], _streams(off, (source,))[0])


def test_real_dropouts_do_not_shift_the_plant_noise(equal_blocks: None) -> None:
    """With true-state feedback the estimates cannot steer the plant, so the true trajectory
    (driven by the process-noise stream alone) is identical whatever is dropped."""
    base = {"scenario": "default/uncertain-dynamics", "controller__feedback": "true"}
    off = _closed_loop(**base)
    for kw in (
        {"measurement__dropout_prob": 0.5},
        {"measurement__dropout_prob": 1.0},
        {"fault__link_dropout_prob": 0.7},
        {"measurement__dropout_prob": 0.3, "fault__link_dropout_prob": 0.3},
    ):
        on = _closed_loop(**base, **kw)
        assert _eq(on["x"], off["x"]), kw  # the true plant trajectory
        assert _eq(on["episode_noise"], off["episode_noise"]) and _eq(on["fault_scale"], off["fault_scale"])
        keep = ("init", "domain", "process", "measurement", "probe", "policy")
        assert _eq(_streams(on, keep), _streams(off, keep)), kw
        if kw.get("measurement__dropout_prob", 0) > 0:
            assert not _eq(on["xf"], off["xf"]), kw  # the filters did see the dropouts


def test_fault_modes_do_not_shift_any_stream() -> None:
    """Turning on a communication fault changes the loop, not the numbers any stream draws."""
    runs = {
        mode: _closed_loop(scenario="default/uncertain-dynamics", fault__mode=mode, steps=5)
        for mode in ("none", "uncertainty", "delay", "phase")
    }
    ref = runs.pop("none")
    for mode, run in runs.items():
        assert _eq(run["rng"], ref["rng"]), mode
        assert _eq(run["x"][0], ref["x"][0]) and _eq(run["episode_noise"], ref["episode_noise"])
        assert not _eq(run["x"], ref["x"]), mode  # the fault does act


def test_domain_randomisation_draws_only_from_the_domain_stream() -> None:
    on = _closed_loop(scenario="default/uncertain-dynamics", randomize=True, steps=4)
    off = _closed_loop(scenario="default/uncertain-dynamics", randomize=False, steps=4)
    keep = tuple(s for s in SOURCES if s != "domain")
    assert _eq(_streams(on, keep), _streams(off, keep))
    assert _eq(on["obs"][0], off["obs"][0])  # same initial estimates (init stream)


if __name__ == "__main__":
    print(json.dumps(trajectory_hashes()))
