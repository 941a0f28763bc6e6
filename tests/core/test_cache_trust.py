"""The compiled-code cache is trusted only while nobody else can write it or swap it: checked on
the resolved path of every component, at each load, not only at import; ``warmup --cache-dir``
refuses a folder another user can write; an unusable ``MAS_RUKF_CACHE_DIR`` says why.

Each test reproduces a hole of issue 35 (the code before it failed each one).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from mas_rukf_env.core import _jit

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(os.name == "nt", reason="POSIX owners and modes")


def _unusable(tmp_path: Path) -> str:
    """A folder that cannot be created, even by root (the read-only mount of the issue): it
    lies under a regular file."""
    f = tmp_path / "a-file"
    f.write_text("")
    return str(f / "cache")


def test_a_symlink_to_a_world_writable_folder_is_refused(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # no sticky bit: anyone can rename what lies in it
    link = tmp_path / "my-cache"
    link.symlink_to(shared)
    loc = _jit.choose([(_jit.ENV_VAR, str(link))], "k")
    assert loc.path is None and loc.source == "untrusted"
    assert f"{shared} is writable by others (mode 777, no sticky bit)" in loc.tried[-1][2]
    shared.chmod(0o1777)  # /tmp's mode: others cannot rename our entries
    loc = _jit.choose([(_jit.ENV_VAR, str(link))], "k")
    assert loc.path == str(shared / f"{_jit.__version__}-k"), loc


def test_a_parent_other_users_can_write_is_refused_at_every_level(tmp_path):
    top = tmp_path / "a"
    keyed = top / "b" / "c" / "keyed"
    keyed.mkdir(parents=True, mode=0o755)
    for d in (top, top / "b", top / "b" / "c", keyed):
        d.chmod(0o755)
    assert _jit.trust_problem(str(keyed)) is None
    for d in (top, top / "b" / "c"):
        d.chmod(0o757)
        assert f"{d} is writable by others" in _jit.trust_problem(str(keyed))
        d.chmod(0o755)


_VICTIM = r"""
import os, pickle, shutil, warnings
warnings.simplefilter("always")
from mas_rukf_env.core import _jit, fasttrig

class Planted:
    def __reduce__(self):
        return (open, ({marker!r}, "w"))

loc = _jit.cache_info()
assert loc.path is not None and loc.source == "MAS_RUKF_CACHE_DIR", loc
# after the import, another user swaps the keyed folder for one of theirs (possible because its
# parent became writable by others): every index is a pickle that runs their code when loaded
os.chmod(os.path.dirname(loc.path), 0o777)
shutil.copytree(loc.path, loc.path + ".planted")
for name in os.listdir(loc.path + ".planted"):
    if name.endswith(".nbi"):
        with open(os.path.join(loc.path + ".planted", name), "wb") as f:
            pickle.dump(Planted(), f)
os.rename(loc.path, loc.path + ".mine")
os.rename(loc.path + ".planted", loc.path)
print(fasttrig.max2(1.0, 2.0), _jit.cache_stats()["loaded"])
"""


def test_a_cache_swapped_after_the_import_is_refused_before_any_load(tmp_path):
    """The hole: the keyed folder swapped after the victim's import (``MAS_RUKF_CACHE_DIR`` a
    link to a folder others can write) was loaded at the first call: its pickles ran."""
    root = tmp_path / "cache"
    env = {
        **os.environ,
        "MAS_RUKF_CACHE_DIR": str(root),
        "PYTHONPATH": str(ROOT),
    }
    fill = "from mas_rukf_env.core import fasttrig; fasttrig.max2(1.0, 2.0)"
    subprocess.run([sys.executable, "-c", fill], env=env, check=True, timeout=300)
    marker = tmp_path / "planted-code-ran"
    victim = _VICTIM.replace("{marker!r}", repr(str(marker)))
    out = subprocess.run([sys.executable, "-c", victim], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["2.0", "0"]  # compiled in memory, nothing loaded
    assert not marker.exists()
    assert "refusing the compiled-code cache" in out.stderr and "writable by others" in out.stderr


def test_may_use_refuses_a_folder_once_and_for_the_rest_of_the_process(tmp_path, monkeypatch):
    monkeypatch.setattr(_jit, "_warned", set())
    monkeypatch.setattr(_jit, "_refused", set())
    keyed = tmp_path / "keyed"
    keyed.mkdir(mode=0o755)
    keyed.chmod(0o755)
    assert _jit.may_use(str(keyed))
    (keyed / "planted.nbi").write_bytes(b"")
    (keyed / "planted.nbi").chmod(0o666)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert not _jit.may_use(str(keyed))
        (keyed / "planted.nbi").unlink()
        assert not _jit.may_use(str(keyed))  # refused for the rest of the process
    assert len(w) == 1 and "planted.nbi is writable by" in str(w[0].message)


def test_an_unusable_cache_dir_warns_with_the_reason(tmp_path, monkeypatch):
    """The hole: an unusable ``MAS_RUKF_CACHE_DIR`` fell back silently."""
    monkeypatch.setenv(_jit.ENV_VAR, _unusable(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(_jit, "_location", None)
    monkeypatch.setattr(_jit, "_warned", set())
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        loc = _jit.cache_info()
    assert loc.source == "user"
    msgs = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]
    assert len(msgs) == 1, msgs
    assert "$MAS_RUKF_CACHE_DIR" in msgs[0] and _unusable(tmp_path) in msgs[0]
    assert "NotADirectoryError" in msgs[0] and str(tmp_path / "xdg") in msgs[0]


def _warmup(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "mas_rukf_env.train.cli", "warmup", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_warmup_refuses_a_cache_dir_others_can_write(tmp_path, capsys):
    """The hole: ``mas-rukf warmup --cache-dir DIR`` with DIR of mode 777 exited 0, silently."""
    from mas_rukf_env.train.cli import main

    folder = tmp_path / "open"
    folder.mkdir()
    folder.chmod(0o777)
    assert main(["warmup", "--cache-dir", str(folder)]) == 2
    err = capsys.readouterr().err
    assert f"--cache-dir {folder}: refused: {folder} is writable by others (mode 777" in err
    assert os.listdir(folder) == []  # nothing created, nothing compiled
    # a folder below one others can write: refused too (they could swap it)
    assert main(["warmup", "--cache-dir", str(folder / "mine"), "--info"]) == 2
    assert "refused" in capsys.readouterr().err and not (folder / "mine").exists()


def test_warmup_refuses_a_cache_dir_owned_by_another_user(tmp_path, monkeypatch, capsys):
    from mas_rukf_env.train.cli import main

    folder = tmp_path / "theirs"
    folder.mkdir(mode=0o755)
    if os.getuid() == 0:
        os.chown(folder, 65534, -1)
        who = "65534"
    else:  # as another user would see this user's folder
        monkeypatch.setattr(os, "getuid", lambda: os.geteuid() + 1)
        who = str(os.geteuid())
    assert main(["warmup", "--cache-dir", str(folder), "--info"]) == 2
    err = capsys.readouterr().err
    assert "refused" in err and f"is owned by uid {who}" in err


def test_warmup_in_a_usable_cache_dir_still_works(tmp_path):
    out = _warmup("--cache-dir", str(tmp_path / "ok"), "--info")
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"numba cache: {tmp_path / 'ok'}/" in out.stdout and "writable" in out.stdout
    assert "{" not in out.stdout  # (the child's JSON line is not printed)
