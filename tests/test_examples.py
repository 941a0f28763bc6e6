"""Every script in examples/ runs (quick mode) and prints what it promises."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path):
    env = {**os.environ, "MAS_RUKF_EXAMPLES_QUICK": "1"}
    out = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "diverged=" in out.stdout or "wrote" in out.stdout or "trained" in out.stdout, out.stdout


def test_torchrl_example_runs():
    """GymEnv by id (it passes frameskip=1), GymWrapper and PettingZooWrapper (torchrl: [dev])."""
    pytest.importorskip("torchrl", reason="torchrl comes with the [dev] extra")
    path = Path(__file__).parent.parent / "examples" / "torchrl" / "torchrl_envs.py"
    out = subprocess.run(
        [sys.executable, str(path), "--steps", "5"], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "GymEnv(id): action (6, 5), rollout (5,)" in out.stdout
    assert "checked: GymEnv, GymWrapper and PettingZooWrapper pass check_env_specs" in out.stdout
