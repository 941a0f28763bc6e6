"""Build the API reference (HTML, from the docstrings) with pdoc: ``make docs``.

Writes ``build/api/index.html`` (or ``--out``) for every module of ``mas_rukf_env`` and exits
with status 1 if pdoc or any import during the build emitted a warning (CI runs it through
``make test``). Docstrings are reStructuredText roles (``:func:``) with Markdown sections.
"""

from __future__ import annotations

import argparse
import pkgutil
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def modules(package: str = "mas_rukf_env") -> list[str]:
    """The module specifications for pdoc: the package and its subpackages (including
    ``mas_rukf_env.agents`` and ``.train``, which a checkout keeps outside the package folder),
    plus every module whose parent package defines ``__all__`` (pdoc then documents the listed
    names only and does not descend into that parent's submodules itself)."""
    import importlib

    from mas_rukf_env._source_tree import SUBPACKAGES

    names = [package] + [f"{package}.{sub}" for sub in SUBPACKAGES]
    for top in list(names):
        pkg = importlib.import_module(top)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=top + "."):
            parent_name, _, short = info.name.rpartition(".")
            parent = importlib.import_module(parent_name)
            listed = getattr(parent, "__all__", None)
            if short.startswith("_") or listed is None or short in listed or info.name in names:
                continue  # private, reached by pdoc's own descent, or already named
            if parent_name in names:
                names.append(info.name)
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "build" / "api"), help="output folder")
    args = ap.parse_args(argv)
    import pdoc
    import pdoc.render

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        names = modules()
        pdoc.render.configure(docformat="restructuredtext", show_source=True)
        pdoc.pdoc(*names, output_directory=Path(args.out))
    for w in caught:
        print(f"warning: {w.category.__name__}: {w.message} ({w.filename}:{w.lineno})", file=sys.stderr)
    print(f"API reference: {len(names)} modules -> {Path(args.out) / 'index.html'}; {len(caught)} warnings")
    return 1 if caught else 0


if __name__ == "__main__":
    sys.exit(main())
