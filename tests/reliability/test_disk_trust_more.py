"""Trust nothing on disk, items 5-10 of issue 25 (docs/reliability.md, "Trust nothing on disk");
items 1-4 are in test_disk_trust.py. Each test asserts the specific error, or that nothing was
computed or written before it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--overrides", "plant__horizon=2.0"]
TINY = ["--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
PPO = ["--algo", "ppo", "--n-steps", "32", "--checkpoint-freq", "192", "--eval-freq", "384"]
ENV_ID = "mas_rukf_env/CovarianceTuning-v0"


# -- 5. obs_history in the memory estimate of every env kind -------------------------------------

ADVICE = "or raise the limit with max_memory_gb=... or $MAS_RUKF_MAX_ENV_MEMORY_GB"


def _every_env_kind() -> dict[str, object]:
    import gymnasium as gym

    import mas_rukf_env as mre
    from mas_rukf_env import mas_rukf_v0
    from mas_rukf_env.envs.sb3 import make_sb3_env

    return {
        "make_vec": lambda **kw: gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **kw),
        "make_sb3_env": make_sb3_env,
        "parallel_env": lambda num_envs=1, **kw: mre.parallel_env(**kw),
        "aec env": lambda num_envs=1, **kw: mas_rukf_v0.env(**kw),
        "gym.make": lambda num_envs=1, **kw: gym.make(ENV_ID, **kw),
    }


@pytest.mark.parametrize(
    ("kind", "num_envs", "k", "what"),
    [
        ("make_vec", 64, 200_000, "num_envs=64, obs_history=200000: needs an estimated 28.05 GiB"),
        ("make_sb3_env", 2, 10**8, "num_envs=2, obs_history=100000000: needs an estimated 438.09 GiB"),
        ("parallel_env", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
        ("aec env", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
        ("gym.make", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
    ],
)
def test_a_long_obs_history_is_refused_by_every_env_kind_before_allocating(
    kind, num_envs, k, what, monkeypatch
):
    monkeypatch.delenv("MAS_RUKF_MAX_ENV_MEMORY_GB", raising=False)
    make = _every_env_kind()[kind]
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as e:
        make(num_envs=num_envs, obs_history=k)  # type: ignore[operator]
    assert time.perf_counter() - t0 < 5.0  # refused before anything is allocated
    msg = str(e.value)
    assert msg.startswith(what) and ADVICE in msg, msg
    fewer = "use fewer copies or a shorter obs_history," if num_envs > 1 else "use a shorter obs_history,"
    assert fewer in msg, msg
    # the limit is the caller's to raise (a tiny one refuses a short history too)
    with pytest.raises(ValueError, match=r"above the limit of 0\.00 GiB"):
        make(num_envs=num_envs, obs_history=2, max_memory_gb=1e-6)  # type: ignore[operator]


def test_the_obs_history_estimate_matches_what_the_envs_allocate():
    """The estimate against the tracemalloc peak of building, resetting and stepping an env
    whose observation history dominates its memory, within 30 %."""
    import mas_rukf_env as mre
    from mas_rukf_env.envs.sb3 import make_sb3_env
    from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv, estimate_memory

    cfg = mre.get_scenario("default/uncertain-dynamics")
    warm = CovarianceTuningVectorEnv(num_envs=2, obs_history=3)
    warm.reset(seed=0)
    warm.step(np.full((2, 6), 4))  # compiled
    del warm

    def vec(n: int, k: int) -> None:
        env = CovarianceTuningVectorEnv(num_envs=n, obs_history=k)
        env.reset(seed=0)
        env.step(np.full((n, 6), 4))

    def sb3(n: int, k: int) -> None:
        env = make_sb3_env(num_envs=n, obs_history=k)
        env.reset()
        env.step(np.full(n * 6, 4))

    def par(n: int, k: int) -> None:
        env = mre.parallel_env(obs_history=k)
        env.reset(seed=0)
        env.step({a: 4 for a in env.agents})

    for run, n, k in ((vec, 4, 2000), (sb3, 4, 2000), (par, 1, 4000)):
        tracemalloc.start()
        try:
            run(n, k)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        est = estimate_memory(cfg, n, k)
        assert 0.7 < est / peak < 1.3, (run.__name__, est, peak)
    # each period of history adds the same to every copy
    assert estimate_memory(cfg, 3, 11) - estimate_memory(cfg, 3, 10) == 3 * 7 * 4 * 6 * 14


def test_train_counts_obs_history_in_its_memory_check(tmp_path, capsys):
    from mas_rukf_env.train.cli import main

    runs = tmp_path / "runs"
    argv = ["train", "--runs-dir", str(runs), *TINY, *PPO, "--total-timesteps", "192"]
    assert main([*argv, "--obs-history", "2000000"]) == 2
    err = capsys.readouterr().err
    assert "num_envs=1, n_steps=32, obs_history=2000000: needs an estimated" in err, err
    assert "use fewer copies or a shorter obs_history, or raise the limit with --max-env-memory-gb" in err
    assert not runs.exists() or list(runs.iterdir()) == []


# -- 6. file-system errors: clear errors, before any work --------------------------------------

_CLI = "import sys\nfrom mas_rukf_env.train.cli import main\n{prelude}\nsys.exit(main(sys.argv[1:]))"
# fails the subprocess at once if the command gets as far as computing
_NO_WORK = (
    "import mas_rukf_env.dataset as _d, mas_rukf_env.train.learn.train as _t\n"
    "_d._episode = lambda *a, **k: sys.exit('computed an episode')\n"
    "_t._warm_up = lambda *a, **k: sys.exit('warmed up the kernels')\n"
)


def _cli_in_a_read_only_folder(tmp_path: Path, *argv: str) -> tuple[subprocess.CompletedProcess[str], str]:
    """``mas-rukf argv`` ({RO} replaced by a read-only folder) in a fresh process, and the reason
    the folder is read-only: permissions for a user, a read-only mount (in a private mount
    namespace) for root, whom permissions do not stop."""
    ro = tmp_path / "ro"
    ro.mkdir(parents=True)
    code = _CLI.format(prelude=_NO_WORK)
    args = [a.replace("{RO}", str(ro)) for a in argv]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_NUM_THREADS": "1"}
    if os.getuid() != 0:
        ro.chmod(0o555)
        try:
            cmd = [sys.executable, "-c", code, *args]
            return subprocess.run(
                cmd, capture_output=True, text=True, env=env, timeout=300
            ), "no write permission"
        finally:
            ro.chmod(0o755)
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-m", "true"]).returncode != 0:
        pytest.skip("root without a private mount namespace: cannot make a read-only folder")
    script = 'mount -t tmpfs -o ro tmpfs "$0" && exec "$@"'
    cmd = ["unshare", "-m", "sh", "-c", script, str(ro), sys.executable, "-c", code, *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300), "read-only file system"


def test_a_read_only_runs_dir_is_refused_before_compiling(tmp_path):
    out, why = _cli_in_a_read_only_folder(
        tmp_path, "train", "--runs-dir", "{RO}/runs", *TINY, *PPO, "--total-timesteps", "192"
    )
    ro = tmp_path / "ro"
    assert out.returncode == 2, out.stderr[-3000:]
    assert (
        out.stderr.strip()
        .splitlines()[-1]
        .startswith(f"mas-rukf train: error: --runs-dir {ro}/runs: cannot create files in {ro} (")
    ), out.stderr
    assert why in out.stderr and "Traceback" not in out.stderr
    assert list(ro.iterdir()) == []


def test_a_dataset_out_in_a_read_only_folder_is_refused_before_any_episode(tmp_path):
    out, why = _cli_in_a_read_only_folder(tmp_path, "dataset", "--seeds", "0", "--out", "{RO}/d.npz")
    ro = tmp_path / "ro"
    assert out.returncode == 2, out.stderr[-3000:]
    assert (
        out.stderr.strip()
        == f"mas-rukf dataset: error: --out {ro}/d.npz: cannot create files in {ro} ({why})"
    )
    # several scenarios: --out is a folder to create in the read-only one
    out, why = _cli_in_a_read_only_folder(
        tmp_path / "b", "dataset", "--seeds", "0", "--scenarios", "default/comm-delay", "default/process-bursts",
        "--out", "{RO}/sets",
    )  # fmt: skip
    assert out.returncode == 2 and f"--out {tmp_path / 'b' / 'ro'}/sets: cannot create files" in out.stderr


def test_a_runs_dir_or_run_name_that_is_a_file_is_a_clear_error(tmp_path, capsys, monkeypatch):
    import mas_rukf_env.train.learn.train as train_mod
    from mas_rukf_env.train.cli import main

    monkeypatch.setattr(train_mod, "_warm_up", lambda *a: pytest.fail("compiled before the check"))
    f = tmp_path / "file"
    f.write_bytes(b"keep")
    argv = [*TINY, *PPO, "--total-timesteps", "192"]
    assert main(["train", "--runs-dir", str(f), *argv]) == 2
    assert (
        capsys.readouterr().err.strip() == f"mas-rukf train: error: --runs-dir {f}: is a file, not a folder"
    )
    assert main(["train", "--runs-dir", str(f / "sub"), *argv]) == 2
    assert f"--runs-dir {f / 'sub'}: {f} is a file, not a folder" in capsys.readouterr().err
    assert f.read_bytes() == b"keep"
    monkeypatch.undo()
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "r").write_bytes(b"keep")
    assert main(["train", "--runs-dir", str(runs), "--run-name", "r", *argv]) == 2
    assert f"run_name='r': {runs / 'r'} is a file, not a run folder" in capsys.readouterr().err
    assert (runs / "r").read_bytes() == b"keep"


def test_a_dataset_out_that_is_a_file_or_folder_is_refused_before_any_episode(tmp_path, capsys, monkeypatch):
    from mas_rukf_env.train.cli import main

    import mas_rukf_env.dataset as ds

    monkeypatch.setattr(ds, "_episode", lambda *a: pytest.fail("computed an episode before the check"))
    f = tmp_path / "file"
    f.write_bytes(b"keep")
    assert main(["dataset", "--seeds", "0", "--out", str(f / "d.npz")]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"mas-rukf dataset: error: --out {f / 'd.npz'}: {f} is a file, not a folder"
    )
    assert main(["dataset", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert f"--out {tmp_path}: is a folder; one scenario is written to a .npz file" in capsys.readouterr().err


def test_an_os_error_of_any_command_is_one_line(tmp_path, capsys, monkeypatch):
    """The backstop in cli.main: an OSError no check foresaw is one line naming the file."""
    import errno

    import mas_rukf_env.train.simulate_cmd as sim_cmd
    from mas_rukf_env.train.cli import main

    def full(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device", path)

    monkeypatch.setattr(sim_cmd, "atomic_json", full)
    out = tmp_path / "s.json"
    assert main(["simulate", "--scenario", "paper/uncertain-dynamics", "--json-out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err == f"mas-rukf simulate: error: {out}: No space left on device (ENOSPC)\n"


# -- 7. a full disk during training: one error line and the resume line --------------------------


def _policy(run: Path) -> dict[str, np.ndarray]:
    from mas_rukf_env.train.learn.train import load_run

    r = load_run(str(run))
    r.make_tuner()
    return {k: v.detach().numpy().copy() for k, v in r._model.policy.state_dict().items()}


def test_a_full_disk_during_training_says_how_to_resume(tmp_path, capsys, monkeypatch):
    import errno

    import mas_rukf_env.train.learn.run_folder as run_folder
    from mas_rukf_env.train.cli import main

    argv = [*TINY, *PPO, "--total-timesteps", "384"]
    assert main(["train", "--runs-dir", str(tmp_path / "ref"), "--run-name", "r", *argv]) == 0
    capsys.readouterr()
    real = run_folder.atomic_save

    def full_at_384(path: str, save) -> None:
        def partly(tmp: str) -> None:
            with open(tmp, "wb") as f:
                f.write(b"the first bytes")
            raise OSError(errno.ENOSPC, "No space left on device")

        real(path, partly if "_384." in os.path.basename(path) else save)

    monkeypatch.setattr(run_folder, "atomic_save", full_at_384)
    run = tmp_path / "runs" / "r"
    assert main(["train", "--runs-dir", str(tmp_path / "runs"), "--run-name", "r", *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-2:] == [
        f"mas-rukf train: error: {run}: No space left on device (ENOSPC)",
        f"resume with: mas-rukf train --resume {run} (last checkpoint: timestep 192)",
    ], err
    assert not [p.name for p in run.rglob(".*.tmp")]  # the partial file is gone
    # space freed: the resumed run is the uninterrupted one
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--no-progress-bar"]) == 0
    ref, got = _policy(tmp_path / "ref" / "r"), _policy(run)
    assert ref.keys() == got.keys() and all(np.array_equal(ref[k], got[k]) for k in ref)


# -- 8. a dataset's cell indices lie inside the grid its header records ------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    import mas_rukf_env as mre
    from mas_rukf_env.dataset import export_dataset

    mre.register_scenario(mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0), "test/trust-1s")
    path = tmp_path_factory.mktemp("ds") / "d.npz"
    export_dataset(str(path), ["test/trust-1s"], [0])
    with np.load(path, allow_pickle=False) as z:
        return path, {k: z[k] for k in z.files}


def _saved(tmp_path: Path, data: dict[str, np.ndarray], header: dict | None = None, **arrays) -> str:
    import json

    out = {**data, **arrays}
    if header is not None:
        out["header"] = np.array(json.dumps(header))
    p = tmp_path / "bad.npz"
    np.savez(p, **out)
    return str(p)


def test_a_cell_index_outside_the_grid_is_refused(dataset, tmp_path):
    import json

    import mas_rukf_env as mre
    from mas_rukf_env.dataset import load_dataset

    path, data = dataset
    C, D = mre.get_scenario("test/trust-1s").grid.shape
    header = json.loads(str(data["header"]))
    assert header["format_version"] == 4 and header["grid"] == [C, D]
    assert load_dataset(str(path))["header"]["grid"] == [C, D]
    for i, j in ((999, 0), (0, D), (C, D - 1)):
        cells = data["cells"].copy()
        cells[0, 0, 0] = (i, j)
        bad = _saved(tmp_path, data, cells=cells)
        with pytest.raises(ValueError) as e:
            load_dataset(bad)
        assert str(e.value) == (
            f"{bad}: array 'cells' has cell ({i}, {j}) at [0, 0, 0], outside the {C} x {D} grid of the header"
        )
    for grid in (None, [C], [C, 0], [C, "5"], [C, True], "5x5"):
        h = {**header, "grid": grid} if grid is not None else {k: v for k, v in header.items() if k != "grid"}
        with pytest.raises(ValueError, match=r"header 'grid' must be \[C, D\], two integers >= 1"):
            load_dataset(_saved(tmp_path, data, h))


def test_an_older_dataset_is_checked_against_its_scenarios_grid(dataset, tmp_path):
    import json

    from mas_rukf_env.dataset import load_dataset

    _, data = dataset
    v3 = {k: v for k, v in json.loads(str(data["header"])).items() if k != "grid"}
    v3["format_version"] = 3
    assert load_dataset(_saved(tmp_path, data, v3))["header"]["format_version"] == 3  # still loads
    cells = data["cells"].copy()
    cells[0, 0, 0] = (999, 0)
    with pytest.raises(
        ValueError,
        match=r"cell \(999, 0\) at \[0, 0, 0\], outside the 4 x 4 grid of scenario 'test/trust-1s'$",
    ):
        load_dataset(_saved(tmp_path, data, v3, cells=cells))
    bad = _saved(tmp_path, data, {**v3, "scenario": "test/never-registered"})
    with pytest.raises(ValueError) as e:
        load_dataset(bad)
    assert str(e.value) == (
        f"{bad}: a file of format version 3 has no grid size in its header, and its scenario "
        "'test/never-registered' is not known here: register it (mas_rukf_env.register_scenario) "
        "before loading, or export the dataset again"
    )


# -- 9. argument errors that name the argument --------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (
            ["bench", "--repeats", "0"],
            "mas-rukf bench: error: argument --repeats: must be an integer >= 1, got '0'",
        ),
        (["bench", "--repeats", "-3"], "argument --repeats: must be an integer >= 1, got '-3'"),
        (
            ["simulate", "--seed", "-1"],
            "mas-rukf simulate: error: argument --seed: must be an integer >= 0, got '-1'",
        ),
        (["simulate", "--seed", "x"], "argument --seed: must be an integer >= 0, got 'x'"),
        (["dataset", "--seeds", "0", "-2"], "argument --seeds: must be an integer >= 0, got '-2'"),
    ],
)
def test_a_count_or_seed_out_of_range_is_a_usage_error_naming_it(argv, msg, capsys):
    from mas_rukf_env.train.cli import main

    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert msg in capsys.readouterr().err


def test_the_library_calls_name_the_argument_too():
    from mas_rukf_env.train.bench import BenchArgs, run_bench

    import mas_rukf_env as mre

    with pytest.raises(ValueError, match=r"^repeats=0: must be an integer >= 1"):
        run_bench(BenchArgs(repeats=0, startup=False))
    with pytest.raises(ValueError, match=r"^seed=-1: must be a non-negative integer$"):
        mre.simulate("paper/uncertain-dynamics", "nominal", seed=-1)


# -- 10. a killed dataset export leaves no temporary file behind -------------------------------


def test_the_temporary_file_of_a_killed_export_is_removed_by_the_next(dataset, tmp_path, capsys):
    import signal

    from mas_rukf_env.train.cli import main

    from mas_rukf_env.atomic import _HOST

    out = tmp_path / "out" / "d.npz"
    out.parent.mkdir()
    # an export killed while it writes (kill -9: no handler runs)
    code = (
        "import sys, time\nfrom mas_rukf_env.atomic import atomic_write\n"
        "def write(f):\n    f.write(b'part'); f.flush(); print('writing', flush=True); time.sleep(120)\n"
        "atomic_write(sys.argv[1], write)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    (left,) = [p.name for p in out.parent.iterdir()]
    assert left.startswith(f".d.npz.{_HOST}.{proc.pid}.") and left.endswith(".tmp")
    # kept: a live process's temporary file of the same name, another file's, one of an old version
    kept = {
        f".d.npz.{_HOST}.1.0123abcd.tmp",
        f".other.npz.{_HOST}.{proc.pid}.0123abcd.tmp",
        ".d.npz.x7Yq_9.tmp",
    }
    for k in kept:
        (out.parent / k).write_bytes(b"keep")
    assert main(["dataset", "--scenarios", "test/trust-1s", "--seeds", "0", "--out", str(out)]) == 0
    assert f"removed temporary files of an interrupted export: [{left!r}]" in capsys.readouterr().err
    assert {p.name for p in out.parent.iterdir()} == kept | {"d.npz"}
