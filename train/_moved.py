"""The modules of :mod:`mas_rukf_env.train` that moved into a wing: old name -> wing.

``mas_rukf_env.train.<name>`` is now ``mas_rukf_env.train.<wing>.<name>``. The file at the old
path is a deprecated alias: importing it warns (``DeprecationWarning``, naming the new path) and
hands over the new module itself, so that ``from mas_rukf_env.train.<name> import X`` and a
monkeypatch of the old module both reach the real one. ``docs/build_api.py`` leaves the aliases
out of the API reference; ``tests/train/test_layout.py`` holds them to this table.
"""

from __future__ import annotations

__all__ = ["MOVED"]

MOVED: dict[str, str] = {
    # making runs
    "train": "learn",
    "train_base": "learn",
    "checkpoints": "learn",
    "run_folder": "learn",
    "sb3_loop": "learn",
    "tabular_loop": "learn",
    "hyperparams": "learn",
    # comparing runs
    "evaluate": "study",
    "eval_tables": "study",
    "eval_figures": "study",
    "figures": "study",
    "alignment": "study",
    "headroom": "study",
    "reproduce": "study",
    "schedule_study": "study",
    "selection": "study",
    "stats": "study",
}
