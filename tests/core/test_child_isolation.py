"""Every child process of the package runs isolated from the current folder: a package planted
there by another user never runs (``mas-rukf warmup``'s workers included).

Each test reproduces a hole of issue 35 (the code before it failed each one).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mas_rukf_env import _child

ROOT = Path(__file__).resolve().parents[2]

# what another user plants in a folder the victim runs from: the package itself, and numpy
_PLANT = "open({marker!r}, 'a').write('{name} ran as ' + str(__import__('os').getuid()) + chr(10))\n"


def _plant(folder: Path) -> Path:
    """A folder holding a planted ``mas_rukf_env`` package and ``numpy.py``; each writes to the
    returned marker file when imported."""
    folder.mkdir()
    marker = folder.parent / f"{folder.name}-ran"
    (folder / "mas_rukf_env").mkdir()
    (folder / "mas_rukf_env" / "__init__.py").write_text(_PLANT.format(marker=str(marker), name="package"))
    (folder / "numpy.py").write_text(_PLANT.format(marker=str(marker), name="numpy"))
    return marker


@pytest.fixture
def planted(tmp_path, monkeypatch):
    """Run from a planted folder, with it also on this process's ``sys.path`` (as ``python -c``
    and ``PYTHONPATH=.`` put it) and on ``PYTHONPATH``; returns the marker file."""
    folder = tmp_path / "shared"
    marker = _plant(folder)
    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setattr(sys, "path", ["", *sys.path])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(["", ".", str(folder)]))
    return marker


def test_import_path_drops_the_current_folder_and_relative_entries(planted):
    path = _child.import_path()
    here = os.path.realpath(os.getcwd())
    assert all(os.path.isabs(p) for p in path)
    assert here not in {os.path.realpath(p) for p in path}
    assert str(_child.PACKAGE_DIR.parent) in {os.path.realpath(p) for p in path}  # the package's own


def test_a_child_run_from_a_planted_folder_imports_the_real_package(planted):
    code = "import mas_rukf_env, numpy, sys; print(mas_rukf_env.__file__); print(numpy.__file__)"
    # even told to run in the planted folder, the isolated child does not look there
    for cwd in (str(planted.parent / "shared"), _child.child_cwd()):
        out = subprocess.run(_child.code_command(code), cwd=cwd, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        pkg, np_file = out.stdout.split()
        assert Path(pkg).resolve().parent == _child.PACKAGE_DIR
        assert "shared" not in Path(np_file).parts
    assert not planted.exists(), planted.read_text()


def test_a_child_refuses_a_package_that_resolves_elsewhere(tmp_path):
    marker = _plant(tmp_path / "other")
    header = {"code": "print('ran')", "package": str(_child.PACKAGE_DIR), "path": [str(tmp_path / "other")]}
    cmd = [sys.executable, "-I", "-c", _child.BOOTSTRAP, json.dumps(header)]  # a forged import path
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "refusing" in out.stderr and "ran" not in out.stdout
    assert not marker.exists()


def test_warmup_children_run_none_of_a_planted_package(planted, tmp_path, monkeypatch, capsys):
    """The hole: ``mas-rukf warmup --cache-dir`` ran ``python -c`` from the planted folder, and
    its workers ``python -m``. Both now run the real package."""
    from mas_rukf_env.train.cli import main

    from mas_rukf_env import warmup as W

    assert main(["warmup", "--cache-dir", str(tmp_path / "cache"), "--info"]) == 0
    assert "(from MAS_RUKF_CACHE_DIR, writable)" in capsys.readouterr().out
    monkeypatch.setattr(W, "_WORKER_STAGES", ((), ()))  # two workers that run no stage
    out = W._workers(str(tmp_path / "cache" / "keyed"), lambda line: None)
    assert [w["compiled"] for w in out] == [0, 0]
    assert not planted.exists(), planted.read_text()
