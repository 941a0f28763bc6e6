"""numba's private names: one module holds them, the pin matches the range it was checked
against, and a numba it does not know degrades to plain ``numba.njit`` with one warning."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mas_rukf_env.core import _numba_compat as compat

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "mas_rukf_env"

# numba's internals the package needs (issue 35's list): only _numba_compat.py may name them
PRIVATE_ATTRS = {
    "_CacheLocator",
    "_impl_class",
    "_locator_classes",
    "_open_for_write",
    "_cache_path",
    "_impl",
    "_cache_file",
    "_cache",
    "_compile_for_args",
    "_launch_threads",
    "_is_initialized",
    "global_compiler_lock",
}
PUBLIC_MODULES = {"numba", "numba.extending", "numba.typed", "numba.types"}


def test_version_range():
    lo, hi = compat.TESTED
    assert compat.version_problem(f"{lo[0]}.{lo[1]}.0") is None
    assert compat.version_problem(f"{hi[0]}.{hi[1]}.9") is None
    assert "outside the tested range" in compat.version_problem(f"{lo[0]}.{lo[1] - 1}.9")
    assert "outside the tested range" in compat.version_problem(f"{hi[0]}.{hi[1] + 1}.0")
    assert "outside the tested range" in compat.version_problem("not-a-version")
    assert compat.ENABLED, compat.PROBLEM  # the numba of this venv is in the range


def test_the_pin_is_the_tested_range():
    (line,) = [
        ln for ln in (ROOT / "pyproject.toml").read_text().splitlines() if ln.strip().startswith('"numba')
    ]
    lo, hi = compat.TESTED
    assert line.strip().rstrip(",") == f'"numba>={lo[0]}.{lo[1]},<{hi[0]}.{hi[1] + 1}"'
    assert f"{lo[0]}.{lo[1]}" in (compat.__doc__ or "") and f"{hi[0]}.{hi[1]}" in (compat.__doc__ or "")


def _private_uses(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("numba"):
            if node.module not in PUBLIC_MODULES:
                found.append(f"{path.name}:{node.lineno} from {node.module} import ...")
        elif isinstance(node, ast.Import):
            found += [
                f"{path.name}:{node.lineno} import {a.name}"
                for a in node.names
                if a.name.startswith("numba.") and a.name not in PUBLIC_MODULES
            ]
        elif isinstance(node, ast.Attribute) and node.attr in PRIVATE_ATTRS:
            found.append(f"{path.name}:{node.lineno} .{node.attr}")
        elif isinstance(node, ast.Name) and node.id in PRIVATE_ATTRS:
            found.append(f"{path.name}:{node.lineno} {node.id}")
    return found


def test_only_the_compat_module_touches_numba_internals():
    files = [p for p in PACKAGE.rglob("*.py") if p.name != "_numba_compat.py"]
    assert len(files) > 20
    uses = [u for p in files for u in _private_uses(p)]
    assert uses == []
    assert _private_uses(PACKAGE / "core" / "_numba_compat.py")  # (the scan does see them)


_PLAIN = r"""
import json, os, warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    import mas_rukf_env as mre
    from mas_rukf_env.core import _jit, fasttrig
    out = {"max2": fasttrig.max2(1.0, 2.0), "cached": _jit.is_cached(fasttrig.max2),
           "source": _jit.cache_info().source}
    if os.environ.get("STEP"):
        env = mre.parallel_env()
        env.reset(seed=0)
        obs, rew, *_ = env.step({a: 4 for a in env.agents})
        out["rewards"] = len(rew)
out["warnings"] = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]
print(json.dumps(out))
"""


def _pretend(tmp_path: Path, version: str, step: bool = False) -> dict:
    env = {
        **os.environ,
        "MAS_RUKF_NUMBA_VERSION": version,
        "MAS_RUKF_CACHE_DIR": str(tmp_path / "cache"),
        "PYTHONPATH": str(ROOT),
    }
    if step:
        env["STEP"] = "1"
    out = subprocess.run(
        [sys.executable, "-c", _PLAIN], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_an_unknown_numba_is_plain_numba_with_one_warning(tmp_path):
    got = _pretend(tmp_path, "0.99.0")
    assert got["max2"] == 2.0 and got["cached"] is False and got["source"] == "plain-numba"
    assert len(got["warnings"]) == 1, got["warnings"]
    assert re.search(r"numba 0\.99\.0 is outside the tested range 0\.59-0\.68", got["warnings"][0])
    assert "pip install 'numba>=0.59,<0.69'" in got["warnings"][0]
    assert not (tmp_path / "cache").exists()  # nothing of the package's own cache


@pytest.mark.slow
def test_an_unknown_numba_still_runs_an_env_step(tmp_path):
    """The whole per-period kernel compiled by plain numba.njit, in memory (about a minute)."""
    got = _pretend(tmp_path, "0.58.1", step=True)
    assert got["rewards"] > 0 and len(got["warnings"]) == 1 and got["source"] == "plain-numba"
