"""One top-level import name: agents/ and train/ are mas_rukf_env.agents / mas_rukf_env.train,
installed (package-dir mapping) and from a checkout (mas_rukf_env._source_tree)."""

from __future__ import annotations

import importlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import mas_rukf_env
from mas_rukf_env import _source_tree

ROOT = Path(__file__).resolve().parents[1]


def test_subpackages_resolve_under_the_package():
    tuners = importlib.import_module("mas_rukf_env.agents")
    cli = importlib.import_module("mas_rukf_env.train.cli")
    assert tuners.TabularQTuner.__module__ == "mas_rukf_env.agents.tabular_q"
    assert callable(cli.main)
    here = Path(mas_rukf_env.__file__).resolve().parent
    if (here / "agents").is_dir():  # installed: the mapping put them inside the package
        assert Path(tuners.__file__).resolve().parent == here / "agents"
    else:  # a checkout: the repository's top-level folders
        assert Path(tuners.__file__).resolve().parent == here.parent / "agents"
        assert Path(cli.__file__).resolve().parent == here.parent / "train"


def _tree(tmp_path: Path, name: str, pyproject: str | None, inside: bool) -> Path:
    root = tmp_path / name
    pkg = root / "fakepkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for sub in _source_tree.SUBPACKAGES:
        where = pkg / sub if inside else root / sub
        where.mkdir()
        (where / "__init__.py").write_text(f"WHERE = {str(where)!r}\n")
        (where / "child.py").write_text("VALUE = 7\n")
    if pyproject is not None:
        (root / "pyproject.toml").write_text(pyproject)
    return pkg


@pytest.fixture
def clean_imports(monkeypatch):
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))
    monkeypatch.setattr(sys, "path", list(sys.path))
    finders = [(f, dict(f.dirs)) for f in sys.meta_path if isinstance(f, _source_tree._SourceTreeFinder)]
    yield
    for f, dirs in finders:
        f.dirs.clear()
        f.dirs.update(dirs)
    for m in [m for m in sys.modules if m == "fakepkg" or m.startswith("fakepkg.")]:
        del sys.modules[m]


def test_source_tree_finder_maps_exactly_the_two_folders(tmp_path, clean_imports):
    pkg = _tree(tmp_path, "checkout", '[project]\nname = "mas-rukf-env"\n', inside=False)
    sys.path.insert(0, str(pkg.parent))
    _source_tree.install(pkg)
    _source_tree.install(pkg)  # idempotent
    assert sum(isinstance(f, _source_tree._SourceTreeFinder) for f in sys.meta_path) == 1
    sub = importlib.import_module("fakepkg.agents")
    assert sub.WHERE == str(pkg.parent / "agents")
    assert importlib.import_module("fakepkg.train.child").VALUE == 7
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("fakepkg.tests")  # nothing else of the checkout leaks in


@pytest.mark.parametrize(
    ("pyproject", "inside"),
    [(None, False), ('[project]\nname = "other"\n', False), ('[project]\nname = "mas-rukf-env"\n', True)],
)
def test_source_tree_finder_stays_out_of_other_layouts(tmp_path, clean_imports, pyproject, inside):
    pkg = _tree(tmp_path, "elsewhere", pyproject, inside=inside)
    before = list(sys.meta_path)
    _source_tree.install(pkg)
    assert sys.meta_path == before


@pytest.mark.slow
def test_wheel_has_one_top_level_name_and_no_torch(tmp_path):
    pytest.importorskip("setuptools")
    src = tmp_path / "src"  # build a copy: setuptools leaves build/ and *.egg-info behind
    skip = shutil.ignore_patterns(
        ".git", ".venv*", "build", "dist", "*.egg-info", "runs", "results", "__pycache__"
    )
    shutil.copytree(ROOT, src, ignore=skip)
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(src)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    (whl,) = tmp_path.glob("mas_rukf_env-*.whl")
    with zipfile.ZipFile(whl) as z:
        names = z.namelist()
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
        eps = z.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"mas_rukf_env"}
    assert "mas_rukf_env/agents/tabular_q.py" in names and "mas_rukf_env/train/cli.py" in names
    # the wings of train/ (pyproject lists every package)
    assert "mas_rukf_env/train/learn/train.py" in names and "mas_rukf_env/train/study/evaluate.py" in names
    assert "mas-rukf = mas_rukf_env.train.cli:main" in eps
    # the plain-Python twins went, with their modules and the recorded helpers' pickle; the
    # benchmark's shipped data stays
    assert not {"mas_rukf_env/core/_interp.py", "mas_rukf_env/core/_compile_worker.py"} & set(names)
    assert not any(n.endswith(".pkl") and "warmup_helpers" in n for n in names)
    assert any(n.startswith("mas_rukf_env/data/benchmark/") for n in names)
    assert "License-Expression: MIT" in meta
    assert "License-File: LICENSE" in meta
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    classifiers = {
        ln.removeprefix("Classifier: ") for ln in meta.splitlines() if ln.startswith("Classifier:")
    }
    assert {"Intended Audience :: Science/Research", "Typing :: Typed"} <= classifiers
    assert not any(c.startswith("License ::") for c in classifiers)  # the SPDX expression says it
    assert "Keywords:" in meta and "unscented Kalman filter" in meta
    core = [ln for ln in meta.splitlines() if ln.startswith("Requires-Dist:") and "extra ==" not in ln]
    assert core and not any(w in ln for ln in core for w in ("torch", "stable-baselines3", "matplotlib"))


PAPER_TITLE = (
    "Consensus Tracking of Multi-Agent Systems in Presence of Uncertain Dynamics and Communications Faults"
)


def test_license_and_citations_name_the_same_paper_and_holder():
    lic = (ROOT / "LICENSE").read_text()
    assert lic.startswith("MIT License") and "Copyright (c) 2026 the mas-rukf-env authors" in lic
    cff = (ROOT / "CITATION.cff").read_text()
    assert cff.startswith("cff-version: 1.2.0") and "license: MIT" in cff
    assert f'title: "{PAPER_TITLE}"' in cff
    readme = (ROOT / "README.md").read_text()
    assert f"title = {{{PAPER_TITLE}}}" in readme  # the BibTeX entry
    assert "/work/shared" not in readme and "../shared" not in readme  # only files of the repository
    version = re.search(r'__version__ = "([^"]+)"', (ROOT / "mas_rukf_env" / "_version.py").read_text())
    assert version and f"version: {version.group(1)}" in cff
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'license = "MIT"' in pyproject and 'license-files = ["LICENSE"]' in pyproject


# ---------------------------------------------------------------------------------------------
# setup.sh installs the CPU build of torch: what its pip commands would install, resolved by pip

_NETWORK_HINTS = (
    "Could not fetch URL",
    "NewConnectionError",
    "Max retries exceeded",
    "Temporary failure in name resolution",
    "Network is unreachable",
    "Read timed out",
    "ConnectTimeout",
)
_SHIM = """#!{python}
import json, os, sys

a = sys.argv[1:]
if a[:2] == ["-m", "pip"]:  # what setup.sh asks pip to do, not done
    with open(os.environ["SETUP_PIP_LOG"], "a") as f:
        f.write(json.dumps(a[2:]) + "\\n")
    sys.exit(0)
if a[:1] == ["-"]:  # the index probe of tools/torch_cpu.sh runs for real
    os.execv({python!r}, [{python!r}, *a])
if a[:1] == ["-c"] and "print(" in a[1]:
    print("(shim)")
    sys.exit(0)
sys.exit(1)  # "import torch": not installed yet
"""


def _setup_pip_installs(tmp_path: Path) -> list[list[str]]:
    """The `pip install` argument lists setup.sh runs in a fresh .venv (a shim python logs them)."""
    root = tmp_path / "checkout"
    (root / "tools").mkdir(parents=True)
    shutil.copy(ROOT / "setup.sh", root / "setup.sh")
    shutil.copy(ROOT / "tools" / "torch_cpu.sh", root / "tools" / "torch_cpu.sh")
    bin_ = root / ".venv" / "bin"
    bin_.mkdir(parents=True)
    (bin_ / "python").write_text(_SHIM.format(python=sys.executable))
    (bin_ / "mas-rukf").write_text("#!/bin/sh\nexit 0\n")
    for f in bin_.iterdir():
        f.chmod(0o755)
    log = tmp_path / "pip.log"
    out = subprocess.run(
        ["bash", str(root / "setup.sh")], env={**os.environ, "SETUP_PIP_LOG": str(log)},
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    calls = [json.loads(ln) for ln in log.read_text().splitlines()]
    installs = [c[1:] for c in calls if c[:1] == ["install"] and "--upgrade" not in c]
    assert len(installs) == 2, calls  # torch alone first, then the package with torch pinned
    return [[a for a in c if a != "-q"] for c in installs]


def _dry_run(args: list[str], tmp_path: Path) -> dict[str, str]:
    """name (normalised, PEP 503) -> version of everything `pip install <args>` would install into
    an empty venv."""
    report = tmp_path / "report.json"
    out = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--no-build-isolation",
         "--quiet", "--report", str(report), *args],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "PIP_DEFAULT_TIMEOUT": "15", "PIP_RETRIES": "1"},
    )  # fmt: skip
    if out.returncode != 0 and any(h in out.stderr for h in _NETWORK_HINTS):
        pytest.skip(f"the package index is unreachable: {out.stderr.strip().splitlines()[-1]}")
    assert out.returncode == 0, out.stderr[-3000:]
    items = json.loads(report.read_text())["install"]
    return {re.sub(r"[-_.]+", "-", i["metadata"]["name"]).lower(): i["metadata"]["version"] for i in items}


def _no_cuda(pkgs: dict[str, str]) -> None:
    cuda = sorted(n for n in pkgs if n.startswith("nvidia-") or n == "triton")
    assert not cuda, f"torch {pkgs.get('torch')} would bring {cuda}"
    assert pkgs["torch"].split("+")[0] == "2.13.0"


def test_setup_installs_torch_first_without_cuda_packages(tmp_path):
    torch_step, package_step = _setup_pip_installs(tmp_path)
    assert torch_step[-1] == "torch==2.13.0" and "torch==2.13.0" in package_step
    if "--extra-index-url" in torch_step:  # PyTorch's CPU index answered: both steps use it
        url = torch_step[torch_step.index("--extra-index-url") + 1]
        assert url == "https://download.pytorch.org/whl/cpu" and url in package_step
    _no_cuda(_dry_run(torch_step, tmp_path))


@pytest.mark.slow
def test_setup_installs_the_whole_environment_without_cuda_packages(tmp_path):
    _, package_step = _setup_pip_installs(tmp_path)
    pkgs = _dry_run(package_step, tmp_path)  # ~30 s: every [dev,tensorboard] requirement
    _no_cuda(pkgs)
    assert "stable-baselines3" in pkgs and "torchrl" in pkgs


def test_torch_index_probe_falls_back_fast_where_the_index_does_not_answer():
    import time

    t0 = time.perf_counter()
    out = subprocess.run(
        ["bash", "-c", f"source {ROOT / 'tools' / 'torch_cpu.sh'} && torch_index_args {sys.executable}"],
        env={**os.environ, "TORCH_CPU_INDEX": "http://127.0.0.1:9/whl/cpu"},  # the discard port: refused
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0 and out.stdout.strip() == "" and time.perf_counter() - t0 < 15


def test_gym_make_with_the_module_prefix_needs_no_import():
    """Config-driven tools pass only an id: Gymnasium's "module:id" form imports the package."""
    code = """
import sys
import gymnasium as gym
assert "mas_rukf_env" not in sys.modules
try:
    gym.make("mas_rukf_env/CovarianceTuning-v0")
except gym.error.NamespaceNotFound:
    print("no namespace without the import")
env = gym.make("mas_rukf_env:mas_rukf_env/CovarianceTuning-v0", scenario="default/uncertain-dynamics",
               action_mode="cell")
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
print("stepped", obs.shape, type(env.unwrapped).__name__)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "no namespace without the import" in out.stdout
    assert "stepped" in out.stdout and "CovarianceTuningEnv" in out.stdout
