"""The interpreted start (:mod:`mas_rukf_env.core._interp`): the twins give the machine code's
bits, a miss runs the twin while a background process compiles, a twin that raises falls back.

Each bit-for-bit case runs its twins in a child process with ``MAS_RUKF_INTERPRET=only`` and
compares with the compiled run of this process (the suite runs with ``off``)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mas_rukf_env.core import _interp, _jit, fasttrig

ROOT = Path(__file__).resolve().parents[2]

# (kind, scenario, overrides, steps): every sensor model, fault mode, noise event, dropout, probe
ENV_CASES = [
    ("gym", "default/uncertain-dynamics", {}, 4),
    ("gym", "default/sensor-degradation", {}, 3),
    ("gym", "default/comm-delay+range-bearing", {}, 3),
    (
        "gym",
        "paper/comm-uncertainty",
        {"measurement__dropout_prob": 0.3, "fault__link_dropout_prob": 0.3},
        3,
    ),
    ("gym", "default/process-bursts", {"tuning__mode": "safe", "tuning__probe": "random-move"}, 3),
    ("vector", "default/measurement-outliers", {}, 2),
]
ADAPT_CASES = ["aukf", "sage-husa", "vb-akf"]

RUNNER = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import gymnasium as gym
    import mas_rukf_env
    from mas_rukf_env.core import sim
    from mas_rukf_env.core.rng import make_streams

    def env_case(kind, scenario, overrides, steps):
        if kind == "gym":
            env = gym.make(mas_rukf_env.ENV_ID, scenario=scenario, **overrides)
        else:
            env = gym.make_vec(mas_rukf_env.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                               scenario=scenario, **overrides)
        obs, _ = env.reset(seed=5)
        env.action_space.seed(1)
        out, rew = [np.asarray(obs, dtype=float).ravel()], []
        for _ in range(steps):
            o, r, *_ = env.step(env.action_space.sample())
            out.append(np.asarray(o, dtype=float).ravel())
            rew.append(np.asarray(r, dtype=float).ravel())
        return np.concatenate(out), np.concatenate(rew)

    def adapt_case(est, steps):
        cfg = mas_rukf_env.get_scenario("default/sensor-degradation")
        streams = [make_streams(11), make_streams(12)]
        state = sim.init(cfg, streams, adapt=est)
        cp = sim.core_params(cfg)
        A = cfg.n_agents
        Q = np.broadcast_to(cp.Qnom, (2, A, 4, 4)).copy()
        R = np.broadcast_to(cp.Rnom, (2, A, 2, 2)).copy()
        choice = sim.FilterChoice(Q, R, Q, R)
        outs = []
        for _ in range(steps):
            state, out = sim.step(state, choice, streams, cfg, record=True)
            outs += [v.ravel() for v in state if isinstance(v, np.ndarray) and v.dtype == float]
            outs += [out.energy.ravel(), out.nis.ravel(), out.rmse.ravel(), out.x_hat.ravel()]
        return np.concatenate(outs), np.zeros(0)

    def run(cases):
        res = {}
        for i, case in enumerate(cases):
            a, b = env_case(*case) if case[0] != "adapt" else adapt_case(*case[1:])
            res[f"a{i}"], res[f"b{i}"] = a, b
        return res

    if __name__ == "__main__":
        cases = json.loads(sys.argv[2])
        np.savez(sys.argv[1], **run(cases))
    """
)


def _cases() -> list[list[object]]:
    return [list(c) for c in ENV_CASES] + [["adapt", est, 3] for est in ADAPT_CASES]


def _child(tmp_path: Path, mode: str, cases: list[list[object]], extra_env: dict[str, str] | None = None):
    script = tmp_path / "runner.py"
    script.write_text(RUNNER)
    out = tmp_path / f"{mode}.npz"
    env = dict(os.environ, MAS_RUKF_INTERPRET=mode, PYTHONPATH=str(ROOT), **(extra_env or {}))
    proc = subprocess.run(
        [sys.executable, str(script), str(out), json.dumps(cases)],
        env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(np.load(out)), proc.stderr


def _here(tmp_path: Path, cases: list[list[object]]) -> dict[str, np.ndarray]:
    import importlib.util

    script = tmp_path / "runner_here.py"
    script.write_text(RUNNER)
    spec = importlib.util.spec_from_file_location("_interp_runner", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.run(cases)


def test_twins_give_the_machine_codes_bits(tmp_path):
    """Env steps (every sensor, fault, event, dropout and probe mode, a vector env) and
    ``sim.step`` with every adaptive filter: the twins equal the machine code bit for bit."""
    cases = _cases()
    interpreted, _ = _child(tmp_path, "only", cases)
    compiled = _here(tmp_path, cases)
    assert interpreted.keys() == compiled.keys()
    for k in compiled:
        a, b = interpreted[k], compiled[k]
        assert a.shape == b.shape and (a.size > 0 or k.startswith("b")), k
        assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), (
            k, cases[int(k[1:])], int(np.sum(a != b)), float(np.nanmax(np.abs(a - b))),
        )  # fmt: skip


def _fma_compiled():
    from numba import njit

    @njit
    def f(a, b, c):
        return fasttrig.fma(a, b, c)

    return f


def test_py_fma_rounds_once_as_llvm_fma():
    f = _fma_compiled()
    rng = np.random.default_rng(0)
    vals = np.concatenate([
        rng.standard_normal(3000) * 10.0 ** rng.integers(-300, 300, 3000),
        [0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, 1.7976931348623157e308, 2.2250738585072014e-308],
        [math.inf, -math.inf, math.nan] * 30, [0.0, -0.0] * 300,
    ])  # fmt: skip
    triples = rng.choice(vals, size=(20000, 3))
    # products that nearly cancel c: where rounding twice would differ
    x = rng.standard_normal(2000)
    y = rng.standard_normal(2000)
    near = np.stack([x, y, -(x * y)], axis=1)
    for a, b, c in np.concatenate([triples, near]):
        want, got = f(a, b, c), _interp.py_fma(a, b, c)
        assert np.float64(want).tobytes() == np.float64(got).tobytes() or (
            math.isnan(want) and math.isnan(got)
        ), (a, b, c, want, got)
    # ties and near-ties of the final rounding: a * b is half an ulp of c, or a little more
    m = 1.0 + rng.integers(0, 2**52, 3000) * 2.0**-52
    for sign in (1.0, -1.0):
        for extra in (0.0, 2.0**-60, -(2.0**-60)):
            for c in m[:1000]:
                a, b = sign * (2.0**-27 + extra), 2.0**-26
                assert f(a, b, c) == _interp.py_fma(a, b, c) == _interp._fma_exact(a, b, c), (a, b, c)
    # numpy scalars (what a twin reads from arrays) round the same
    for a, b, c in triples[:2000]:
        got = _interp.py_fma(np.float64(a), np.float64(b), np.float64(c))
        assert np.float64(got).tobytes() == np.float64(f(a, b, c)).tobytes() or math.isnan(got)
    # the cases a * b + c gets wrong: exactly the error of the product, and signed zeros
    assert _interp.py_fma(0.1, 10.0, -1.0) == f(0.1, 10.0, -1.0) != 0.1 * 10.0 - 1.0
    assert math.copysign(1.0, _interp.py_fma(-0.0, 1.0, -0.0)) == -1.0
    assert math.copysign(1.0, _interp.py_fma(1.0, 1.0, -1.0)) == 1.0


def test_a_twin_calls_twins_only():
    from numba.core.dispatcher import Dispatcher

    from mas_rukf_env.core import kernel

    tw = _interp.twin(kernel.run_scenarios)
    assert tw is _interp.twin(kernel.run_scenarios)
    assert not isinstance(tw, Dispatcher)
    called = [v for v in tw.__globals__.values() if isinstance(v, Dispatcher)]
    assert called == []
    assert _interp.twin(fasttrig._reduce_pi).__globals__["fma"] is _interp.py_fma


@pytest.mark.parametrize(
    "raw, mode", [("", "auto"), ("auto", "auto"), ("OFF", "off"), ("0", "off"), ("only", "only")]
)
def test_interpret_mode(monkeypatch, raw, mode):
    monkeypatch.setenv(_interp.INTERPRET_VAR, raw)
    assert _interp.interpret_mode() == mode


def test_interpret_mode_refuses_unknown(monkeypatch):
    monkeypatch.setenv(_interp.INTERPRET_VAR, "sometimes")
    with pytest.raises(ValueError, match="auto, off, only"):
        _interp.interpret_mode()


@_jit.njit(error_model="numpy")
def _divide_into(a, x):  # type: ignore[no-untyped-def]
    a[0] = 7.0
    return 1.0 / x


def test_a_twin_that_raises_falls_back_to_the_machine_code(monkeypatch):
    """The twin raises ZeroDivisionError where the machine code gives inf: the caller gets the
    machine code's result and its array as the machine code left it."""
    monkeypatch.setenv(_interp.INTERPRET_VAR, "only")
    a = np.zeros(2)
    with pytest.raises(ZeroDivisionError):
        _interp.twin(_divide_into)(a.copy(), 0.0)
    assert _divide_into(a, 0.0) == math.inf
    assert a.tolist() == [7.0, 0.0]
    assert _divide_into.signatures  # the fallback compiled it


def test_an_empty_cache_runs_the_twin_and_compiles_in_the_background(tmp_path):
    """A fresh process, an empty cache: the first call of a function runs its twin and returns
    at once, a child process compiles it into the cache, later calls run the machine code."""
    probe = textwrap.dedent(
        """
        import json, time
        import numpy as np
        from mas_rukf_env.core import _interp, ukf
        t0 = time.perf_counter()
        w1 = ukf.ut_weights(4, 1.0, 2.0, 0.0)
        t1 = time.perf_counter()
        busy = _interp.background.busy
        sigs_before = len(ukf.ut_weights.signatures)
        assert _interp.wait_compiled(300)
        w2 = ukf.ut_weights(4, 1.0, 2.0, 0.0)
        print(json.dumps({
            "first_s": t1 - t0, "busy": busy, "sigs_before": sigs_before,
            "sigs_after": len(ukf.ut_weights.signatures),
            "equal": all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(w1, w2)),
        }))
        """
    )
    env = dict(
        os.environ,
        MAS_RUKF_INTERPRET="auto",
        MAS_RUKF_CACHE_DIR=str(tmp_path / "cache"),
        PYTHONPATH=str(ROOT),
    )
    proc = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["busy"] and res["sigs_before"] == 0 and res["sigs_after"] == 1 and res["equal"], res
    assert "as plain Python" in proc.stderr and "background compilation done" in proc.stderr
    assert str(tmp_path / "cache") in proc.stderr  # the line names the cache folder
    # the child process saved it: a second process loads it without running a twin
    proc = subprocess.run([sys.executable, "-c", probe.replace("assert _interp.wait", "_interp.wait")],
                          env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not res["busy"] and res["sigs_before"] == 1, (res, proc.stderr)
    assert "as plain Python" not in proc.stderr


@pytest.mark.parametrize("mode, cache", [("off", "dir"), ("auto", "off")])
def test_off_or_no_writable_cache_compiles_in_the_caller(tmp_path, mode, cache):
    """``off``; and ``auto`` without a cache, where no child's machine code could reach the
    process (and a compiling thread would share the GIL with the twins)."""
    probe = (
        "from mas_rukf_env.core import _interp, ukf\n"
        "ukf.ut_weights(4, 1.0, 2.0, 0.0)\n"
        "print(_interp.background.busy, len(ukf.ut_weights.signatures))\n"
    )
    env = dict(
        os.environ,
        MAS_RUKF_INTERPRET=mode,
        MAS_RUKF_CACHE_DIR=str(tmp_path / "c") if cache == "dir" else "off",
        PYTHONPATH=str(ROOT),
    )
    proc = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["False", "1"]
    assert "as plain Python" not in proc.stderr


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_fork_while_compiling_starts_an_idle_compiler(tmp_path):
    """A fork while the background compiler works: no deadlock on numba's compiler lock, the
    child starts idle and gets its machine code, the parent too."""
    probe = textwrap.dedent(
        """
        import json, os
        from mas_rukf_env.core import _interp, ukf
        ukf.ut_weights(4, 1.0, 2.0, 0.0)
        busy = _interp.background.busy
        pid = os.fork()
        if pid == 0:
            idle = not _interp.background.busy
            w = ukf.ut_weights(4, 1.0, 2.0, 0.0)
            _interp.wait_compiled(300)
            w2 = ukf.ut_weights(4, 1.0, 2.0, 0.0)
            os._exit(0 if idle and len(w) == 3 and len(ukf.ut_weights.signatures) == 1 else 3)
        _, status = os.waitpid(pid, 0)
        _interp.wait_compiled(300)
        print(json.dumps({"busy": busy, "child": os.waitstatus_to_exitcode(status),
                          "sigs": len(ukf.ut_weights.signatures)}))
        """
    )
    env = dict(
        os.environ, MAS_RUKF_INTERPRET="auto", MAS_RUKF_CACHE_DIR=str(tmp_path / "c"), PYTHONPATH=str(ROOT)
    )
    proc = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {"busy": True, "child": 0, "sigs": 1}


def test_the_fallback_restores_generators_in_typed_lists():
    """A twin that draws and then raises: the generators (in numba's typed lists, as the
    refill passes them) are put back, so the machine code draws the same numbers."""
    from numba.typed import List

    gens = List([np.random.default_rng(3), np.random.default_rng(4)])
    arr = np.arange(3.0)
    saved = [_interp._snapshot(a) for a in (gens, (arr,))]
    gens[0].standard_normal(5)
    gens[1].integers(0, 9, 4)
    arr[:] = -1.0
    for a, s in zip((gens, (arr,)), saved):
        _interp._restore(a, s)
    assert gens[0].standard_normal() == np.random.default_rng(3).standard_normal()
    assert gens[1].integers(0, 9) == np.random.default_rng(4).integers(0, 9)
    assert arr.tolist() == [0.0, 1.0, 2.0]


def test_a_whole_episode_miss_starts_the_helpers_child(monkeypatch):
    """An ``interpret=False`` function (the compiled episode) that the cache lacks compiles in
    the caller, after starting the child on the recorded helpers; a cache hit starts nothing."""
    started: list[bool] = []
    monkeypatch.setenv(_interp.INTERPRET_VAR, "auto")
    monkeypatch.setattr(_interp, "_child_cache", lambda: "/cache/0.1.0-key")
    monkeypatch.setattr(_interp, "_start_helpers", lambda: started.append(True))

    class Fake:
        py_func = _divide_into.py_func

    fake = Fake()
    cached = [False]

    def orig(*args):
        if _interp.probing(fake) and not cached[0]:
            _interp.raise_miss()
        return ("machine code", args)

    call = _interp.route(fake, orig, interpret=False)
    assert call(1.0) == ("machine code", (1.0,)) and started == [True]
    cached[0] = True
    started.clear()
    assert call(2.0) == ("machine code", (2.0,)) and started == []
    monkeypatch.setenv(_interp.INTERPRET_VAR, "off")
    cached[0] = False
    assert call(3.0) == ("machine code", (3.0,)) and started == []
