"""The numba cache: keyed per function on its own code and its callees', a writable location found in order, read-only
installs and no-HOME users."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import pytest

from mas_rukf_env.core import _jit

ROOT = Path(__file__).resolve().parents[2]


_KEYS = """
import json, sys
import mas_rukf_env.core.episode, mas_rukf_env.core.kernel
from mas_rukf_env.core import _jit
keys = {f"{d.py_func.__module__}.{d.py_func.__qualname__}": _jit.function_key(d.py_func, d.targetoptions)
        for d in _jit.dispatchers()}
print(json.dumps({"keys": keys, "unknown": {k: sorted(v) for k, v in _jit._UNKNOWN.items()}}))
"""


def _keys(package_root: Path, hash_seed: str = "0") -> dict:
    """Every core function's key, computed in a fresh process that imports the package from
    ``package_root``."""
    env = {**os.environ, "PYTHONPATH": str(package_root), "PYTHONHASHSEED": hash_seed}
    out = subprocess.run(
        [sys.executable, "-c", _KEYS], capture_output=True, text=True, env=env, cwd=package_root, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _copy_package(dst: Path) -> Path:
    shutil.copytree(ROOT / "mas_rukf_env", dst / "mas_rukf_env", ignore=shutil.ignore_patterns("__pycache__"))
    return dst / "mas_rukf_env" / "core"


@pytest.fixture(scope="module")
def base_keys() -> dict:
    return _keys(ROOT)


def test_each_function_has_its_own_key_the_same_in_every_process(base_keys):
    keys = base_keys["keys"]
    assert len(keys) > 60 and len(set(keys.values())) == len(keys)
    assert _keys(ROOT, hash_seed="12345")["keys"] == keys  # a frozenset's order, say, does not leak in
    # every global a compiled function names is classified; only the fma intrinsic's users are
    # keyed by its whole module (numba hides an intrinsic's source behind private names)
    assert set(base_keys["unknown"]) <= {
        "mas_rukf_env.core.fasttrig._reduce_pi",
        "mas_rukf_env.core.fasttrig._sin_poly",
    }
    assert all(v == ["numba.core.extending._Intrinsic"] for v in base_keys["unknown"].values())


def test_an_edit_of_one_stage_changes_its_key_and_its_callers_only(tmp_path, base_keys):
    base = base_keys["keys"]
    core = _copy_package(tmp_path)
    assert _keys(tmp_path)["keys"] == base, "the key depends on the code, not on the path"
    controller = core / "controller.py"
    text = controller.read_text()
    # a comment and a blank line above every function: they move down, their code is the same
    controller.write_text("# a comment\n\n" + text)
    assert _keys(tmp_path)["keys"] == base
    # one stage's arithmetic: that stage and what calls it, nothing else
    edited = text.replace(
        "    return l1 * a + l2 * sg * a * a\n", "    return l1 * a + l2 * sg * a * a + 0.0\n"
    )
    assert edited != text
    controller.write_text(edited)
    keys = _keys(tmp_path)["keys"]
    changed = {k for k in base if keys[k] != base[k]}
    assert "mas_rukf_env.core.controller.beta_fast" in changed
    assert {"mas_rukf_env.core.kernel.run_scenarios", "mas_rukf_env.core.episode.run_episode"} <= changed
    assert "mas_rukf_env.core.linalg.wrap_angle" not in changed
    assert len(changed) <= len(base) // 4, sorted(changed)
    controller.write_text(text)
    # a constant the compiled code reads (frozen into the machine code): its readers change
    fasttrig = core / "fasttrig.py"
    src = fasttrig.read_text()
    assert "FAST_TRIG_LIMIT = 1e5" in src
    fasttrig.write_text(src.replace("FAST_TRIG_LIMIT = 1e5", "FAST_TRIG_LIMIT = 2e5"))
    changed = {k for k, v in _keys(tmp_path)["keys"].items() if v != base[k]}
    assert "mas_rukf_env.core.kernel.run_scenarios" in changed and len(changed) < len(base)


def test_compile_options_are_part_of_the_key():
    from mas_rukf_env.core import linalg

    f = linalg.wrap_angle.py_func
    assert _jit.function_key(f, {"nogil": True}) != _jit.function_key(f, {})


_TWO = """
from mas_rukf_env.core._jit import njit


@njit(cache=True)
def kept(x):
    return x + 1.0


@njit(cache=True)
def edited(x):
    return x + EDIT
"""


def test_after_an_edit_the_untouched_function_loads_from_the_cache(tmp_path):
    """End to end: two functions of one module cached; one edited; the next process loads the
    other and compiles the edited one only."""
    code = (
        "import json, mod_two as m; print(json.dumps([m.kept(1.0), m.edited(1.0), "
        "sum(m.kept.stats.cache_hits.values()), sum(m.edited.stats.cache_hits.values())]))"
    )
    env = {
        **os.environ,
        "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}",
        "MAS_RUKF_CACHE_DIR": str(tmp_path / "cache"),
    }

    def run(edit: str) -> list:
        (tmp_path / "mod_two.py").write_text(_TWO.replace("EDIT", edit))
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300
        )
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert run("1.0") == [2.0, 2.0, 0, 0]  # both compiled
    assert run("1.0") == [2.0, 2.0, 1, 1]  # both loaded
    assert run("2.0") == [2.0, 3.0, 1, 0]  # the untouched one loaded, the edited one compiled
    assert run("1.0") == [2.0, 2.0, 1, 1]  # the first version's files are still there


def _unusable(tmp_path: Path, name: str) -> str:
    """A directory path that cannot be created, even by root: it lies under a regular file."""
    f = tmp_path / f"{name}-is-a-file"
    f.write_text("")
    return str(f / "cache")


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for var in ("MAS_RUKF_CACHE_DIR", "NUMBA_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    return monkeypatch


def test_fallback_order(clean_env, tmp_path):
    mp = clean_env
    mp.setenv("MAS_RUKF_CACHE_DIR", _unusable(tmp_path, "explicit"))
    mp.setenv("NUMBA_CACHE_DIR", _unusable(tmp_path, "numba"))
    mp.setenv("XDG_CACHE_HOME", _unusable(tmp_path, "xdg"))
    cands = _jit.candidates()
    assert [s for s, _ in cands] == ["MAS_RUKF_CACHE_DIR", "NUMBA_CACHE_DIR", "user", "temp"]
    loc = _jit.choose(cands, "k1")
    assert loc.source == "temp" and loc.writable
    assert loc.path == os.path.join(
        str(tmp_path / "tmp"), f"mas-rukf-env-{os.getuid()}", "numba", f"{_jit.__version__}-k1"
    )
    assert os.path.isdir(loc.path)
    assert [s for s, _, _ in loc.tried] == ["MAS_RUKF_CACHE_DIR", "NUMBA_CACHE_DIR", "user"]
    assert all(why for _, _, why in loc.tried)
    # the private temp directory: only its owner may use it
    assert (os.stat(os.path.dirname(os.path.dirname(loc.path))).st_mode & 0o777) == 0o700

    # a usable user cache dir comes before the temp dir
    mp.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    loc = _jit.choose(_jit.candidates(), "k1")
    assert loc.source == "user" and loc.path.startswith(str(tmp_path / "xdg"))

    # nothing usable: no cache (compiled in memory)
    mp.setenv("XDG_CACHE_HOME", _unusable(tmp_path, "xdg2"))
    mp.setattr(tempfile, "tempdir", _unusable(tmp_path, "tmp2"))
    loc = _jit.choose(_jit.candidates(), "k1")
    assert loc.path is None and loc.source == "none" and len(loc.tried) == 4


def test_explicit_dir_and_off(clean_env, tmp_path):
    clean_env.setenv("MAS_RUKF_CACHE_DIR", str(tmp_path / "mine"))
    loc = _jit.choose(_jit.candidates(), "k2")
    assert loc.source == "MAS_RUKF_CACHE_DIR" and loc.path == str(
        tmp_path / "mine" / f"{_jit.__version__}-k2"
    )
    clean_env.setenv("MAS_RUKF_CACHE_DIR", "off")
    loc = _jit.choose(_jit.candidates(), "k2")
    assert loc.path is None and loc.source == "off"


def test_shared_temp_dir_is_refused(clean_env, tmp_path):
    shared = tmp_path / "tmp" / f"mas-rukf-env-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)  # another user could have planted pickles in it
    loc = _jit.choose([("temp", str(shared / "numba"))], "k3")
    assert loc.path is None and "is writable by group (mode 777)" in loc.tried[0][2]
    if os.getuid() == 0:  # root can hand the directory to someone else
        shared.chmod(0o700)
        os.chown(shared, 65534, -1)
        loc = _jit.choose([("temp", str(shared / "numba"))], "k3")
        assert loc.path is None and "owned by uid 65534" in loc.tried[0][2]


def test_read_only_prebuilt_cache_is_used(clean_env, tmp_path, monkeypatch):
    pre = tmp_path / "image-cache"
    keyed = pre / f"{_jit.__version__}-k4"
    keyed.mkdir(parents=True)
    real_writable = _jit._writable
    monkeypatch.setattr(
        _jit, "_writable", lambda p: "PermissionError" if p.startswith(str(pre)) else real_writable(p)
    )
    # empty and read-only: skipped
    loc = _jit.choose(
        [("MAS_RUKF_CACHE_DIR", str(pre)), ("temp", str(tmp_path / "tmp" / "x" / "numba"))], "k4"
    )
    assert loc.source == "temp"
    (keyed / "kernel.wrap_angle-55.py311.nbi").write_bytes(b"")
    loc = _jit.choose(
        [("MAS_RUKF_CACHE_DIR", str(pre)), ("temp", str(tmp_path / "tmp" / "x" / "numba"))], "k4"
    )
    assert loc.path == str(keyed) and not loc.writable


def test_failed_save_warns_and_keeps_going(monkeypatch):
    def boom(self, sig, data):
        raise PermissionError(13, "Permission denied")

    from numba.core import caching  # (the test reaches numba's class; the package does not)

    monkeypatch.setattr(caching.FunctionCache, "save_overload", boom)
    monkeypatch.setattr(_jit, "_warned", set())
    monkeypatch.setattr(_jit, "may_use", lambda folder: True)  # (the folder does not exist)
    cache = _jit._FunctionCache.__new__(_jit._FunctionCache)
    cache._cache_path = "/read-only/cache"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cache.save_overload(None, None)
        cache.save_overload(None, None)
    msgs = [str(x.message) for x in w]
    assert len(msgs) == 1 and "kept in memory" in msgs[0] and "/read-only/cache" in msgs[0]


_PROBE = """
import dataclasses, json, os, warnings
warnings.simplefilter("always")
import mas_rukf_env as mre
from mas_rukf_env.core import _jit, linalg
linalg.wrap_angle(4.0)
print(json.dumps({**dataclasses.asdict(mre.cache_info()), **_jit.cache_stats()}))
"""


def _no_home_env(tmp_path: Path) -> dict[str, str]:
    """An environment without a usable home: HOME is a regular file, no XDG or numba cache dir,
    TMPDIR inside the test's folder."""
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir(exist_ok=True)
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("XDG_CACHE_HOME", "NUMBA_CACHE_DIR", "MAS_RUKF_CACHE_DIR")
    }
    env.update(HOME=str(home), TMPDIR=str(tmpdir), PYTHONPATH=str(ROOT))
    return env


def _probe(env: dict[str, str], cwd: Path, prelude: str = "") -> tuple[dict, str]:
    out = subprocess.run(
        [sys.executable, "-c", prelude + _PROBE],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def test_no_home_falls_back_to_a_private_temp_dir(tmp_path):
    env = _no_home_env(tmp_path)
    info, _ = _probe(env, tmp_path)
    assert info["source"] == "temp" and info["writable"]
    assert info["path"].startswith(str(tmp_path / "tmp" / f"mas-rukf-env-{os.getuid()}"))
    assert [t[0] for t in info["tried"]] == ["user"]
    assert info["compiled"] == 1 and info["loaded"] == 0
    from mas_rukf_env.core import linalg

    own = _jit.function_key(linalg.wrap_angle.py_func, linalg.wrap_angle.targetoptions)[:16]
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    assert f"linalg.wrap_angle-{own}.{tag}.nbi" in os.listdir(info["path"])  # named by its own key
    again, _ = _probe(env, tmp_path)  # a second process loads what the first compiled
    assert again["path"] == info["path"] and again["loaded"] == 1 and again["compiled"] == 0


def test_no_usable_directory_compiles_in_memory(tmp_path):
    env = _no_home_env(tmp_path)
    # no temp dir either (as root, /tmp is always writable, so the child is told so directly)
    nowhere = _unusable(tmp_path, "tmp")
    info, err = _probe(env, tmp_path, f"import tempfile; tempfile.tempdir = {nowhere!r}\n")
    assert info["path"] is None and info["source"] == "none"
    assert [t[0] for t in info["tried"]] == ["user", "temp"]
    assert info["compiled"] == 1  # the import and the function still work, without a cache
    assert "no usable cache directory" in err and "MAS_RUKF_CACHE_DIR" in err
    env["MAS_RUKF_CACHE_DIR"] = "off"
    info, err = _probe(env, tmp_path)
    assert info["path"] is None and info["source"] == "off" and info["compiled"] == 1
    assert "no usable cache directory" not in err


@pytest.mark.slow
def test_first_episode_without_home_or_cache(tmp_path):
    """A whole first episode where nothing can be cached (every kernel compiled in memory)."""
    env = _no_home_env(tmp_path)
    env["MAS_RUKF_CACHE_DIR"] = "off"
    code = (
        "import mas_rukf_env as mre; "
        "r = mre.simulate('default/uncertain-dynamics', 'rukf', seed=0, record=False); "
        "e = mre.parallel_env(); e.reset(seed=0); e.step({a: 4 for a in e.agents}); "
        "print('ok', r.diverged, mre.cache_info().path)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["ok", "False", "None"]


def test_direct_call_skips_dispatch_and_guards_its_signature(monkeypatch):
    """DirectCall gives the dispatcher's result, and (checking on) refuses changed argument types."""
    import numpy as np

    @_jit.njit
    def total(rec, scale):  # a record of arrays, like the kernel's
        return (rec[0].sum() + rec[1].sum()) * scale

    monkeypatch.setenv(_jit.CHECK_VAR, "1")
    call = _jit.DirectCall(total)
    rec = (np.arange(3.0), np.ones(2))
    assert call(rec, 2.0) == total(rec, 2.0) == 10.0  # first call: through the dispatcher
    assert call((np.full(3, 2.0), np.zeros(2)), 0.5) == 3.0  # later calls: the entry point
    with pytest.raises(TypeError, match="argument types changed"):
        call((np.arange(3, dtype=np.float32), np.ones(2)), 2.0)
    with pytest.raises(TypeError, match="argument types changed"):
        call((np.arange(6.0)[::2], np.ones(2)), 2.0)  # strided: another layout


def test_sim_step_calls_the_kernel_without_dispatch():
    """sim.step's kernel call goes through one DirectCall overload, with the check on."""
    import mas_rukf_env as mre
    from mas_rukf_env.core import kernel, sim

    env = mre.parallel_env()
    env.reset(seed=0)
    for _ in range(2):
        env.step({a: 4 for a in env.agents})
    assert isinstance(sim.RUN_PERIOD, _jit.DirectCall) and sim.RUN_PERIOD.dispatcher is kernel.run_scenarios
    assert sim.RUN_PERIOD._entry is not None and sim.RUN_PERIOD._check  # the suite checks every call


_POOL = """
import ctypes, os, sys, threading
import gymnasium as gym, numba, mas_rukf_env
print("import", os.environ.get("OMP_WAIT_POLICY"), os.environ.get("GOMP_SPINCOUNT"))
env = gym.make_vec(mas_rukf_env.ENV_ID, num_envs=16, vectorization_mode="vector_entry_point")
env.reset(seed=0)
for _ in range(3):
    env.step(env.action_space.sample())  # 16 scenarios: chunks on the package's Python threads
print("env", os.environ.get("OMP_WAIT_POLICY"), os.environ.get("GOMP_SPINCOUNT"), numba.get_num_threads())
print("threads", *sorted(t.name.split("_")[0] for t in threading.enumerate()))
sys.stdout.flush()
ctypes.CDLL("libgomp.so.1").omp_display_env(1)  # what numba's libgomp runs with, on stderr
"""


def _pool(**env_vars: str) -> tuple[list[str], dict[str, str], str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "MAS_RUKF_OMP_SPIN")
    }
    env.update(NUMBA_NUM_THREADS="2", **env_vars)
    out = subprocess.run([sys.executable, "-c", _POOL], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    icv = {}
    for line in out.stderr.splitlines():
        k, sep, v = line.strip().partition(" = ")
        if sep:
            icv[k] = v.strip("'")
    return out.stdout.split(), icv, out.stderr


@pytest.mark.skipif(
    sys.platform != "linux", reason="libgomp's omp_display_env (numba's OpenMP layer on Linux)"
)
def test_the_package_leaves_numbas_openmp_pool_and_its_settings_alone() -> None:
    """No OpenMP variable is set, before or after a threaded vector step (libgomp runs with its
    own defaults), and the step's second thread is the package's pool thread."""
    printed, icv, _ = _pool()
    assert printed[:8] == ["import", "None", "None", "env", "None", "None", "2", "threads"]
    assert printed[8:] == ["MainThread", "mas-rukf"]
    plain = subprocess.run(  # libgomp's defaults, numba alone
        [sys.executable, "-c", "import ctypes, numba; numba.get_num_threads(); ctypes.CDLL('libgomp.so.1').omp_display_env(1)"],
        capture_output=True, text=True, timeout=300,
        env={k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")},
    ).stderr  # fmt: skip
    for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT"):
        assert f"{k} = '{icv[k]}'" in plain, (k, icv[k], plain)
    _, user, _ = _pool(OMP_WAIT_POLICY="ACTIVE", GOMP_SPINCOUNT="1234")  # the user's own, as they are
    assert user["OMP_WAIT_POLICY"] == "ACTIVE" and user["GOMP_SPINCOUNT"] == "1234"


def test_the_removed_spin_switch_is_ignored_with_one_warning() -> None:
    code = "import mas_rukf_env.core.threads as t, importlib; t._warn_spin_gone(); t._warn_spin_gone()"
    env = {**os.environ, "MAS_RUKF_OMP_SPIN": "0"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stderr.count("MAS_RUKF_OMP_SPIN is gone") == 1, out.stderr
    env.pop("MAS_RUKF_OMP_SPIN")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert "MAS_RUKF_OMP_SPIN" not in out.stderr


_ADD_ONE = """
from mas_rukf_env.core._jit import njit


@njit(cache=True)
def add_one(x):
    return x + 1.0
"""


@pytest.mark.parametrize("cache", ["dir", "off"])
def test_the_first_compilation_of_a_process_says_so_once(tmp_path, cache):
    """One line on stderr when a process starts compiling (not when it loads from the cache)."""
    (tmp_path / "mod_add_one.py").write_text(_ADD_ONE)
    code = "import mod_add_one as m; print(m.add_one(1.0), m.add_one(2))"
    env = {
        **os.environ,
        "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
        "MAS_RUKF_CACHE_DIR": str(tmp_path / "cache") if cache == "dir" else "off",
    }

    def run() -> str:
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True
        )
        assert out.returncode == 0 and out.stdout.split() == ["2.0", "3.0"], out.stderr
        return out.stderr

    first = run()  # two signatures compiled: one line
    assert first.count("mas_rukf_env: compiling the closed-loop kernels") == 1, first
    assert "(first: add_one)" in first and "'mas-rukf warmup'" in first
    if cache == "dir":
        assert f"cached in {tmp_path / 'cache'}" in first
        assert "compiling" not in run()  # loaded from the cache: silent
    else:
        assert "compiled in memory, without a cache" in first
        assert "compiling the closed-loop kernels" in run()


def test_the_compile_line_can_be_silenced(tmp_path):
    (tmp_path / "mod_add_one.py").write_text(_ADD_ONE)
    code = (
        "import logging; logging.getLogger('mas_rukf_env.compile').setLevel(logging.ERROR)\n"
        "import mod_add_one as m; print(m.add_one(1.0))"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "MAS_RUKF_CACHE_DIR": "off"}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0 and "compiling" not in out.stderr, out.stderr


def test_concurrent_saves_of_one_function_keep_each_signature_apart(tmp_path, monkeypatch):
    """Two saves of different signatures at once (warmup's workers, two trainings on an empty
    cache): each gets its own data file and the index names the right one. numba's save reads
    the index and picks the first free number; slowed down here so that both read the empty
    index before either writes, which without the folder's lock gave both ``.1.nbc``."""
    import threading
    import time as _time

    from mas_rukf_env.core import _jit

    CacheFile = _jit._FunctionCache.cache_file_class  # (the package's, built by _numba_compat)
    slow = CacheFile._load_index

    def load_index_slowly(self):  # type: ignore[no-untyped-def]
        out = slow(self)
        _time.sleep(0.2)
        return out

    monkeypatch.setattr(CacheFile, "_load_index", load_index_slowly)

    def save(key: str) -> None:
        cf = CacheFile(cache_path=str(tmp_path), filename_base="f-1.py311", source_stamp="stamp")
        cf.save(key, f"machine code of {key}")

    threads = [threading.Thread(target=save, args=(k,)) for k in ("sig-a", "sig-b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    reader = CacheFile(cache_path=str(tmp_path), filename_base="f-1.py311", source_stamp="stamp")
    assert reader.load("sig-a") == "machine code of sig-a"
    assert reader.load("sig-b") == "machine code of sig-b"
    assert sorted(p.name for p in tmp_path.glob("*.nbc")) == ["f-1.py311.1.nbc", "f-1.py311.2.nbc"]
    assert _jit.trust_problem(str(tmp_path)) is None  # the lock file passes the trust rule
