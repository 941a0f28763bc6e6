"""Research runs that cannot be corrupted: one test per attack of docs/reliability.md section 6.

Concurrent writers (locks, own temp files), damaged checkpoints (manifest, fallback, no silent
restart), code execution (no pickles, SB3's zip without unpickling), validation before writing,
Ctrl-C, memory estimates, strict JSON, file modes. Sweep and dataset attacks are in
tests/test_sweep.py and tests/test_dataset.py; the kill loops (``slow``) at the end.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.learn.train import TrainArgs, find_checkpoint, load_run, load_sb3_model, run_train
from mas_rukf_env.train.study.evaluate import EvaluateArgs, discover_runs

from mas_rukf_env.atomic import (
    FolderLock,
    LockedError,
    atomic_json,
    atomic_write,
    load_state,
    remove_temp_files,
    save_state,
    sha256_file,
)

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--overrides", "plant__horizon=2.0"]  # 20 periods x 6 agents; 1 copy: 192 timesteps per rollout
TINY = ["--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
PPO = ["--algo", "ppo", "--n-steps", "32", "--checkpoint-freq", "192", "--eval-freq", "384"]
HOST = "".join(c if c.isalnum() or c == "-" else "-" for c in socket.gethostname())[:64] or "host"


def _train(runs: Path, name: str, *extra: str) -> Path:
    assert main(["train", "--runs-dir", str(runs), "--run-name", name, *TINY, *extra]) == 0
    return runs / name


def _params(run: Path) -> dict[str, torch.Tensor]:
    r = load_run(str(run))
    r.make_tuner()
    return {k: v.clone() for k, v in r._model.policy.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def _rows(run: Path) -> list[str]:
    """The monitor's rows without the wall-clock column."""
    return [x.rsplit(",", 1)[0] for x in (run / "monitor" / "train.monitor.csv").read_text().splitlines()[2:]]


def _strip_final(run: Path) -> None:
    for f in ("final_model.zip", "final_vecnormalize.npz", "final.json"):
        (run / f).unlink(missing_ok=True)


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted PPO run of 768 timesteps; checkpoints at 576 and 768 are kept."""
    return _train(tmp_path_factory.mktemp("ref"), "ref", *PPO, "--total-timesteps", "768")


@pytest.fixture()
def copy(ref: Path, tmp_path: Path) -> Path:
    """The reference run as it was before its final files (resuming it re-trains nothing)."""
    c = tmp_path / "runs" / "copy"
    shutil.copytree(ref, c)
    _strip_final(c)
    return c


# ---------------------------------------------------------------------------------------------
# concurrent writers


def test_a_second_writer_is_refused_with_the_holder(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with FolderLock(str(copy), ".lock", "run folder"):
        assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert f"locked by pid {os.getpid()} on {socket.gethostname()}" in err and str(copy) in err
    assert not (copy / "final_model.zip").exists()
    # once the lock is free the run resumes (the kernel released it: nothing stale to clear)
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0


def _lock_holder(folder: Path, soft: bool) -> subprocess.Popen[str]:
    """A process that holds ``FolderLock(folder)`` (``soft``: as where there is no flock)."""
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from mas_rukf_env.atomic import FolderLock; "
         f"lock = FolderLock({str(folder)!r}); lock._soft = {soft}; lock.acquire(); "
         "print('held', flush=True); time.sleep(60)"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert child.stdout is not None and child.stdout.readline().strip() == "held"
    return child


@pytest.mark.parametrize("soft", [False, True], ids=["flock", "soft"])
def test_a_lock_of_a_dead_process_is_not_stale(tmp_path: Path, soft: bool) -> None:
    # flock: a holder that dies releases the lock; filelock's soft lock (no flock on the
    # filesystem) takes over the marker of a pid of this host that is gone
    child = _lock_holder(tmp_path, soft)
    lock = FolderLock(str(tmp_path))
    lock._soft = soft
    with pytest.raises(LockedError, match=f"pid {child.pid} on {socket.gethostname()}"):
        lock.acquire()
    child.kill()  # SIGKILL: it releases nothing
    child.wait()
    lock.acquire()
    assert json.loads((tmp_path / ".lock").read_text())["pid"] == os.getpid()
    other = FolderLock(str(tmp_path))
    other._soft = soft
    with pytest.raises(LockedError, match=f"pid {os.getpid()}"):
        other.acquire()  # a second lock of the same process is refused too
    lock.release()
    assert (tmp_path / ".lock").read_text() == ""  # a free lock names no holder
    other.acquire().release()


def test_only_own_or_dead_temp_files_are_removed(copy: Path) -> None:
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        ck = copy / "checkpoints"
        live = ck / f".model_999.zip.{HOST}.{sleeper.pid}.0badc0de.tmp"  # another writer's, in flight
        dead = ck / f".model_998.zip.{HOST}.{_dead_pid()}.0badc0de.tmp"  # killed mid-write
        final_tmp = copy / f".final_model.zip.{HOST}.{_dead_pid()}.0badc0de.tmp"
        for p in (live, dead, final_tmp):
            p.write_bytes(b"partial")
        assert remove_temp_files(str(ck), own_only=True) == []  # pruning: only this process's
        assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
        assert live.exists() and not dead.exists() and not final_tmp.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


# ---------------------------------------------------------------------------------------------
# damaged checkpoints: manifest, fallback, never a silent restart


def test_a_flipped_byte_falls_back_to_the_previous_checkpoint(
    ref: Path, copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m = json.loads((copy / "checkpoints" / "latest.json").read_text())
    assert m["timesteps"] == 768 and set(m["sha256"]) == set(m["files"].values())
    p = copy / "checkpoints" / m["files"]["vecnormalize"]
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    err = capsys.readouterr().err
    assert f"{p} is damaged" in err and "resuming from the checkpoint at timestep 576" in err
    assert _same(_params(ref), _params(copy))  # the same final policy as the uninterrupted run


def test_a_truncated_state_file_falls_back_with_a_clear_warning(
    ref: Path, copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = copy / "checkpoints" / "state_768.npz"
    p.write_bytes(p.read_bytes()[:1000])
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    err = capsys.readouterr().err
    assert f"{p} has 1000 bytes" in err and "Traceback" not in err
    assert _same(_params(ref), _params(copy))


def test_a_deleted_latest_json_resumes_from_the_newest_manifest(
    ref: Path, copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for f in ("manifest_768.json", "model_768.zip", "state_768.npz", "vecnormalize_768.npz"):
        (copy / "checkpoints" / f).unlink()  # as if killed right after the 576 checkpoint...
    (copy / "checkpoints" / "latest.json").unlink()  # ...and latest.json lost
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    err = capsys.readouterr().err
    assert "latest.json is missing" in err and "resuming " + str(copy) + " from timestep 576" in err
    timing = json.loads((copy / "timing.json").read_text())
    assert timing["sessions"][-1]["resumed_from"] == 576  # not 0: nothing was discarded
    assert _same(_params(ref), _params(copy))


def test_no_intact_checkpoint_is_an_error_not_a_restart(
    copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for f in (copy / "checkpoints").glob("state_*.npz"):
        f.write_bytes(b"garbage")
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert "no intact checkpoint" in err and "--restart" in err
    assert not (copy / "final_model.zip").exists()
    rows = len((copy / "monitor" / "train.monitor.csv").read_text().splitlines())
    # the user asks for it: the run starts over in its folder
    assert main(["train", "--resume", str(copy), "--restart", "--no-progress-bar"]) == 0
    assert json.loads((copy / "timing.json").read_text())["sessions"][-1]["resumed_from"] is None
    assert len((copy / "monitor" / "train.monitor.csv").read_text().splitlines()) == rows


def test_an_interrupted_first_checkpoint_is_the_only_restart(copy: Path, capsys) -> None:
    ck = copy / "checkpoints"
    for f in ck.iterdir():
        if f.name not in ("model_576.zip", "vecnormalize_576.npz", "state_576.npz"):
            f.unlink()
    # a state file without a manifest may be a whole checkpoint: not discarded without --restart
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
    assert "no complete checkpoint" in capsys.readouterr().err
    # without its state file (written last) it is a first checkpoint killed mid-write
    (ck / "state_576.npz").unlink()
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    assert "are an interrupted first checkpoint (no state file" in capsys.readouterr().err
    assert json.loads((copy / "timing.json").read_text())["sessions"][-1]["resumed_from"] is None


def test_final_files_have_checksums(ref: Path) -> None:
    fin = json.loads((ref / "final.json").read_text())
    assert set(fin["files"].values()) == {"final_model.zip", "final_vecnormalize.npz"}
    assert fin["timesteps"] == 768 and load_run(str(ref)).complete


# ---------------------------------------------------------------------------------------------
# no code from run folders


class _Payload:
    """Unpickling this makes a folder: the proof that a file ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple:
        return (os.mkdir, (self.marker,))


def test_a_crafted_legacy_state_pickle_is_not_loaded(copy: Path, tmp_path: Path, capsys) -> None:
    marker = tmp_path / "pwned"
    ck = copy / "checkpoints"
    for f in ck.iterdir():
        f.unlink()
    (ck / "state_384.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    (ck / "latest.json").write_text(json.dumps({"timesteps": 384, "files": {"state": "state_384.pkl"}}))
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
    assert "older mas-rukf (pickled state" in capsys.readouterr().err
    assert not marker.exists()


def test_a_crafted_state_file_cannot_name_a_class(tmp_path: Path) -> None:
    p = tmp_path / "state.npz"
    doc = {
        "header": {"format": "mas-rukf-state", "version": 1, "kind": "sb3-checkpoint"},
        "root": {"$obj": "os:system", "attrs": {}, "id": 0},
    }
    np.savez(p, __json__=np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
    with pytest.raises(ValueError, match="class 'os:system' is not one this file may hold"):
        load_state(str(p), [], "sb3-checkpoint")
    # and np.load refuses object arrays (allow_pickle=False)
    np.savez(p, __json__=np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8), a0=np.array([object()]))
    with pytest.raises(ValueError, match="not a readable state file"):
        load_state(str(p), [], "sb3-checkpoint")


def _evil_zip(src: Path, dst: Path, key: str, marker: Path) -> None:
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    data[key] = {
        ":type:": "<class 'x'>",
        ":serialized:": base64.b64encode(pickle.dumps(_Payload(marker))).decode(),
    }
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(dst, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


def test_a_crafted_sb3_zip_runs_no_code(ref: Path, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    run = tmp_path / "run"
    shutil.copytree(ref, run)
    # a pickled entry SB3 has (its spaces): passed as custom_objects, never unpickled
    _evil_zip(ref / "final_model.zip", run / "final_model.zip", "observation_space", marker)
    (run / "final.json").unlink()  # (its checksum would refuse it before anything is read)
    tuner = load_run(str(run)).make_tuner()
    assert not marker.exists() and tuner.model.observation_space.shape == (14,)
    # a pickled entry SB3 does not have: the file is refused
    _evil_zip(ref / "final_model.zip", run / "final_model.zip", "gift", marker)
    with pytest.raises(ValueError, match=r"pickled entries \['gift'\]"):
        load_run(str(run)).make_tuner()
    assert not marker.exists()
    # the same on resume: the checkpoint's model zip
    args = load_run(str(ref)).args
    with pytest.raises(ValueError, match="gift"):
        from mas_rukf_env.train.learn.train import make_base_env, scenario_configs

        load_sb3_model(str(run / "final_model.zip"), args, make_base_env(args, scenario_configs(args)[0]))
    assert not marker.exists()


def test_a_pickled_final_vecnormalize_is_refused(ref: Path, tmp_path: Path) -> None:
    run = tmp_path / "old"
    shutil.copytree(ref, run)
    (run / "final.json").unlink()
    (run / "final_vecnormalize.npz").unlink()
    (run / "final_vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(tmp_path / "pwned")))
    with pytest.raises(ValueError, match="pickle"):
        load_run(str(run))
    assert not (tmp_path / "pwned").exists()


# ---------------------------------------------------------------------------------------------
# validation before anything is written


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--overrides", "plant__nope=1"], "PlantConfig has no field 'nope'"),
        (["--overrides", "novalue"], "expected key=value"),
        (["--learning-rate", "-1"], "learning_rate=-1.0"),
        (["--learning-rate", "nan"], "learning_rate=nan"),
        (["--seed", "-1"], "seed=-1"),
        (["--seed", str(2**32)], "seed=4294967296"),
        (["--n-steps", "0"], "n_steps=0"),
        (["--n-epochs", "0"], "n_epochs=0"),
        (["--hyperparams", '{"n_stepz": 8}'], "'n_stepz' is not an argument of SB3 PPO; did you mean"),
        (["--hyperparams", '{"seed": 8}'], "'seed' is set by mas-rukf train"),
        (["--hyperparams", '{"gae_lambda": 2}'], "gae_lambda=2"),
        (["--hyperparams", '{"policy_kwargs": {"nope": 1}}'], "SB3 PPO rejected the arguments"),
        (["--batch-size", "0"], "batch_size=0"),
        (["--net-arch", "0"], r"net_arch=\[0\]"),
        (["--torch-threads", "-5"], "torch_threads=-5"),
        (["--algo", "dqn", "--buffer-size", "0"], "buffer_size=0"),
        (["--keep-checkpoints", "0"], "keep_checkpoints=0"),
        (["--run-name", ".."], "run_name='..'"),
        (["--scenario", "nope/nope"], "scenario='nope/nope'"),
        (["--num-envs", "100000"], "num_envs=100000, n_steps=256: needs an estimated"),
        (["--restart"], "only with --resume"),
    ],
)
def test_bad_arguments_are_rejected_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], match: str
) -> None:
    runs = tmp_path / "runs"
    assert main(["train", "--runs-dir", str(runs), "--no-progress-bar", *extra]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert "Traceback" not in err and not runs.exists()  # not even the runs folder


def test_an_edited_config_json_is_checked(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = copy / "config.json"
    cfg = json.loads(p.read_text())
    for key, value, match in (
        ("total_timesteps", "768", "total_timesteps='768': must be an integer"),
        ("keep_checkpoints", 0, "keep_checkpoints=0: must be >= 1"),
        ("net_arch", [64, -1], "net_arch"),
        ("nope", 1, "unknown argument(s) ['nope']"),
    ):
        p.write_text(json.dumps({**cfg, "args": {**cfg["args"], key: value}}))
        assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
        err = capsys.readouterr().err
        assert str(p) in err and match.split(":")[0] in err, err
    p.write_text("{not json")
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 2
    assert f"{p}: not valid JSON" in capsys.readouterr().err


def test_resume_reports_the_options_it_ignores(copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--resume", str(copy), "--no-progress-bar", "--algo", "dqn", "--seed", "7"]) == 0
    err = capsys.readouterr().err
    assert "ignoring --algo 'dqn' (the run has 'ppo'), --seed 7 (the run has 0)" in err


def test_an_existing_run_name_is_not_doubled(ref: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--runs-dir", str(ref.parent), "--run-name", "ref", *TINY]) == 2
    assert f"already holds a run; continue it with --resume {ref}" in capsys.readouterr().err
    assert sorted(p.name for p in ref.parent.iterdir()) == ["ref"]


# ---------------------------------------------------------------------------------------------
# evaluate: incomplete and duplicate runs


def test_evaluate_skips_incomplete_and_duplicate_runs(ref: Path, tmp_path: Path, capsys) -> None:
    runs = tmp_path / "runs"
    shutil.copytree(ref, runs / "a")
    shutil.copytree(ref, runs / "b-retried")  # the same training in a second folder
    shutil.copytree(ref, runs / "c-killed")
    _strip_final(runs / "c-killed")
    (runs / "d-leftover").mkdir()
    shutil.copy(ref / "config.json", runs / "d-leftover" / "config.json")
    shutil.copytree(ref, runs / "e-damaged")
    (runs / "e-damaged" / "final_model.zip").write_bytes(b"x")
    cfg = json.loads((ref / "config.json").read_text())
    shutil.copytree(ref, runs / "f-seed1")
    cfg["args"]["seed"] = 1
    (runs / "f-seed1" / "config.json").write_text(json.dumps(cfg))
    # as if trained so: final.json records the digest of the config (an unstamped edit is damage)
    fin = json.loads((runs / "f-seed1" / "final.json").read_text())
    fin["config_sha256"] = sha256_file(str(runs / "f-seed1" / "config.json"))
    (runs / "f-seed1" / "final.json").write_text(json.dumps(fin))
    got = discover_runs(EvaluateArgs(runs_dir=str(runs)))
    assert got == [str(runs / "a"), str(runs / "f-seed1")]
    err = capsys.readouterr().err
    assert "skipped 4 run folder(s)" in err
    assert f"{runs / 'b-retried'} (duplicate of {runs / 'a'}" in err
    assert f"{runs / 'c-killed'} (incomplete: no final_model.zip" in err
    assert f"{runs / 'd-leftover'} (incomplete" in err
    assert f"{runs / 'e-damaged'} (damaged:" in err


# ---------------------------------------------------------------------------------------------
# Ctrl-C, strict JSON, file modes, memory


def test_ctrl_c_writes_a_checkpoint_and_says_how_to_resume(tmp_path: Path) -> None:
    cmd = [
        sys.executable, "-c", "import sys; from mas_rukf_env.train.cli import main; sys.exit(main(sys.argv[1:]))",
        "train", "--runs-dir", str(tmp_path), "--run-name", "c", *TINY, *PPO, "--total-timesteps", "1000000",
        "--checkpoint-freq", "100000", "--eval-freq", "100000000",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mon = tmp_path / "c" / "monitor" / "train.monitor.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if mon.exists() and len(mon.read_text().splitlines()) > 2 + 12:  # two episodes per agent done
            break
        time.sleep(0.05)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    ck, _ = find_checkpoint(str(tmp_path / "c"))
    assert ck is not None and ck["timesteps"] >= 384  # written at the stop, not at --checkpoint-freq
    assert (
        f"resume with: mas-rukf train --resume {tmp_path / 'c'} (last checkpoint: timestep {ck['timesteps']})"
        in err
    )


def test_simulate_json_is_strict(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    assert main(["simulate", "--estimator", "nominal", "--json-out", str(out)]) == 0  # diverges

    def refuse(c: str) -> None:
        raise ValueError(f"not JSON: {c}")

    d = json.loads(out.read_text(), parse_constant=refuse)
    assert d["diverged"] is True and d["rmse_15_50"] is None and d["t_div"] > 0


def test_file_modes_follow_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        atomic_write(str(tmp_path / "a"), lambda f: f.write(b"x"))
        atomic_json(str(tmp_path / "b.json"), {"x": float("nan")})
        save_state(str(tmp_path / "c.npz"), {"x": np.arange(3)})
    finally:
        os.umask(old)
    for f in ("a", "b.json", "c.npz"):
        assert (tmp_path / f).stat().st_mode & 0o777 == 0o640, f
    assert json.loads((tmp_path / "b.json").read_text()) == {"x": None}


def test_num_envs_memory_is_estimated_and_capped() -> None:
    import mas_rukf_env as mre
    from mas_rukf_env.envs.sb3 import make_sb3_env
    from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv, estimate_memory

    t0 = time.perf_counter()
    for n in (100_000, 1_000_000):
        with pytest.raises(ValueError, match=f"num_envs={n}: needs an estimated"):
            CovarianceTuningVectorEnv(num_envs=n)
        with pytest.raises(ValueError, match=f"num_envs={n}: needs an estimated"):
            make_sb3_env(num_envs=n)
    assert time.perf_counter() - t0 < 2.0  # refused before anything is allocated
    with pytest.raises(ValueError, match=r"above the limit of 0\.00 GiB"):
        CovarianceTuningVectorEnv(num_envs=100, max_memory_gb=1e-6)
    # the estimate against what a step really allocates (tracemalloc peak), within 30 %
    B = 300
    env = CovarianceTuningVectorEnv(num_envs=2)
    env.reset(seed=0)
    env.step(np.full((2, 6), 4))  # compiled
    del env
    tracemalloc.start()
    try:
        env = CovarianceTuningVectorEnv(num_envs=B)
        env.reset(seed=0)
        env.step(np.full((B, 6), 4))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = estimate_memory(mre.get_scenario("default/uncertain-dynamics"), B)
    assert 0.7 < est / peak < 1.3, (est, peak)


def test_a_failed_validation_in_run_train_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="n_steps=0"):
        run_train(TrainArgs(runs_dir=str(tmp_path / "r"), n_steps=0, progress_bar=False))
    with pytest.raises(ValueError, match="total_timesteps='5': must be an integer"):
        run_train(TrainArgs(runs_dir=str(tmp_path / "r"), total_timesteps="5", progress_bar=False))  # type: ignore[arg-type]
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------------------------------------
# slow: real concurrent writers and kill loops


def _spawn_train(*argv: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-c",
        "import sys; from mas_rukf_env.train.cli import main; sys.exit(main(sys.argv[1:]))",
        *argv,
    ]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_two_resumes_of_one_run_folder(tmp_path: Path) -> None:
    """Two ``--resume`` at once: one refused naming the other, the run exactly as uninterrupted."""
    args = [*PPO, "--total-timesteps", "3072", "--keep-checkpoints", "20"]
    ref = _train(tmp_path / "ref", "r", *args)
    run = tmp_path / "runs" / "r"
    shutil.copytree(ref, run)
    _strip_final(run)
    ck = run / "checkpoints"
    for f in ck.iterdir():
        m = re.match(r"^[a-z_]+_(\d+)\.", f.name)
        if m and int(m.group(1)) > 192:
            f.unlink()
    (ck / "latest.json").write_text((ck / "manifest_192.json").read_text())
    procs = [_spawn_train("train", "--resume", str(run), "--no-progress-bar") for _ in range(2)]
    outs = [p.communicate(timeout=300)[1] for p in procs]
    rcs = sorted(p.returncode for p in procs)
    assert rcs == [0, 2], outs
    assert any("is locked by pid" in o for o in outs)
    assert _rows(run) == _rows(ref) and len(_rows(run)) == 3072 // 20 // 6 * 6
    assert _same(_params(ref), _params(run))


@pytest.mark.slow
def test_kill_loop_resumes_bit_identically(tmp_path: Path) -> None:
    """``kill -9`` at random moments (mid-checkpoint included), resume each time: the final
    policy and the monitor equal the uninterrupted run's."""
    rng = np.random.default_rng(13)
    args = [*PPO, "--total-timesteps", "12288", "--checkpoint-freq", "192"]
    ref = _train(tmp_path / "ref", "r", *args)
    runs = tmp_path / "runs"
    first = ["train", "--runs-dir", str(runs), "--run-name", "r", *TINY, *args]
    kills = {"random": 0, "mid-write": 0}
    for i in range(60):
        started = (runs / "r" / "config.json").exists()
        argv = ["train", "--resume", str(runs / "r"), "--no-progress-bar"] if started else first
        ck = runs / "r" / "checkpoints"
        stale = set(os.listdir(ck)) if ck.exists() else set()  # left by an earlier kill
        p = _spawn_train(*argv)
        mode = "mid-write" if i % 2 else "random"
        mon = runs / "r" / "monitor" / "train.monitor.csv"
        rows0 = len(mon.read_text().splitlines()) if mon.exists() else 0
        deadline = time.monotonic() + 120.0
        kill_at = None
        while time.monotonic() < deadline and p.poll() is None:
            if mode == "mid-write":
                try:
                    if any(f.endswith(".tmp") and f not in stale for f in os.listdir(ck)):
                        break  # a checkpoint file is being written right now
                except FileNotFoundError:
                    time.sleep(0.01)
                continue
            if kill_at is None and mon.exists() and len(mon.read_text().splitlines()) > max(rows0, 2):
                kill_at = time.monotonic() + float(rng.uniform(0.0, 1.5))  # learning: a random moment
            if kill_at is not None and time.monotonic() >= kill_at:
                break
            time.sleep(0.01)
        if p.poll() is not None:
            assert p.returncode == 0, p.communicate()[1]
            break
        p.send_signal(signal.SIGKILL)
        p.wait()
        kills[mode] += 1
    else:
        pytest.fail("the run never finished")
    assert kills["random"] >= 3 and kills["mid-write"] >= 3, kills
    assert _same(_params(ref), _params(runs / "r"))
    assert _rows(runs / "r") == _rows(ref)
    assert not [f for f in (runs / "r").rglob(".*.tmp")]
