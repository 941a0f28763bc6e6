"""The layout of train/: the learn/ and study/ wings, and the deprecated old paths of the modules
that moved into them (mas_rukf_env.train._moved.MOVED)."""

from __future__ import annotations

import ast
import importlib
import re
import sys
from pathlib import Path

import pytest
from import_graph import cycles, imports
from mas_rukf_env.train._moved import MOVED

ROOT = Path(__file__).resolve().parents[2]
TRAIN = ROOT / "train"
PKG = "mas_rukf_env.train"
# what stays at the top of train/: the command line, the sweep and its jobs, the small commands
STAYS = {
    *("cli", "args", "parallel"),
    *("sweep", "sweep_config", "job"),
    *("bench", "simulate_cmd", "dataset_cmd", "warmup_cmd"),
}
OLD = sorted(MOVED)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(TRAIN).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([PKG, *parts])


@pytest.mark.parametrize("old", OLD)
def test_an_old_path_warns_and_is_the_moved_module(old, monkeypatch):
    new = f"{PKG}.{MOVED[old]}.{old}"
    module = importlib.import_module(new)
    monkeypatch.delitem(sys.modules, f"{PKG}.{old}", raising=False)  # imported by an earlier test
    with pytest.warns(DeprecationWarning, match=re.escape(new)):
        alias = importlib.import_module(f"{PKG}.{old}")
    assert alias is module and sys.modules[f"{PKG}.{old}"] is module
    assert getattr(importlib.import_module(PKG), old) is module  # from mas_rukf_env.train import <old>


def test_from_an_old_path_import_and_monkeypatch_reach_the_moved_module(monkeypatch):
    import mas_rukf_env.train.study.evaluate as evaluate

    monkeypatch.delitem(sys.modules, f"{PKG}.evaluate", raising=False)
    with pytest.warns(DeprecationWarning, match=re.escape(f"{PKG}.study.evaluate")):
        from mas_rukf_env.train.evaluate import BASELINES, condition_config
    assert BASELINES is evaluate.BASELINES and condition_config is evaluate.condition_config
    monkeypatch.setattr(sys.modules[f"{PKG}.evaluate"], "QUICK_SCENARIO", "patched")
    assert evaluate.QUICK_SCENARIO == "patched"


def test_the_table_names_every_moved_module_and_the_top_keeps_the_rest():
    top = {p.stem for p in TRAIN.glob("*.py") if not p.name.startswith("_")}
    assert top == STAYS | set(MOVED)
    assert set(MOVED.values()) == {"learn", "study"}
    for old, wing in MOVED.items():
        assert (TRAIN / wing / f"{old}.py").is_file(), old
        alias = (TRAIN / f"{old}.py").read_text(encoding="utf-8")
        assert f"from .{wing} import {old} as _new" in alias and "sys.modules[__name__] = _new" in alias
        assert len(alias.splitlines()) < 20, f"train/{old}.py: an alias only"
    for wing in ("learn", "study"):
        assert ast.get_docstring(ast.parse((TRAIN / wing / "__init__.py").read_text(encoding="utf-8")))


def _python_files() -> list[Path]:
    """The repository's Python files (not its virtual environments, builds or results)."""
    skip = {"build", "dist", "runs", "results", "__pycache__"}
    tops = [d for d in ROOT.iterdir() if d.is_dir() and not d.name.startswith(".") and d.name not in skip]
    files = [*ROOT.glob("*.py"), *(p for d in tops for p in d.rglob("*.py"))]
    return [p for p in files if "__pycache__" not in p.parts and p != Path(__file__).resolve()]


def test_nothing_in_the_repository_imports_an_old_path():
    old = {f"{PKG}.{o}" for o in MOVED}
    found = []
    for path in _python_files():
        rel = path.relative_to(ROOT)
        if rel.parts[0] == "train":
            if rel.parent == Path("train") and rel.stem in MOVED:
                continue  # the alias itself
            name = _module_name(path)
        else:
            name = ".".join(rel.with_suffix("").parts)  # relative imports outside train/ stay outside
        for line, target in imports(path, name):
            if target in old or target.rpartition(".")[0] in old:
                found.append(f"{rel}:{line}: {target}")
    assert not found, found


def _import_graph() -> dict[str, set[str]]:
    """Module -> the modules of train/ it imports, at any depth and under ``TYPE_CHECKING``."""
    modules = {_module_name(p): p for p in TRAIN.rglob("*.py") if "__pycache__" not in p.parts}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        graph[name] = set()
        for _, target in imports(path, name):
            while target and target not in modules:
                target = target.rpartition(".")[0]  # module.name -> module
            if target and target != name:
                graph[name].add(target)
    return graph


def test_no_import_cycle_in_train():
    found = cycles(_import_graph())
    assert not found, found


def test_no_module_of_train_over_600_lines():
    long = {
        str(p.relative_to(ROOT)): n
        for p in TRAIN.rglob("*.py")
        if "__pycache__" not in p.parts and (n := len(p.read_text(encoding="utf-8").splitlines())) > 600
    }
    assert not long, long
