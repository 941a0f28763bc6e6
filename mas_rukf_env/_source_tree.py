"""``mas_rukf_env.agents`` and ``mas_rukf_env.train`` in a source checkout.

The repository keeps the tuners and the command line in the top-level folders ``agents/`` and
``train/``; the wheel installs them as ``mas_rukf_env.agents`` and ``mas_rukf_env.train``
(``[tool.setuptools] package-dir`` in ``pyproject.toml``), so that ``mas_rukf_env`` is its only
top-level import name. An install (regular or editable) resolves them through that mapping.
Run straight from a checkout (``PYTHONPATH=<checkout>``, no install), the mapping does not exist:
:func:`install` then adds a finder that maps exactly these two names to the two folders, as the
editable install's finder does, and nothing else.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

__all__ = ["SUBPACKAGES", "install"]

SUBPACKAGES = ("agents", "train")


class _SourceTreeFinder(importlib.abc.MetaPathFinder):
    """Finds ``mas_rukf_env.<name>`` in ``<checkout>/<name>/`` for the mapped names only; their
    submodules then resolve through the package's ``__path__`` as usual."""

    def __init__(self, dirs: dict[str, Path]) -> None:
        self.dirs = dirs

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        d = self.dirs.get(fullname)
        if d is None:
            return None
        return importlib.util.spec_from_file_location(
            fullname, d / "__init__.py", submodule_search_locations=[str(d)]
        )


def _is_checkout(root: Path) -> bool:
    try:
        return 'name = "mas-rukf-env"' in (root / "pyproject.toml").read_text(encoding="utf-8")
    except OSError:
        return False


def install(package_dir: Path) -> None:
    """Add the finder when ``package_dir`` (the ``mas_rukf_env`` folder) lies in a checkout whose
    ``agents/`` and ``train/`` are not installed inside it (never in a wheel install)."""
    root = package_dir.parent
    dirs = {
        f"{package_dir.name}.{n}": root / n
        for n in SUBPACKAGES
        if not (package_dir / n).is_dir() and (root / n / "__init__.py").is_file()
    }
    if not dirs or not _is_checkout(root):
        return
    for f in sys.meta_path:
        if isinstance(f, _SourceTreeFinder):  # installed before (a re-import, another checkout)
            f.dirs.update(dirs)
            return
    sys.meta_path.insert(0, _SourceTreeFinder(dirs))
