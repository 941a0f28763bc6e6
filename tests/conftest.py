"""Test-wide settings."""

from __future__ import annotations

import os

import pytest

# every DirectCall (sim.step's kernel call) checks that its argument types never change
os.environ.setdefault("MAS_RUKF_CHECK_SIGNATURES", "1")


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_a_temporary_folder(tmp_path_factory):
    """SB3 creates a log folder under the system temp dir for every model; keep them in pytest's."""
    mp = pytest.MonkeyPatch()
    mp.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
    yield
    mp.undo()


@pytest.fixture
def clean_registries(monkeypatch):
    """The tuner and reward-mode registries empty of registered entries for one test."""
    from mas_rukf_env import reward_modes, tuners

    monkeypatch.setattr(tuners, "_REGISTERED", {})
    monkeypatch.setattr(reward_modes, "_REGISTERED", {})
