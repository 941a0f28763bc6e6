"""No import cycle anywhere in the package: ``mas_rukf_env/``, ``agents/`` (installed as
``mas_rukf_env.agents``) and ``train/`` (``mas_rukf_env.train``), counting module-level,
``TYPE_CHECKING`` and function-level (lazy) imports (docs/architecture.md, "Layers")."""

from __future__ import annotations

from pathlib import Path

from import_graph import cycles, imports

ROOT = Path(__file__).resolve().parents[1]
TREES = {
    "mas_rukf_env": ROOT / "mas_rukf_env",
    "mas_rukf_env.agents": ROOT / "agents",
    "mas_rukf_env.train": ROOT / "train",
}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, tree in TREES.items():
        for p in tree.rglob("*.py"):
            if "__pycache__" in p.parts or "data" in p.relative_to(tree).parts[:1]:
                continue
            parts = list(p.relative_to(tree).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = p
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        graph[name] = set()
        for _, target in imports(path, name):
            while target and target not in modules:
                target = target.rpartition(".")[0]  # module.name -> module
            if target and target != name and not name.startswith(target + "."):
                graph[name].add(target)  # (a module's own package is imported before it: no edge)
    return graph


def test_the_checker_finds_a_cycle() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a -> b -> c -> a"]


def test_no_import_cycle_in_the_package() -> None:
    graph = _graph()
    assert len(graph) > 100 and "mas_rukf_env.resolver" in graph["mas_rukf_env.simulate"]
    assert not cycles(graph)
