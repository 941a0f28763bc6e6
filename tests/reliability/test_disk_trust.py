"""Trust nothing on disk: the ten attacks of issue 25 (docs/reliability.md section 5, "Trust
nothing on disk"). Each test plants or damages something on disk and asserts the specific error,
or that nothing outside the folder under attack was written."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from mas_rukf_env.core import _jit

ROOT = Path(__file__).resolve().parents[2]
ROOT_USER = hasattr(os, "getuid") and os.getuid() == 0
OTHER_UID = 65534  # nobody


# -- 1. the compile cache: one ownership and mode rule for every location -----------------------


def _keyed(root: Path, key: str) -> Path:
    d = root / f"{_jit.__version__}-{key}"
    d.mkdir(parents=True, mode=0o755)
    d.chmod(0o755)
    return d


def _choose(source: str, root: Path, key: str) -> _jit.CacheLocation:
    return _jit.choose([(source, str(root)), ("temp", str(root.parent / "never-reached" / "numba"))], key)


@pytest.mark.parametrize("source", ["MAS_RUKF_CACHE_DIR", "NUMBA_CACHE_DIR", "user", "temp"])
def test_a_cache_folder_others_can_write_is_refused_for_every_location(tmp_path, source):
    root = tmp_path / f"mas-rukf-env-{os.getuid()}" / "numba"
    root.parent.mkdir(mode=0o700)
    keyed = _keyed(root, "k")
    (keyed / "linalg.wrap_angle-16.py311.nbi").write_bytes(b"planted")
    (keyed / "linalg.wrap_angle-16.py311.nbi").chmod(0o644)
    assert _choose(source, root, "k").path == str(keyed)  # trusted: used

    keyed.chmod(0o777)
    loc = _choose(source, root, "k")
    assert loc.path is None and loc.source == "untrusted"  # not the next candidate either
    assert loc.tried[-1] == (source, str(keyed), f"{keyed} is writable by group (mode 777)")
    keyed.chmod(0o757)
    assert _choose(source, root, "k").tried[-1][2] == f"{keyed} is writable by others (mode 757)"


def test_a_cache_file_others_can_write_or_a_link_is_refused(tmp_path):
    keyed = _keyed(tmp_path / "cache", "k")
    nbi = keyed / "linalg.wrap_angle-16.py311.nbi"
    nbi.write_bytes(b"planted")
    nbi.chmod(0o664)
    loc = _choose("MAS_RUKF_CACHE_DIR", tmp_path / "cache", "k")
    assert loc.source == "untrusted" and loc.tried[-1][2] == f"{nbi} is writable by group (mode 664)"
    nbi.unlink()
    nbi.symlink_to(tmp_path / "elsewhere.nbi")
    loc = _choose("MAS_RUKF_CACHE_DIR", tmp_path / "cache", "k")
    assert loc.tried[-1][2] == f"{nbi} is not a regular file (or is a symbolic link)"
    nbi.unlink()
    (tmp_path / "real").mkdir(mode=0o755)
    keyed.rmdir()
    keyed.symlink_to(tmp_path / "real")
    loc = _choose("MAS_RUKF_CACHE_DIR", tmp_path / "cache", "k")
    assert loc.tried[-1][2] == f"{keyed} is not a directory (or is a symbolic link)"


@pytest.mark.skipif(not ROOT_USER, reason="needs root to hand a file to another user")
def test_a_cache_folder_or_file_of_another_user_is_refused(tmp_path):
    keyed = _keyed(tmp_path / "cache", "k")
    nbi = keyed / "linalg.wrap_angle-16.py311.nbi"
    nbi.write_bytes(b"planted")
    nbi.chmod(0o644)
    os.chown(nbi, OTHER_UID, -1)
    loc = _choose("NUMBA_CACHE_DIR", tmp_path / "cache", "k")
    assert loc.tried[-1][2] == f"{nbi} is owned by uid {OTHER_UID}, not by this user or root"
    os.chown(nbi, 0, -1)
    os.chown(keyed, OTHER_UID, -1)
    loc = _choose("NUMBA_CACHE_DIR", tmp_path / "cache", "k")
    assert loc.tried[-1][2] == f"{keyed} is owned by uid {OTHER_UID}, not by this user or root"


def test_a_read_only_prebuilt_cache_follows_the_same_rule(tmp_path, monkeypatch):
    pre = tmp_path / "image-cache"
    keyed = _keyed(pre, "k")
    nbi = keyed / "kernel.wrap_angle-55.py311.nbi"
    nbi.write_bytes(b"")
    nbi.chmod(0o644)
    real = _jit._writable
    monkeypatch.setattr(_jit, "_writable", lambda p: "PermissionError" if p.startswith(str(pre)) else real(p))
    loc = _choose("MAS_RUKF_CACHE_DIR", pre, "k")
    assert loc.path == str(keyed) and not loc.writable
    nbi.chmod(0o666)
    loc = _choose("MAS_RUKF_CACHE_DIR", pre, "k")
    assert loc.path is None and loc.tried[-1][2] == f"{nbi} is writable by group (mode 666)"


class _Planted:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _run(code: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300
    )


@pytest.mark.skipif(not ROOT_USER, reason="needs root to plant files as another user")
def test_a_planted_index_in_a_shared_numba_cache_dir_never_runs(tmp_path):
    """The attack: another user pre-creates the keyed folder under NUMBA_CACHE_DIR=/tmp-like
    root and plants a pickle as numba's index of a compiled function."""
    shared = tmp_path / "shared"
    from mas_rukf_env.core import linalg

    keyed = shared / "mas-rukf-env" / f"{_jit.__version__}-{_jit.env_key()}"
    keyed.mkdir(parents=True)
    marker = tmp_path / "PWNED"
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    own = _jit.function_key(linalg.wrap_angle.py_func, linalg.wrap_angle.targetoptions)[:16]
    with open(keyed / f"linalg.wrap_angle-{own}.{tag}.nbi", "wb") as f:  # the index numba reads
        pickle.dump(_Planted(str(marker)), f)
    for p in (shared, keyed.parent, keyed, *keyed.iterdir()):
        os.chown(p, OTHER_UID, OTHER_UID)
        p.chmod(0o777)
    env = {k: v for k, v in os.environ.items() if k != "MAS_RUKF_CACHE_DIR"}
    env.update(NUMBA_CACHE_DIR=str(shared), PYTHONPATH=str(ROOT))
    out = _run(
        "from mas_rukf_env.core import linalg, _jit; print(linalg.wrap_angle(4.0), _jit.cache_info().path)",
        env,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert not marker.exists()
    assert out.stdout.split()[-1] == "None"  # compiled in memory
    warning = [line for line in out.stderr.splitlines() if "refusing the compiled-code cache" in line]
    assert len(warning) == 1 and "NUMBA_CACHE_DIR" in warning[0] and f"owned by uid {OTHER_UID}" in warning[0]


def test_cache_files_written_under_umask_002_pass_the_rule(tmp_path):
    """numba writes 0666 less the umask; ours 0644 less the umask, so a umask of 002 (common with
    user private groups) gives a cache the next process trusts and loads."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(MAS_RUKF_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    code = (
        "import os, json; os.umask(0o002)\n"
        "from mas_rukf_env.core import linalg, _jit\n"
        "linalg.wrap_angle(4.0)\n"
        "print(json.dumps([_jit.cache_info().path, _jit.cache_stats()]))\n"
    )
    import json

    first = _run(code, env)
    assert first.returncode == 0, first.stderr[-2000:]
    path, stats = json.loads(first.stdout.splitlines()[-1])
    assert path is not None and stats["compiled"] == 1
    modes = {p.name: p.stat().st_mode & 0o777 for p in Path(path).iterdir()}
    assert modes and all(m & 0o022 == 0 for m in modes.values()), modes
    again = _run(code, env)
    path2, stats2 = json.loads(again.stdout.splitlines()[-1])
    assert path2 == path and stats2["loaded"] == 1 and stats2["compiled"] == 0
    assert "refusing" not in again.stderr


# -- 2-4. run folders: links, --run-name links, a tampered config.json or final.json ------------

SHORT = ["--overrides", "plant__horizon=2.0"]
TINY = ["--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
PPO = ["--algo", "ppo", "--n-steps", "32", "--checkpoint-freq", "192", "--eval-freq", "384"]


@pytest.fixture(scope="module")
def ref(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished PPO run of 384 timesteps (checkpoints at 192 and 384)."""
    from mas_rukf_env.train.cli import main

    runs = tmp_path_factory.mktemp("ref")
    assert (
        main(["train", "--runs-dir", str(runs), "--run-name", "ref", *TINY, *PPO, "--total-timesteps", "384"])
        == 0
    )
    return runs / "ref"


@pytest.fixture()
def unfinished(ref: Path, tmp_path: Path) -> Path:
    """The reference run without its final files: ``--resume`` continues it."""
    import shutil

    c = tmp_path / "runs" / "copy"
    shutil.copytree(ref, c)
    for f in ("final_model.zip", "final_vecnormalize.npz", "final.json"):
        (c / f).unlink()
    return c


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("planted", ["monitor/train.monitor.csv", ".lock", "checkpoints"])
def test_a_link_in_a_run_folder_is_refused_and_its_target_untouched(unfinished, tmp_path, capsys, planted):
    from mas_rukf_env.train.cli import main

    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "file").write_bytes(b"the victim's data\n" * 100)
    link = unfinished / planted
    if link.is_dir():
        import shutil

        shutil.move(link, victim / "dir")
        link.symlink_to(victim / "dir")
    else:
        link.unlink(missing_ok=True)
        link.symlink_to(victim / "file")
    before = _snapshot(victim)
    assert main(["train", "--resume", str(unfinished), "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert f"run folder {unfinished}: {link} is a symbolic link (to {victim}" in err
    assert _snapshot(victim) == before and not (unfinished / "final.json").exists()


def test_a_lock_file_that_is_a_link_is_not_followed(tmp_path):
    from mas_rukf_env.atomic import FolderLock

    (tmp_path / "victim").write_bytes(b"keep")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / ".lock").symlink_to(tmp_path / "victim")
    with pytest.raises(
        ValueError, match=r"\.lock is a symbolic link; refusing to lock run folder through it"
    ):
        FolderLock(str(tmp_path / "run"), ".lock", "run folder").acquire()
    assert (tmp_path / "victim").read_bytes() == b"keep"


def test_a_run_name_that_is_a_link_writes_nothing_outside_runs_dir(tmp_path, capsys):
    from mas_rukf_env.train.cli import main

    runs, elsewhere = tmp_path / "runs", tmp_path / "elsewhere"
    runs.mkdir()
    elsewhere.mkdir()
    (runs / "link").symlink_to(elsewhere)
    args = ["train", "--runs-dir", str(runs), "--run-name", "link", *TINY, *PPO, "--total-timesteps", "192"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"run_name='link': {runs / 'link'} is a symbolic link (to {elsewhere})" in err
    assert list(elsewhere.iterdir()) == []


def _edit_config(run: Path, edit) -> None:
    import json

    p = run / "config.json"
    doc = json.loads(p.read_text())
    edit(doc)
    p.write_text(json.dumps(doc, indent=1))


def _copy(ref: Path, tmp_path: Path) -> Path:
    import shutil

    return Path(shutil.copytree(ref, tmp_path / "copy"))


def test_a_config_json_edited_to_another_scenario_is_damaged(ref, tmp_path):
    from mas_rukf_env.train.learn.train import load_run, run_status

    assert run_status(str(ref)) == ("complete", "")
    run = _copy(ref, tmp_path)
    _edit_config(run, lambda d: d["args"].update(scenario="default/comm-delay"))
    status, why = run_status(str(run))
    assert status == "damaged"
    assert why == (
        f"{run / 'config.json'}: args.scenario='default/comm-delay', but the run trained on "
        "scenario_config.name='default/uncertain-dynamics' (the file was edited)"
    )
    with pytest.raises(ValueError, match="the file was edited"):
        load_run(str(run))


def test_a_config_json_with_edited_overrides_is_damaged(ref, tmp_path):
    from mas_rukf_env.train.learn.train import run_status

    run = _copy(ref, tmp_path)
    _edit_config(run, lambda d: d["args"].update(overrides=["plant__horizon=4.0"]))
    assert run_status(str(run))[1] == (
        f"{run / 'config.json'}: args.overrides gives plant__horizon=4.0, but the run trained with "
        "scenario_config.plant.horizon=2.0 (the file was edited)"
    )


def test_any_edit_of_config_json_after_the_run_is_seen_by_its_digest(ref, tmp_path):
    from mas_rukf_env.train.learn.train import run_status

    run = _copy(ref, tmp_path)
    _edit_config(run, lambda d: d.update(created="2020-01-01 00:00:00"))  # consistent, but edited
    assert run_status(str(run)) == (
        "damaged",
        f"{run / 'config.json'} was edited after the run ended (its sha256 differs from final.json's)",
    )


def test_a_final_json_of_another_format_is_damaged(ref, tmp_path):
    import json

    from mas_rukf_env.train.learn.train import run_status

    run = _copy(ref, tmp_path)
    fin = json.loads((run / "final.json").read_text())
    for fmt in (1, "2", None):
        (run / "final.json").write_text(json.dumps({**fin, "format": fmt}))
        assert run_status(str(run)) == ("damaged", f"{run / 'final.json'} has format {fmt!r}, not 2")


def test_resume_refuses_a_config_json_edited_after_its_checkpoint(unfinished, capsys):
    from mas_rukf_env.train.cli import main

    _edit_config(unfinished, lambda d: d.update(created="2020-01-01 00:00:00"))
    assert main(["train", "--resume", str(unfinished), "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert f"{unfinished / 'config.json'} was edited after the checkpoint at timestep 384" in err
    assert "--restart" in err and not (unfinished / "final.json").exists()
