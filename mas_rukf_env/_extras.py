"""The optional dependency groups (``pip install "mas-rukf-env[rl]"``) and a clear error when one
is missing."""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence

__all__ = ["EXTRAS", "missing", "require"]

# extra -> the modules it provides (what the code imports)
EXTRAS = {
    "rl": ("stable_baselines3", "sb3_contrib", "torch", "rich", "tqdm"),
    "plots": ("matplotlib", "tqdm"),
    "ray": ("ray",),
    "docs": ("pdoc",),
}


def missing(modules: Sequence[str]) -> list[str]:
    """The modules of ``modules`` that cannot be imported (found without importing them)."""
    out = []
    for m in modules:
        try:
            found = importlib.util.find_spec(m) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(m)
    return out


def require(what: str, extras: Sequence[str], modules: Sequence[str] | None = None) -> None:
    """Raise ``ModuleNotFoundError`` naming the extras to install if a module ``what`` needs is
    missing (``modules``: default every module of ``extras``)."""
    need = modules if modules is not None else [m for e in extras for m in EXTRAS[e]]
    gone = missing(list(dict.fromkeys(need)))
    if gone:
        spec = ",".join(extras)
        hint = ""
        if "torch" in gone:
            hint = (
                " (for the CPU build of torch, first: pip install torch "
                "--index-url https://download.pytorch.org/whl/cpu)"
            )
        raise ModuleNotFoundError(
            f"{what} needs {', '.join(gone)}: pip install 'mas-rukf-env[{spec}]'{hint}", name=gone[0]
        )
