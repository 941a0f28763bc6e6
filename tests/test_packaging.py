"""One top-level import name: agents/ and train/ are mas_rukf_env.agents / mas_rukf_env.train,
installed (package-dir mapping) and from a checkout (mas_rukf_env._source_tree)."""

from __future__ import annotations

import importlib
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
    assert "mas-rukf = mas_rukf_env.train.cli:main" in eps
    assert "License-Expression: MIT" in meta
    core = [ln for ln in meta.splitlines() if ln.startswith("Requires-Dist:") and "extra ==" not in ln]
    assert core and not any(w in ln for ln in core for w in ("torch", "stable-baselines3", "matplotlib"))
