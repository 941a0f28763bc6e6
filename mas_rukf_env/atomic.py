"""Atomic files: a reader (or a run killed mid-write) sees the old file or the new one, never a part.

Used by the Q-table files, datasets, sweep markers and training checkpoints.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from typing import Any, BinaryIO

__all__ = ["atomic_json", "atomic_save", "atomic_write"]


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_save(path: str, save: Callable[[str], None]) -> None:
    """Atomic ``path`` for savers that want a file name (``model.save``): ``save(tmp)`` writes a
    temporary file in the same folder, which is fsynced and renamed onto ``path``."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    os.close(fd)
    try:
        save(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(d)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: str, write: Callable[[BinaryIO], Any]) -> None:
    """Write ``path`` atomically: ``write(f)`` into a temporary file in the same folder, fsync,
    ``os.replace`` (a reader sees the old file or the new one, never a part)."""

    def save(tmp: str) -> None:
        with open(tmp, "wb") as f:
            write(f)

    atomic_save(path, save)


def atomic_json(path: str, obj: Any) -> None:
    """``json.dump(obj)`` to ``path`` atomically."""
    atomic_write(path, lambda f: f.write(json.dumps(obj, indent=1).encode()))
