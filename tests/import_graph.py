"""Reading a package's imports with ``ast`` and finding cycles in them: the layout tests of
train/ (tests/train/test_layout.py) and of the whole package (tests/test_import_cycles.py)."""

from __future__ import annotations

import ast
from pathlib import Path


def imports(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, absolute module or ``module.name``) of every import of ``path`` (module ``name``),
    at any depth: module level, inside functions, under ``TYPE_CHECKING``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def cycles(graph: dict[str, set[str]]) -> list[str]:
    """Every import cycle of ``graph`` (module -> the modules it imports), as ``a -> b -> a``."""
    done: set[str] = set()
    found: list[str] = []

    def visit(node: str, path: list[str]) -> None:
        if node in path:
            found.append(" -> ".join(path[path.index(node) :] + [node]))
            return
        if node in done:
            return
        for nxt in sorted(graph[node]):
            visit(nxt, [*path, node])
        done.add(node)

    for node in sorted(graph):
        visit(node, [])
    return found
