"""`mas-rukf sweep`: grid expansion, own folders, retries, skipping finished jobs, Ray backend."""

from __future__ import annotations

import json
import os

import pytest
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.sweep import expand, load_config


def _write(tmp_path, cfg):
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps(cfg))
    return str(p)


SHORT = {"scenario": "default/uncertain-dynamics"}


def test_expand_is_the_cartesian_product_with_unique_names(tmp_path):
    cfg = load_config(
        _write(
            tmp_path,
            {
                "groups": [
                    {
                        "command": "simulate",
                        "grid": {"estimator": ["rukf", "aukf"], "seed": [0, 1, 2]},
                        "args": SHORT,
                    }
                ]
            },
        )
    )
    jobs = expand(cfg)
    assert len(jobs) == 6 and len({j.name for j in jobs}) == 6
    assert "--estimator" in jobs[0].args and "--scenario" in jobs[0].args


def test_bad_configs_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_config(str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="groups"):
        load_config(_write(tmp_path, {"name": "x"}))
    with pytest.raises(ValueError, match="command"):
        expand({"groups": [{"command": "nope"}]})


def test_local_sweep_runs_retries_reports_and_skips_done(tmp_path, capsys):
    cfg = {
        "name": "t",
        "groups": [
            {
                "command": "simulate",
                "grid": {"estimator": ["fixed:2,1", "nominal"], "seed": [3]},
                "args": SHORT,
            },
            {"command": "simulate", "grid": {"estimator": ["fixed:9,9"]}},
        ],
    }
    path = _write(tmp_path, cfg)
    out = tmp_path / "out"
    assert main(["sweep", path, "--out", str(out), "--retries", "1", "--workers", "2"]) == 2
    printed = capsys.readouterr()
    assert "1 failed" in printed.out and "FAILED simulate__estimator=fixed9-9" in printed.out
    root = out / "t"
    ok = root / "simulate__estimator=fixed2-1__seed=3"
    assert (ok / "DONE.json").exists()
    assert json.loads((ok / "result.json").read_text())["diverged"] is False
    failed = root / "simulate__estimator=fixed9-9"
    assert not (failed / "DONE.json").exists()
    # first try + one retry (and the job's lock file)
    assert sorted(f for f in os.listdir(failed) if not f.startswith(".")) == ["log.0.txt", "log.1.txt"]
    # a re-run skips the finished jobs (their results are not rewritten)
    mtime = (ok / "result.json").stat().st_mtime_ns
    cfg["groups"] = cfg["groups"][:1]
    assert main(["sweep", _write(tmp_path, cfg), "--out", str(out)]) == 0
    assert "2 skipped" in capsys.readouterr().out
    assert (ok / "result.json").stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(tmp_path, capsys):
    pytest.importorskip("ray")
    cfg = {
        "name": "r",
        "groups": [
            {"command": "simulate", "grid": {"estimator": ["fixed:2,1"], "seed": [0, 1]}, "args": SHORT}
        ],
    }
    out = tmp_path / "out"
    assert main(["sweep", _write(tmp_path, cfg), "--out", str(out), "--backend", "ray"]) == 0
    assert "2/2 done" in capsys.readouterr().out
    summary = json.loads((out / "r" / "sweep.json").read_text())
    assert summary["backend"] == "ray" and all(j["status"] == "done" for j in summary["jobs"])


# ---------------------------------------------------------------------------------------------
# the config schema


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        (
            {"groups": [{"command": "simulate", "grd": {"seed": [0, 1]}}]},
            r"unknown key 'grd'.*did you mean \['grid'\]",
        ),
        (
            {"groups": [{"command": "simulate", "argz": SHORT}]},
            r"unknown key 'argz'.*did you mean \['args'\]",
        ),
        ({"groups": [{"command": "simulate", "retries": 3}]}, "'retries' is a command-line option"),
        (
            {"workers": 4, "groups": [{"command": "simulate"}]},
            "'workers' is a command-line option of mas-rukf sweep",
        ),
        (
            {"groups": [{"command": "simulate", "args": ["--seed", "3"]}]},
            r"groups\[0\]\.args: must map option names",
        ),
        (
            {"groups": [{"command": "simulate", "args": "--seed 3"}]},
            r"groups\[0\]\.args: must map option names",
        ),
        ({"groups": ["simulate"]}, r"groups\[0\]: must be an object"),
        ({"groups": [{"command": "simulate", "grid": {"seed": 3}}]}, r"grid\.seed: must be a non-empty list"),
        (
            {"groups": [{"command": "simulate", "grid": {"estimatr": ["rukf"]}}]},
            r"not an option of mas-rukf simulate; did you mean \['estimator'\]",
        ),
        (
            {"groups": [{"command": "simulate", "grid": {"seed": ["x"]}}]},
            "seed='x': simulate --seed takes a int",
        ),
        (
            {"groups": [{"command": "simulate", "args": {"json-out": "/tmp/x"}}]},
            "'json-out' is set by the sweep",
        ),
        ({"groups": [{"command": "train", "args": {"run_name": "x"}}]}, "'run_name' is set by the sweep"),
        (
            {"groups": [{"command": "train", "args": {"overrides": [1]}}]},
            "train --overrides takes a list of str",
        ),
        ({"name": "..", "groups": [{"command": "simulate"}]}, r"name='\.\.': must be a folder name"),
        ({"name": "a/../../b", "groups": [{"command": "simulate"}]}, "must be a folder name"),
        ({"groups": [{"command": "simulate", "grid": {"seed": [1, 1]}}]}, "the same arguments appear twice"),
    ],
)
def test_config_schema_rejects_by_name(tmp_path, cfg, match):
    with pytest.raises(ValueError, match=match):
        expand(load_config(_write(tmp_path, cfg)))


def test_bad_config_through_the_cli_is_a_clear_error(tmp_path, capsys):
    path = _write(tmp_path, {"groups": [{"command": "simulate", "grd": {"seed": [0]}}]})
    assert main(["sweep", path, "--out", str(tmp_path / "out")]) == 2
    assert "unknown key 'grd'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_job_count_is_capped_before_expanding_and_duplicates_are_linear(tmp_path):
    import time

    huge = {"groups": [{"command": "simulate", "grid": {"seed": list(range(1000)), "estimator": [f"fixed:{i},0" for i in range(1000)], "scenario": ["default/comm-delay"] * 1000}}]}  # fmt: skip
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"1,000,000,000 jobs.*above --max-jobs 10,000"):
        expand(huge)
    assert time.perf_counter() - t0 < 5.0  # no MemoryError after minutes
    big = {"groups": [{"command": "simulate", "grid": {"seed": list(range(200)), "estimator": [f"fixed:{i},0" for i in range(200)]}}]}  # fmt: skip
    with pytest.raises(ValueError, match="40,000 jobs"):
        expand(big)
    t0 = time.perf_counter()
    jobs = expand(big, max_jobs=50_000)
    assert len(jobs) == 40_000 and len({j.name for j in jobs}) == 40_000
    assert time.perf_counter() - t0 < 5.0  # was 23 s with the quadratic check


def test_a_damaged_done_marker_reruns_the_job(tmp_path, capsys):
    cfg = {
        "name": "d",
        "groups": [{"command": "simulate", "grid": {"estimator": ["fixed:2,1"]}, "args": SHORT}],
    }
    path = _write(tmp_path, cfg)
    out = tmp_path / "out"
    assert main(["sweep", path, "--out", str(out)]) == 0
    done = out / "d" / "simulate__estimator=fixed2-1" / "DONE.json"
    done.write_text('{"status": "do')
    capsys.readouterr()
    assert main(["sweep", path, "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert f"{done} is damaged" in printed.err and "1/1 done (0 skipped" in printed.out
    assert json.loads(done.read_text())["status"] == "done"


def test_a_second_sweep_on_the_same_folder_is_refused(tmp_path, capsys):
    from mas_rukf_env.atomic import FolderLock

    cfg = {
        "name": "s",
        "groups": [{"command": "simulate", "grid": {"estimator": ["fixed:2,1"]}, "args": SHORT}],
    }
    path = _write(tmp_path, cfg)
    root = tmp_path / "out" / "s"
    with FolderLock(str(root), ".sweep.lock", "sweep folder"):  # the first sweep
        assert main(["sweep", path, "--out", str(tmp_path / "out")]) == 2
    assert f"sweep folder {root} is locked by pid {os.getpid()}" in capsys.readouterr().err
    assert sorted(os.listdir(root)) == [".sweep.lock"]  # no job ran twice


def test_a_job_held_by_a_surviving_process_is_not_started_beside_it(tmp_path):
    import signal
    import subprocess
    import sys

    from mas_rukf_env.train.sweep import Job, run_job

    folder = tmp_path / "job"
    # the job process of a sweep that was killed -9: it inherited the lock and still runs
    sweep = subprocess.run(
        [sys.executable, "-c", "import os, subprocess, sys; from mas_rukf_env.atomic import FolderLock; "
         "lock = FolderLock(sys.argv[1], '.job.lock', 'sweep job folder').acquire(); "
         "job = subprocess.Popen(['sleep', '60'], pass_fds=(lock.fd,), "
         "stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL); "
         "lock.update(child_pid=job.pid); "
         "print(job.pid, flush=True); os._exit(0)", str(folder)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    orphan_pid = int(sweep.stdout)
    job = Job(
        "simulate__x", "simulate", ("--estimator", "fixed:2,1", "--scenario", "default/uncertain-dynamics")
    )
    try:
        rec = run_job(job, str(folder), retries=0, lock_wait=0.0)
        assert rec["status"] == "locked" and f"its child pid {orphan_pid}" in rec["error"]
        assert not (folder / "log.0.txt").exists()
    finally:
        os.kill(orphan_pid, signal.SIGKILL)
    # its death releases the lock (a moment after the signal)
    assert run_job(job, str(folder), retries=0, lock_wait=10.0)["status"] == "done"


def test_the_job_entry_point_of_earlier_versions_still_runs_a_job():
    """``python -m mas_rukf_env.train.sweep --child SWEEP_PID COMMAND ...`` (what a sweep started
    before an upgrade runs) becomes the job process of mas_rukf_env.train.job."""
    import subprocess
    import sys

    argv = [
        sys.executable,
        "-m",
        "mas_rukf_env.train.sweep",
        "--child",
        str(os.getpid()),
        "simulate",
        "--help",
    ]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: mas-rukf simulate")


def test_a_crashed_train_job_resumes_in_its_own_folder(tmp_path, capsys):
    """A train job killed by SIGSEGV after its first checkpoint is retried with --resume in the
    same folder: no second folder, no doubled monitor rows, evaluate sees one run."""
    import signal
    import threading
    import time

    from mas_rukf_env.train.study.evaluate import EvaluateArgs, discover_runs

    total = 2304
    args = {"num-envs": 1, "progress-bar": False, "eval-episodes": 0, "overrides": ["plant__horizon=2.0"],
            "n-steps": 32, "checkpoint-freq": 192, "total-timesteps": total}  # fmt: skip
    cfg = {"name": "t", "groups": [{"command": "train", "grid": {"seed": [0]}, "args": args}]}
    path = _write(tmp_path, cfg)
    root = tmp_path / "out" / "t"
    job = root / "train__seed=0"
    killed = []

    def crash_after_first_checkpoint():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                info = json.loads((job / ".job.lock").read_text())
                latest = json.loads((job / "checkpoints" / "latest.json").read_text())
            except (OSError, ValueError):
                time.sleep(0.02)
                continue
            if latest["timesteps"] >= 192 and info.get("child_pid"):
                os.kill(info["child_pid"], signal.SIGSEGV)
                killed.append(latest["timesteps"])
                return
            time.sleep(0.02)

    t = threading.Thread(target=crash_after_first_checkpoint)
    t.start()
    assert main(["sweep", path, "--out", str(tmp_path / "out"), "--retries", "1"]) == 0
    t.join()
    assert killed
    rec = json.loads((job / "DONE.json").read_text())
    assert [a["returncode"] for a in rec["attempts"]] == [-signal.SIGSEGV, 0]
    assert rec["attempts"][1]["argv"][:3] == ["train", "--resume", str(job)]
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["train__seed=0"]  # no train__seed=0-2
    sessions = json.loads((job / "timing.json").read_text())["sessions"]
    assert len(sessions) == 1 and sessions[0]["resumed_from"] >= 192  # the killed one never ended
    rows = (job / "monitor" / "train.monitor.csv").read_text().splitlines()[2:]
    assert len(rows) == total // 20 // 6 * 6  # the rows after the checkpoint were redone, not doubled
    assert discover_runs(EvaluateArgs(runs_dir=str(root))) == [str(job)]
    # a re-run skips it; with the marker gone, it resumes the complete run (nothing retrained)
    (job / "DONE.json").unlink()
    assert main(["sweep", path, "--out", str(tmp_path / "out")]) == 0
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["train__seed=0"]
    assert len((job / "monitor" / "train.monitor.csv").read_text().splitlines()[2:]) == len(rows)


def _sweep_proc(path, out, *extra):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-c", "import sys; from mas_rukf_env.train.cli import main; sys.exit(main(sys.argv[1:]))",
           "sweep", path, "--out", str(out), *extra]  # fmt: skip
    return subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _long_train(tmp_path, name):
    args = {"num-envs": 1, "progress-bar": False, "eval-episodes": 0, "overrides": ["plant__horizon=2.0"],
            "n-steps": 32, "checkpoint-freq": 192, "total-timesteps": 1_000_000}  # fmt: skip
    return _write(
        tmp_path, {"name": name, "groups": [{"command": "train", "grid": {"seed": [0]}, "args": args}]}
    )


def _wait_for_checkpoint(job, timeout=120.0):
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            info = json.loads((job / ".job.lock").read_text())
            if info.get("child_pid") and json.loads((job / "checkpoints" / "latest.json").read_text()):
                return info["child_pid"]
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    raise AssertionError("no checkpoint")


def _gone(pid, timeout=30.0):
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_a_signalled_sweep_stops_its_jobs_after_a_checkpoint(tmp_path):
    import signal

    out = tmp_path / "out"
    proc = _sweep_proc(_long_train(tmp_path, "g"), out)
    job = out / "g" / "train__seed=0"
    child = _wait_for_checkpoint(job)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 143, err
    assert _gone(child, 5.0)  # the job's whole process group
    assert "run the same command again to continue it" in err
    log = sorted(job.glob("log.*.txt"))[-1].read_text()
    assert "resume with: mas-rukf train --resume" in log
    summary = json.loads((out / "g" / "sweep.json").read_text())
    assert summary["jobs"][0]["status"] == "interrupted"


@pytest.mark.slow
def test_kill_9_of_a_sweep_stops_its_job_and_a_rerun_resumes_it(tmp_path):
    import signal

    from mas_rukf_env.atomic import FolderLock, LockedError

    out = tmp_path / "out"
    path = _long_train(tmp_path, "k")
    proc = _sweep_proc(path, out)
    job = out / "k" / "train__seed=0"
    child = _wait_for_checkpoint(job)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # the orphaned job still holds its folder: a rerun now would not start it beside it
    with pytest.raises(LockedError, match=f"its child pid {child}"):
        FolderLock(str(job), ".job.lock", "sweep job folder").acquire()
    # it notices its sweep is gone, writes a checkpoint and ends (its whole process group)
    assert _gone(child, 60.0)
    log = sorted(job.glob("log.*.txt"))[0].read_text()
    assert "the sweep (pid" in log and "resume with:" in log
    ck = json.loads((job / "checkpoints" / "latest.json").read_text())["timesteps"]
    # the rerun resumes it in the same folder (a smaller budget so that it ends soon)
    cfg = json.loads((job / "config.json").read_text())
    cfg["args"]["total_timesteps"] = ck + 192
    (job / "config.json").write_text(json.dumps(cfg))
    from mas_rukf_env.atomic import sha256_file

    # the manifests record the config's digest (resume refuses an unrecorded edit): stamp the new one
    for m in [job / "checkpoints" / "latest.json", *(job / "checkpoints").glob("manifest_*.json")]:
        doc = json.loads(m.read_text())
        m.write_text(json.dumps({**doc, "config_sha256": sha256_file(str(job / "config.json"))}))
    rerun = _sweep_proc(path, out)
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err
    rec = json.loads((job / "DONE.json").read_text())
    assert rec["attempts"][-1]["argv"][:2] == ["train", "--resume"]
    assert json.loads((job / "timing.json").read_text())["sessions"][-1]["resumed_from"] == ck
    assert sorted(p.name for p in (out / "k").iterdir() if p.is_dir()) == ["train__seed=0"]
