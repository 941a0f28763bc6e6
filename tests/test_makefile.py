"""`make` runs setup.sh once: its targets depend on the stamp setup.sh writes last (.venv/.setup-stamp),
so a set-up clone goes straight to the work and a fresh clone (or a changed pyproject.toml / setup.sh /
tools/torch_cpu.sh) installs first; the package's setuptools configuration builds without warnings."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ("test", "reproduce", "docs", "setup")

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def _checkout(tmp_path: Path, stamp: bool) -> Path:
    root = tmp_path / "clone"
    (root / "tools").mkdir(parents=True)
    for rel in ("Makefile", "setup.sh", "pyproject.toml", "tools/torch_cpu.sh"):
        shutil.copy(ROOT / rel, root / rel)
    if stamp:
        (root / ".venv").mkdir()
        (root / ".venv" / ".setup-stamp").write_text("numpy==2.0\n")
        later = (root / "pyproject.toml").stat().st_mtime + 10
        os.utime(root / ".venv" / ".setup-stamp", (later, later))
    return root


def _plan(root: Path, target: str) -> list[str]:
    """The commands `make -n <target>` would run (none is run)."""
    # a fresh make, not a sub-make of the `make test` that may be running this test: without
    # MAKELEVEL/MAKEFLAGS it prints no "make[1]: Entering directory" line
    env = {k: v for k, v in os.environ.items() if k not in ("MAKELEVEL", "MAKEFLAGS", "MFLAGS")}
    out = subprocess.run(
        ["make", "--no-print-directory", "-n", target],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


@pytest.mark.parametrize("target", TARGETS)
def test_a_fresh_clone_runs_setup_first(tmp_path, target):
    plan = _plan(_checkout(tmp_path, stamp=False), target)
    assert plan[0] == "./setup.sh"


@pytest.mark.parametrize("target", TARGETS)
def test_a_set_up_clone_runs_no_install_step(tmp_path, target):
    plan = _plan(_checkout(tmp_path, stamp=True), target)
    assert not any("setup.sh" in ln or "pip install" in ln for ln in plan), plan
    if target == "test":
        assert plan[0] == ".venv/bin/ruff check ." and any("pytest" in ln for ln in plan)


@pytest.mark.parametrize("changed", ["pyproject.toml", "setup.sh", "tools/torch_cpu.sh"])
def test_a_changed_install_input_runs_setup_again(tmp_path, changed):
    root = _checkout(tmp_path, stamp=True)
    later = (root / ".venv" / ".setup-stamp").stat().st_mtime + 10
    os.utime(root / changed, (later, later))
    assert _plan(root, "test")[0] == "./setup.sh"


def test_setup_writes_the_stamp_last_and_removes_a_stale_one_first():
    lines = [ln.strip() for ln in (ROOT / "setup.sh").read_text().splitlines()]
    code = [ln for ln in lines if ln and not ln.startswith("#")]
    first_install = next(i for i, ln in enumerate(code) if "pip install" in ln)
    removes = next(i for i, ln in enumerate(code) if ln.startswith("rm -f .venv/.setup-stamp"))
    assert removes < first_install
    assert code[-1] == "mv .venv/.setup-stamp.tmp .venv/.setup-stamp"
    assert "pip freeze" in code[-2]


def _setuptools_config() -> dict:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _importable_folders(cfg: dict) -> set[str]:
    """Every non-empty folder below a package-dir root, by its installed name: what setuptools
    takes for an importable package."""
    found = set()
    for name, folder in cfg["package-dir"].items():
        base = ROOT / folder
        found.add(name)
        for d in base.rglob("*"):
            rel = d.relative_to(base).parts
            if not d.is_dir() or not any(d.iterdir()) or "__pycache__" in rel:
                continue
            if all(re.fullmatch(r"[A-Za-z_]\w*", p) for p in rel):
                found.add(".".join((name, *rel)))
    return found


def test_every_package_folder_is_listed():
    """setuptools warns (BuildBackendWarning, on every install) about an importable folder the
    `packages` list lacks, and leaves its files out of the wheel."""
    cfg = _setuptools_config()
    missing = _importable_folders(cfg) - set(cfg["packages"])
    assert not missing, f"add {sorted(missing)} to [tool.setuptools] packages in pyproject.toml"


@pytest.mark.slow
def test_the_wheel_builds_without_warnings_and_carries_the_data(tmp_path):
    import zipfile

    src = tmp_path / "src"
    skip = shutil.ignore_patterns(
        ".git", ".venv*", "build", "dist", "*.egg-info", "runs", "results", "__pycache__"
    )
    shutil.copytree(ROOT, src, ignore=skip)
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(src)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Warning" not in out.stdout + out.stderr, (out.stdout + out.stderr)[-3000:]
    (whl,) = tmp_path.glob("mas_rukf_env-*.whl")
    names = set(zipfile.ZipFile(whl).namelist())
    data = ROOT / "mas_rukf_env" / "data"
    expected = {
        f"mas_rukf_env/{p.relative_to(data.parent).as_posix()}" for p in data.rglob("*") if p.is_file()
    }
    assert expected and expected <= names, sorted(expected - names)
    assert "mas_rukf_env/py.typed" in names
