"""The command line of every Python child process the package starts, isolated from the
current folder and from the environment's import paths.

``python -m mod`` and ``python -c code`` put the current folder first on ``sys.path`` (and
``PYTHONPATH``'s entries, an empty one being the current folder too), so a child started from a
folder another user can write would import a ``mas_rukf_env/__init__.py`` (or a ``numpy.py``)
planted there, as this user. Every child is therefore started as::

    python -I -c BOOTSTRAP HEADER ARGS...

``-I`` (isolated mode: no ``PYTHON*`` variables, no current folder or script folder, no user
site-packages on ``sys.path``); ``HEADER`` is JSON: the package's folder and this process's own
import path, less its relative entries and the current folder (:func:`import_path`), so that
the child imports the same copies of the package, numba and numpy as this process (a source
checkout, an editable install, ``pip install --target`` on ``PYTHONPATH``) and nothing from the
current folder. ``BOOTSTRAP`` sets ``sys.path`` to it, checks that ``mas_rukf_env`` resolves to
the expected folder (exit status 3 otherwise), then runs the module as ``__main__``. The
child's working folder is the package's parent folder (:func:`child_cwd`) unless the caller
needs another (a relative path it was given).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

__all__ = ["BOOTSTRAP", "PACKAGE_DIR", "child_cwd", "code_command", "command", "import_path"]

PACKAGE_DIR = Path(__file__).resolve().parent
"""The ``mas_rukf_env`` folder this process imported."""

_START_CWD = os.path.realpath(os.getcwd()) if os.path.isdir(os.curdir) else None

BOOTSTRAP = (
    "import json, os, runpy, sys\n"
    "h = json.loads(sys.argv[1])\n"
    "sys.path[:] = h['path'] + [p for p in sys.path if p not in h['path'] and os.path.isabs(p)]\n"
    "import importlib.util\n"
    "spec = importlib.util.find_spec('mas_rukf_env')\n"
    "got = os.path.dirname(os.path.realpath(spec.origin)) if spec and spec.origin else None\n"
    "if got != h['package']:\n"
    "    sys.exit(f'mas_rukf_env child: the package resolves to {got}, not {h[\"package\"]}: refusing')\n"
    "if 'code' in h:\n"
    "    sys.argv = ['-c', *sys.argv[2:]]\n"
    "    exec(compile(h['code'], '<mas_rukf_env child>', 'exec'), {'__name__': '__main__'})\n"
    "else:\n"
    "    sys.argv = [h['module'], *sys.argv[2:]]\n"
    "    runpy.run_module(h['module'], run_name='__main__', alter_sys=True)\n"
)
"""What ``python -I -c`` runs in the child (see the module docstring)."""


def _unsafe(entry: str) -> bool:
    """Whether ``entry`` of ``sys.path`` must not reach a child: relative (it would resolve
    against the child's folder), or the current folder (now or when the package was imported)."""
    if not entry or not os.path.isabs(entry):
        return True
    real = os.path.realpath(entry)
    here = {_START_CWD}
    try:
        here.add(os.path.realpath(os.getcwd()))
    except OSError:
        pass
    return real in here and real != str(PACKAGE_DIR.parent)


def import_path() -> list[str]:
    """The child's ``sys.path``: this process's absolute entries in their order, less the
    current folder, with the package's parent folder first when it is not among them."""
    parent = str(PACKAGE_DIR.parent)
    out = [p for p in dict.fromkeys(sys.path) if not _unsafe(p)]
    if not any(os.path.realpath(p) == parent for p in out):
        out.insert(0, parent)
    return out


def child_cwd() -> str:
    """The working folder of a child that needs none: the package's parent folder (a
    site-packages folder, or a source checkout's root), never the caller's current folder."""
    return str(PACKAGE_DIR.parent)


def command(module: str, *args: str) -> list[str]:
    """The argv that runs ``python -m module args`` isolated (module docstring)."""
    header = json.dumps({"module": module, "package": str(PACKAGE_DIR), "path": import_path()})
    return [sys.executable, "-I", "-c", BOOTSTRAP, header, *args]


def code_command(code: str, *args: str) -> list[str]:
    """The argv that runs ``python -c code args`` isolated (module docstring)."""
    header = json.dumps({"code": code, "package": str(PACKAGE_DIR), "path": import_path()})
    return [sys.executable, "-I", "-c", BOOTSTRAP, header, *args]
