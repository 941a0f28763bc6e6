"""``MAS_RUKF_INTERPRET`` (the switch of the removed plain-Python twins): a process that still
sets it logs one warning and compiles first, whatever the value."""

from __future__ import annotations

import inspect
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mas_rukf_env.core import _jit

ROOT = Path(__file__).resolve().parents[2]

_PROBE = r"""
import json
from mas_rukf_env.core import _jit, fasttrig
print(json.dumps({"max2": fasttrig.max2(1.0, 2.0), "stats": _jit.cache_stats(),
                  "compiled": len(fasttrig.max2.signatures)}))
"""

MESSAGE = "MAS_RUKF_INTERPRET is gone: the kernels always compile first (docs/install.md)"


@pytest.mark.parametrize("value", ["only", "auto", "off"])
def test_a_set_interpret_switch_warns_once_and_is_ignored(tmp_path, value):
    env = {**os.environ, "MAS_RUKF_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    env["MAS_RUKF_INTERPRET"] = value
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stderr.count(MESSAGE) == 1, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    # compiled in this process, as numba does (no twin ran, whatever the value asked)
    assert got["max2"] == 2.0 and got["compiled"] == 1 and got["stats"]["compiled"] == 1


def test_unset_it_says_nothing(monkeypatch, caplog):
    monkeypatch.delenv("MAS_RUKF_INTERPRET", raising=False)
    with caplog.at_level(logging.WARNING, logger="mas_rukf_env.compile"):
        assert _jit._interpret_gone() is False
    assert not caplog.records
    monkeypatch.setenv("MAS_RUKF_INTERPRET", "only")
    with caplog.at_level(logging.WARNING, logger="mas_rukf_env.compile"):
        assert _jit._interpret_gone() is True
    assert [r.getMessage().startswith(f"mas_rukf_env: {MESSAGE}") for r in caplog.records] == [True]


def test_njit_has_no_interpret_option():
    assert "interpret" not in inspect.signature(_jit.njit).parameters
    from mas_rukf_env.core import episode

    assert "interpret" not in inspect.getsource(episode)
